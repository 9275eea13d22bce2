<!--
  Jackal-like planar robot base for BARN navigation (a template; see barn_nav/mjcf.py).

  One body: every geom and site sits on the base so the rangefinders, which exclude their
  own body, never see the robot. The chassis box (0.508 m x 0.430 m, z 0.03 .. 0.30) is the
  collision footprint; the four wheels are visual only (contype = conaffinity = 0).
  Planar joints: slide x, slide y, hinge z, so qpos = (x, y, yaw) in the world frame.
  barn_nav.mjcf fills in from SimConfig: the base pose at the start (joint refs), the laser
  mount position (site "laser") and one rangefinder site + sensor per lidar beam.
  Velocity and acceleration limits live in SimConfig; the simulator tracks commanded body
  velocities kinematically and never applies actuator forces, so the model has no actuators.
-->
<mujoco model="jackal">
  <asset>
    <material name="chassis" rgba="0.85 0.65 0.1 1"/>
    <material name="wheel" rgba="0.1 0.1 0.1 1"/>
    <material name="laser" rgba="0.2 0.2 0.2 1"/>
  </asset>
  <default>
    <default class="wheel">
      <geom type="cylinder" size="0.098 0.02" zaxis="0 1 0" contype="0" conaffinity="0"
            material="wheel" group="1"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <joint name="slide_x" type="slide" axis="1 0 0" limited="false" damping="0"/>
      <joint name="slide_y" type="slide" axis="0 1 0" limited="false" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" limited="false" damping="0"/>
      <geom name="chassis" type="box" size="0.254 0.215 0.135" pos="0 0 0.165" mass="17"
            contype="1" conaffinity="1" material="chassis"/>
      <geom name="wheel_fl" class="wheel" pos="0.131 0.187 0.098"/>
      <geom name="wheel_fr" class="wheel" pos="0.131 -0.187 0.098"/>
      <geom name="wheel_rl" class="wheel" pos="-0.131 0.187 0.098"/>
      <geom name="wheel_rr" class="wheel" pos="-0.131 -0.187 0.098"/>
      <site name="laser" type="cylinder" size="0.03 0.02" pos="0.12 0 0.32" material="laser"/>
    </body>
  </worldbody>
</mujoco>
