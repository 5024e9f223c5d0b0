<!-- Jaco-like 6-joint arm with a 3-finger hand, a floor, a free block and a goal
     marker: the part shared by every arm scene (included by arm_springwall.xml,
     arm_lwall.xml and arm_railpush.xml; see docs/arm-tasks.md).

     Kinematics (body frames, link lengths, joint ranges, masses) follow the
     Kinova JACO2 6-DoF arm and 3-finger hand as modelled in dm_control's
     third_party/kinova/jaco_arm.xml and jaco_hand.xml: base-to-shoulder 0.2755 m,
     upper arm 0.41 m, forearm 0.2073 m, two 60-degree wrist links of 0.0741 m,
     hand 0.16 m to the grip point. The meshes are replaced by capsules and the
     block by a box so that MJX collision stays cheap; only the hand (palm and
     finger capsules) makes contact with the block, floor and props, and the
     arm links make contact only with the railpush table (explicit <pair>s in
     each scene; no geom here has contype/conaffinity set).

     Torque limits: peak torques of Kinova's KA-75+ (joints 1-3, 30.5 N m) and
     KA-58 (joints 4-6, 6.8 N m) actuators as cited by dm_control; fingers 1 N m
     (dm_control's finger force range). Actions in [-1, 1] are scaled by gear. -->
<mujoco model="arm_robot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="4"
          ls_iterations="6" cone="pyramidal" impratio="1"/>
  <size memory="1M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.7 0.7 0.7"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" condim="3" rgba="0.25 0.25 0.28 1"/>
    <joint type="hinge" axis="0 0 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
    <default class="large_joint">
      <joint armature="4" damping="15"/>
      <motor gear="30.5"/>
    </default>
    <default class="small_joint">
      <joint armature="2" damping="3"/>
      <motor gear="6.8"/>
    </default>
    <default class="finger">
      <joint range="0.15 1.35" armature="0.1" damping="0.75"/>
      <motor gear="1"/>
      <geom type="capsule" rgba="0.7 0.7 0.72 1"/>
    </default>
    <default class="ring">
      <geom type="cylinder" mass="0" rgba="0.7 0.7 0.72 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.82 0.84 0.86" rgb2="0.74 0.76 0.78"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.4 0 2.0" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <camera name="front" fovy="38" pos="1.35 -1.0 0.95" xyaxes="0.7071 0.7071 0 -0.3313 0.3313 0.8834"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.05" material="grid" friction="0.8 0.005 0.0001"/>

    <!-- gravcomp: the arm's weight is compensated as in Kinova's torque mode, so
         torques act on top of a weightless arm. -->
    <geom name="base" type="cylinder" size="0.045 0.078" pos="0 0 0.078"/>
    <body name="b_1" pos="0 0 0.15675" quat="0 0 1 0" gravcomp="1">
        <joint name="joint_1" class="large_joint"/>
        <geom name="link_1" type="capsule" fromto="0 0 0 0 0 -0.11875" size="0.042" mass="0.643"/>
        <body name="b_2" pos="0 0.0016 -0.11875" quat="0 0 -0.707107 0.707107" gravcomp="1">
          <joint name="joint_2" class="large_joint" range="0.820305 5.462881"/>
          <geom name="ring_2" class="ring" size="0.044 0.05"/>
          <geom name="link_2" type="capsule" fromto="0 0 0 0 -0.41 0" size="0.04" mass="1.169"/>
          <body name="b_3" pos="0 -0.41 0" quat="0 0 1 0" gravcomp="1">
            <joint name="joint_3" class="large_joint" range="0.331613 5.951573"/>
            <geom name="ring_3" class="ring" size="0.044 0.045"/>
            <geom name="link_3" type="capsule" fromto="0 0 0 0 0.2073 -0.0114" size="0.035" mass="0.673"/>
            <body name="b_4" pos="0 0.2073 -0.0114" quat="0 0 -0.707107 0.707107" gravcomp="1">
              <joint name="joint_4" class="small_joint"/>
              <geom name="link_4" type="capsule" fromto="0 0 0 0 -0.03703 -0.06414" size="0.032" mass="0.221"/>
              <body name="b_5" pos="0 -0.03703 -0.06414" quat="0 0 0.5 0.866025" gravcomp="1">
                <joint name="joint_5" class="small_joint"/>
                <geom name="link_5" type="capsule" fromto="0 0 0 0 -0.03703 -0.06414" size="0.032" mass="0.221"/>
                <body name="b_6" pos="0 -0.03703 -0.06414" quat="0 0 0.5 0.866025" gravcomp="1">
                  <joint name="joint_6" class="small_joint"/>
                  <!-- the hand: frame equals dm_control's hand frame; it extends along -z -->
                  <geom name="palm" type="capsule" fromto="0 0 -0.025 0 0 -0.085" size="0.04" mass="0.547"
                        rgba="0.25 0.25 0.28 1"/>
                  <site name="grip" pos="0 0 -0.159" size="0.008" rgba="1 0.5 0 0.6"/>
                  <body name="b_finger_1" pos="0.00279 0.03126 -0.11467" quat="0.24396 -0.63159 -0.38818 0.62521"
                        childclass="finger" gravcomp="1">
                    <joint name="finger_1"/>
                    <geom name="prox_1" fromto="0 0 0 0.044 -0.003 0" size="0.011" mass="0.0255"/>
                    <geom name="tip_1" fromto="0.044 -0.003 0 0.089 -0.013 0" size="0.009" mass="0.0133"/>
                  </body>
                  <body name="b_finger_2" pos="-0.02226 -0.02707 -0.11482" quat="0.601679 -0.254671 0.659653 -0.37146"
                        childclass="finger" gravcomp="1">
                    <joint name="finger_2"/>
                    <geom name="prox_2" fromto="0 0 0 0.044 -0.003 0" size="0.011" mass="0.0255"/>
                    <geom name="tip_2" fromto="0.044 -0.003 0 0.089 -0.013 0" size="0.009" mass="0.0133"/>
                  </body>
                  <body name="b_finger_3" pos="0.02226 -0.02707 -0.11482" quat="0.659653 -0.37146 0.601679 -0.254671"
                        childclass="finger" gravcomp="1">
                    <joint name="finger_3"/>
                    <geom name="prox_3" fromto="0 0 0 0.044 -0.003 0" size="0.011" mass="0.0255"/>
                    <geom name="tip_3" fromto="0.044 -0.003 0 0.089 -0.013 0" size="0.009" mass="0.0133"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
    </body>

    <!-- the block: a 5 cm cube on a free joint (qpos 9..15, qvel 9..14) -->
    <body name="block" pos="0.5 0 0.025">
      <freejoint name="block"/>
      <geom name="block" type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.25 0.2 1"/>
    </body>

    <!-- goal marker (mocap, no collision): its position is the goal of the observation -->
    <body name="goal" mocap="true" pos="0.5 0.2 0.025">
      <site name="goal" type="sphere" size="0.02" rgba="0.2 0.8 0.3 0.5"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="joint_1" joint="joint_1" class="large_joint"/>
    <motor name="joint_2" joint="joint_2" class="large_joint"/>
    <motor name="joint_3" joint="joint_3" class="large_joint"/>
    <motor name="joint_4" joint="joint_4" class="small_joint"/>
    <motor name="joint_5" joint="joint_5" class="small_joint"/>
    <motor name="joint_6" joint="joint_6" class="small_joint"/>
    <motor name="finger_1" joint="finger_1" class="finger"/>
    <motor name="finger_2" joint="finger_2" class="finger"/>
    <motor name="finger_3" joint="finger_3" class="finger"/>
  </actuator>

  <!-- contacts common to every scene: block-floor, block-hand, hand-floor.
       Hand-floor contacts are frictionless (condim 1): they only stop the hand. -->
  <contact>
    <pair geom1="block" geom2="floor"/>
    <pair geom1="block" geom2="palm"/>
    <pair geom1="block" geom2="prox_1"/>
    <pair geom1="block" geom2="prox_2"/>
    <pair geom1="block" geom2="prox_3"/>
    <pair geom1="block" geom2="tip_1"/>
    <pair geom1="block" geom2="tip_2"/>
    <pair geom1="block" geom2="tip_3"/>
    <pair geom1="palm" geom2="floor" condim="1"/>
    <pair geom1="tip_1" geom2="floor" condim="1"/>
    <pair geom1="tip_2" geom2="floor" condim="1"/>
    <pair geom1="tip_3" geom2="floor" condim="1"/>
  </contact>
</mujoco>
