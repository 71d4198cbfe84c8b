<!-- biped12: a 12-joint, ~50 kg biped in the class of the DLR Biped.
     Which numbers are published facts of the DLR Biped and which are estimates: see README.md.
     Layout fixed by ../../shared/spec/robot.md: free joint first, then the left leg, then the right,
     so the leg joints are qpos[7:19] and dofs 6:18. No floor here: the simulator adds one. -->
<mujoco model="biped12">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <joint type="hinge" damping="0" stiffness="0" limited="true"/>
    <geom contype="0" conaffinity="0" group="1" rgba="0.7 0.7 0.75 1"/>
    <site size="0.012" rgba="1 0.2 0.2 1" group="2"/>
    <default class="drive176">
      <joint armature="0.05" actuatorfrcrange="-176 176"/>
    </default>
    <default class="drive100">
      <joint armature="0.02" actuatorfrcrange="-100 100"/>
    </default>
    <default class="sole">
      <!-- the only colliding geoms: the sole plates (0.19 x 0.095 m, ankle 0.07 m from the heel) -->
      <geom type="box" size="0.095 0.0475 0.01" pos="0.025 0 -0.09" contype="1" conaffinity="1"
            friction="0.6 0.005 0.0001" rgba="0.3 0.3 0.35 1" group="0"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <body name="pelvis" pos="0 0 0.88">
      <freejoint name="root"/>
      <!-- pelvis and trunk 28 kg, COM 0.10 m above the hip centres; box 0.2 x 0.3 x 0.4 m -->
      <inertial pos="0 0 0.10" mass="28" diaginertia="0.58333 0.46667 0.30333"/>
      <geom type="box" size="0.1 0.15 0.2" pos="0 0 0.15"/>

      <!-- ===================== left leg ===================== -->
      <body name="left_hip_yaw_link" pos="0 0.09 0">
        <joint name="left_hip_yaw" axis="0 0 1" range="-0.5 0.5" class="drive100"/>
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.00167 0.00167 0.00167"/>
        <geom type="cylinder" size="0.05 0.04"/>
        <body name="left_hip_roll_link">
          <joint name="left_hip_roll" axis="1 0 0" range="-0.4 0.5" class="drive176"/>
          <inertial pos="0 0 0" mass="1.0" diaginertia="0.00167 0.00167 0.00167"/>
          <geom type="box" size="0.05 0.05 0.05"/>
          <body name="left_thigh">
            <joint name="left_hip_pitch" axis="0 1 0" range="-1.6 0.6" class="drive176"/>
            <inertial pos="0 0 -0.2" mass="4.0" diaginertia="0.05693 0.05693 0.0072"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.06"/>
            <body name="left_shank" pos="0 0 -0.4">
              <joint name="left_knee" axis="0 1 0" range="0 2.2" class="drive176"/>
              <inertial pos="0 0 -0.2" mass="3.0" diaginertia="0.04188 0.04188 0.00375"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.05"/>
              <site name="left_knee"/>
              <body name="left_ankle_pitch_link" pos="0 0 -0.4">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-1.0 0.8" class="drive176"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.000533 0.000533 0.000533"/>
                <geom type="box" size="0.04 0.04 0.04"/>
                <site name="left_ankle"/>
                <body name="left_foot">
                  <joint name="left_ankle_roll" axis="1 0 0" range="-0.4 0.4" class="drive100"/>
                  <!-- 1.5 kg incl. the force/torque sensor; box 0.19 x 0.095 x 0.10 m -->
                  <inertial pos="0.025 0 -0.06" mass="1.5" diaginertia="0.00238 0.00576 0.00564"/>
                  <geom type="box" size="0.03 0.03 0.04" pos="0 0 -0.04"/>
                  <geom class="sole" name="left_sole_plate"/>
                  <site name="left_sole" pos="0 0 -0.1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- ===================== right leg (mirror of the left) ===================== -->
      <body name="right_hip_yaw_link" pos="0 -0.09 0">
        <joint name="right_hip_yaw" axis="0 0 1" range="-0.5 0.5" class="drive100"/>
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.00167 0.00167 0.00167"/>
        <geom type="cylinder" size="0.05 0.04"/>
        <body name="right_hip_roll_link">
          <joint name="right_hip_roll" axis="1 0 0" range="-0.5 0.4" class="drive176"/>
          <inertial pos="0 0 0" mass="1.0" diaginertia="0.00167 0.00167 0.00167"/>
          <geom type="box" size="0.05 0.05 0.05"/>
          <body name="right_thigh">
            <joint name="right_hip_pitch" axis="0 1 0" range="-1.6 0.6" class="drive176"/>
            <inertial pos="0 0 -0.2" mass="4.0" diaginertia="0.05693 0.05693 0.0072"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.06"/>
            <body name="right_shank" pos="0 0 -0.4">
              <joint name="right_knee" axis="0 1 0" range="0 2.2" class="drive176"/>
              <inertial pos="0 0 -0.2" mass="3.0" diaginertia="0.04188 0.04188 0.00375"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.05"/>
              <site name="right_knee"/>
              <body name="right_ankle_pitch_link" pos="0 0 -0.4">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-1.0 0.8" class="drive176"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.000533 0.000533 0.000533"/>
                <geom type="box" size="0.04 0.04 0.04"/>
                <site name="right_ankle"/>
                <body name="right_foot">
                  <joint name="right_ankle_roll" axis="1 0 0" range="-0.4 0.4" class="drive100"/>
                  <inertial pos="0.025 0 -0.06" mass="1.5" diaginertia="0.00238 0.00576 0.00564"/>
                  <geom type="box" size="0.03 0.03 0.04" pos="0 0 -0.04"/>
                  <geom class="sole" name="right_sole_plate"/>
                  <site name="right_sole" pos="0 0 -0.1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="left_hip_yaw" joint="left_hip_yaw" ctrlrange="-100 100"/>
    <motor name="left_hip_roll" joint="left_hip_roll" ctrlrange="-176 176"/>
    <motor name="left_hip_pitch" joint="left_hip_pitch" ctrlrange="-176 176"/>
    <motor name="left_knee" joint="left_knee" ctrlrange="-176 176"/>
    <motor name="left_ankle_pitch" joint="left_ankle_pitch" ctrlrange="-176 176"/>
    <motor name="left_ankle_roll" joint="left_ankle_roll" ctrlrange="-100 100"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw" ctrlrange="-100 100"/>
    <motor name="right_hip_roll" joint="right_hip_roll" ctrlrange="-176 176"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch" ctrlrange="-176 176"/>
    <motor name="right_knee" joint="right_knee" ctrlrange="-176 176"/>
    <motor name="right_ankle_pitch" joint="right_ankle_pitch" ctrlrange="-176 176"/>
    <motor name="right_ankle_roll" joint="right_ankle_roll" ctrlrange="-100 100"/>
  </actuator>

  <keyframe>
    <!-- standing with slightly bent knees, both soles on z = 0 -->
    <key name="stand" qpos="0 0 0.884053 1 0 0 0  0 0 -0.2 0.4 -0.2 0  0 0 -0.2 0.4 -0.2 0"/>
  </keyframe>
</mujoco>
