<!-- Spring-wall family (paper §6.2): the shared arm scene plus a short wall and
     a spring anchor, both mocap bodies that each episode places (or parks out
     of the workspace) through Data.mocap_pos/mocap_quat. The spring itself is a
     per-env force on the block (src/skill_mjx/envs/arm_tasks.py), so one model
     serves the `spring`, `wall` and spring+wall tasks. -->
<mujoco model="arm_springwall">
  <include file="arm_robot.xml"/>
  <worldbody>
    <!-- short wall: 16 cm long, 6 cm high, 2 cm thick -->
    <body name="wall" mocap="true" pos="0 0 -1">
      <geom name="wall" type="box" size="0.01 0.08 0.03" pos="0 0 0.03" rgba="0.92 0.92 0.92 1"/>
    </body>
    <!-- where the spring is tied to the ground (the block's start) -->
    <body name="anchor" mocap="true" pos="0 0 -1">
      <site name="anchor" type="cylinder" size="0.012 0.002" pos="0 0 -0.023" rgba="0.9 0.8 0.1 1"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="wall" geom2="block"/>
    <pair geom1="wall" geom2="palm" condim="1"/>
    <pair geom1="wall" geom2="tip_1" condim="1"/>
    <pair geom1="wall" geom2="tip_2" condim="1"/>
    <pair geom1="wall" geom2="tip_3" condim="1"/>
  </contact>
</mujoco>
