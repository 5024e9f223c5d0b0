<!-- L-wall family (paper §6.2): the shared arm scene plus an L-shaped wall (two
     boxes on one mocap body). The `push` and `lift` tasks park it out of the
     workspace; the transfer task places it at the workspace centre, around the
     goal, through Data.mocap_pos. -->
<mujoco model="arm_lwall">
  <include file="arm_robot.xml"/>
  <worldbody>
    <!-- the goal sits at the body origin, in the inner corner of the L -->
    <body name="lwall" mocap="true" pos="0 0 -1">
      <geom name="lwall_x" type="box" size="0.01 0.1 0.03" pos="0.08 0.02 0.03" rgba="0.92 0.92 0.92 1"/>
      <geom name="lwall_y" type="box" size="0.08 0.01 0.03" pos="-0.01 0.11 0.03" rgba="0.92 0.92 0.92 1"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="lwall_x" geom2="block"/>
    <pair geom1="lwall_x" geom2="palm" condim="1"/>
    <pair geom1="lwall_x" geom2="tip_1" condim="1"/>
    <pair geom1="lwall_x" geom2="tip_2" condim="1"/>
    <pair geom1="lwall_x" geom2="tip_3" condim="1"/>
    <pair geom1="lwall_y" geom2="block"/>
    <pair geom1="lwall_y" geom2="palm" condim="1"/>
    <pair geom1="lwall_y" geom2="tip_1" condim="1"/>
    <pair geom1="lwall_y" geom2="tip_2" condim="1"/>
    <pair geom1="lwall_y" geom2="tip_3" condim="1"/>
  </contact>
</mujoco>
