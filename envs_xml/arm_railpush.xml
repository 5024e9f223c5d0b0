<!-- Rail-push family (paper §6.2): the shared arm scene plus a table (a mocap
     box, parked out of the workspace for `raillift`) and a vertical rail along
     the table's -y side: a "carriage" body that slides vertically, with the
     block welded to it. While the weld is active (Data.eq_active) the block can
     only move up and down (keeping its orientation); the task switches it off
     once the block reaches table height. The rail stands at a fixed place: MJX
     poses the children of mocap bodies from their model pose, so a carriage
     cannot ride on a per-env mocap body; the rail's visible pole is a mocap
     body of its own so that `tablepush` can park it. -->
<mujoco model="arm_railpush">
  <include file="arm_robot.xml"/>
  <worldbody>
    <!-- table: top at z = 0.12, 28 x 24 cm -->
    <body name="table" mocap="true" pos="0.5 0.2 0.06">
      <geom name="table" type="box" size="0.14 0.12 0.06" rgba="0.95 0.95 0.95 1"/>
    </body>
    <body name="rail" mocap="true" pos="0.5 0.04 0">
      <geom name="rail" type="cylinder" size="0.004 0.1" pos="0 0 0.1" rgba="0.5 0.5 0.55 0.6"/>
    </body>
    <body name="carriage" pos="0.5 0.04 0.025" gravcomp="1">
      <joint name="carriage" type="slide" axis="0 0 1" damping="0.01"/>
      <geom name="carriage" type="sphere" size="0.005" mass="0.01" rgba="0.5 0.5 0.55 0.6"/>
    </body>
  </worldbody>
  <equality>
    <weld name="rail" body1="block" body2="carriage" relpose="0 0 0 1 0 0 0"/>
  </equality>
  <contact>
    <pair geom1="table" geom2="block"/>
    <!-- arm-table contacts: frictionless stops; they also feed the table_contact metric -->
    <pair geom1="table" geom2="palm" condim="1"/>
    <pair geom1="table" geom2="prox_1" condim="1"/>
    <pair geom1="table" geom2="prox_2" condim="1"/>
    <pair geom1="table" geom2="prox_3" condim="1"/>
    <pair geom1="table" geom2="tip_1" condim="1"/>
    <pair geom1="table" geom2="tip_2" condim="1"/>
    <pair geom1="table" geom2="tip_3" condim="1"/>
    <pair geom1="table" geom2="link_3" condim="1"/>
    <pair geom1="table" geom2="link_4" condim="1"/>
    <pair geom1="table" geom2="link_5" condim="1"/>
  </contact>
</mujoco>
