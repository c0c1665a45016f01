<!-- softac/Biped3D-v0: report 001's 3D biped, a free-floating pelvis with a rigid upper body and two legs of five
     hinges each (hip roll, yaw and pitch, knee, ankle), driven by position servos, and a flag to walk to.
     Frame: x forward, y left, z up; metres, kilograms, degrees. About 27 kg and 1.5 m tall, a child's proportions.
     Standing with straight legs, the pelvis is 0.96 m above the floor. -->
<mujoco model="biped3d">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast"/>

  <default>
    <!-- The robot's geoms collide with the floor only (contype 2 & conaffinity 1): the legs may pass through each
         other, which keeps a step cheap; the floor collides with everything. -->
    <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.02 0.002" rgba="0.75 0.62 0.45 1"/>
    <!-- Armature: the geared motors' reflected rotor inertia, which also keeps the servos stable at this step. -->
    <joint type="hinge" damping="1.0" armature="0.05" limited="true"/>
    <position kp="300" kv="8" forcelimited="true" forcerange="-150 150" inheritrange="1"/>
    <default class="ankle">
      <joint armature="0.02" damping="0.5"/>
      <position kp="100" kv="3" forcerange="-60 60"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
  </default>

  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
    <global offwidth="640" offheight="480"/>
    <quality offsamples="2"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.1 0.15 0.25" width="64" height="64"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="1" conaffinity="1"/>

    <body name="pelvis" pos="0 0 0.96">
      <freejoint name="root"/>
      <camera name="track" mode="trackcom" pos="0 -3.5 1.3" xyaxes="1 0 0 0 0.3 1"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.09 0 0 0.09 0" size="0.08" mass="4"/>
      <geom name="torso" type="capsule" fromto="0 0 0.1 0 0 0.4" size="0.1" mass="6"/>
      <geom name="head" type="sphere" pos="0 0 0.58" size="0.09" mass="2"/>
      <geom name="eyes" class="visual" type="box" pos="0.08 0 0.6" size="0.02 0.06 0.015" rgba="0.1 0.1 0.1 1"/>

      <body name="left_thigh" pos="0 0.1 -0.1">
        <joint name="left_hip_x" axis="1 0 0" range="-25 45"/>
        <joint name="left_hip_z" axis="0 0 1" range="-30 30"/>
        <joint name="left_hip_y" axis="0 1 0" range="-100 30"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.06" mass="4"/>
        <body name="left_shin" pos="0 0 -0.4">
          <joint name="left_knee" axis="0 1 0" range="0 140"/>
          <geom name="left_shin" type="capsule" fromto="0 0 -0.02 0 0 -0.36" size="0.045" mass="2.5"/>
          <body name="left_foot" pos="0 0 -0.4">
            <joint name="left_ankle" class="ankle" axis="0 1 0" range="-40 40"/>
            <geom name="left_foot" type="box" pos="0.04 0 -0.03" size="0.11 0.05 0.03" mass="1"/>
            <site name="left_sole" type="box" pos="0.04 0 -0.03" size="0.115 0.055 0.035" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>

      <body name="right_thigh" pos="0 -0.1 -0.1">
        <joint name="right_hip_x" axis="1 0 0" range="-45 25"/>
        <joint name="right_hip_z" axis="0 0 1" range="-30 30"/>
        <joint name="right_hip_y" axis="0 1 0" range="-100 30"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.06" mass="4"/>
        <body name="right_shin" pos="0 0 -0.4">
          <joint name="right_knee" axis="0 1 0" range="0 140"/>
          <geom name="right_shin" type="capsule" fromto="0 0 -0.02 0 0 -0.36" size="0.045" mass="2.5"/>
          <body name="right_foot" pos="0 0 -0.4">
            <joint name="right_ankle" class="ankle" axis="0 1 0" range="-40 40"/>
            <geom name="right_foot" type="box" pos="0.04 0 -0.03" size="0.11 0.05 0.03" mass="1"/>
            <site name="right_sole" type="box" pos="0.04 0 -0.03" size="0.115 0.055 0.035" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>
    </body>

    <!-- The target: a mocap body (placed by the env at each reset and each reach), seen but never touched. -->
    <body name="flag" mocap="true" pos="5 0 0">
      <geom name="flag_pole" class="visual" type="cylinder" fromto="0 0 0 0 0 1.4" size="0.02" rgba="0.9 0.9 0.9 1"/>
      <geom name="flag_cloth" class="visual" type="box" pos="0.15 0 1.28" size="0.15 0.005 0.1" rgba="0.9 0.1 0.1 1"/>
    </body>
  </worldbody>

  <actuator>
    <position name="left_hip_x" joint="left_hip_x"/>
    <position name="left_hip_z" joint="left_hip_z"/>
    <position name="left_hip_y" joint="left_hip_y"/>
    <position name="left_knee" joint="left_knee"/>
    <position name="left_ankle" joint="left_ankle" class="ankle"/>
    <position name="right_hip_x" joint="right_hip_x"/>
    <position name="right_hip_z" joint="right_hip_z"/>
    <position name="right_hip_y" joint="right_hip_y"/>
    <position name="right_knee" joint="right_knee"/>
    <position name="right_ankle" joint="right_ankle" class="ankle"/>
  </actuator>

  <sensor>
    <touch name="left_foot_touch" site="left_sole"/>
    <touch name="right_foot_touch" site="right_sole"/>
  </sensor>
</mujoco>
