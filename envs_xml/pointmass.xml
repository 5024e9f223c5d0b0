<!-- Force-controlled 2-D point mass (paper §6.1, A.6). No contacts: the arena
     edge is a joint limit, so MJX steps it at tens of millions of steps/s. -->
<mujoco model="pointmass">
  <compiler angle="radian"/>
  <!-- The only constraints are the two slide limits: Newton converges in one or two
       iterations, so small caps keep MJX's solver loops short (same as the arm). -->
  <option timestep="0.01" integrator="Euler" iterations="4" ls_iterations="6"/>
  <default>
    <joint type="slide" damping="2" limited="true" range="-1 1"/>
    <motor gear="2" ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.2 1.2 0.05" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>
    <body name="mass" pos="0 0 0.03">
      <joint name="x" axis="1 0 0"/>
      <joint name="y" axis="0 1 0"/>
      <geom name="mass" type="sphere" size="0.03" mass="1" rgba="0.2 0.4 0.9 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
  </actuator>
</mujoco>
