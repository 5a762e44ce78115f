<!--
  light_wrist_arm: a six-joint arm written for this project (not a Menagerie model), the "new arm" of
  the README's "Any rigid arm" and of docs/ASSUMPTIONS.md §12.

  A shoulder-elbow-wrist layout like a 5 kg-payload cobot (reach about 0.9 m), with the kind of
  wrist that the shipped arms lack: light links on small geared motors (rotor inertia 3e-3 kg m^2
  against 0.1 on the shipped UR and xArm wrists) with dry friction of 0.07 N m, so that a friction
  torque the model gets wrong accelerates the last joint about 23 rad/s^2, where the shipped wrists
  see at most 10 rad/s^2. Every joint has viscous damping and Coulomb friction (frictionloss),
  which the controllers' model reads.

  Units: m, kg, kg m^2, N m, rad. Torque limits are the motors' forcerange.
-->
<mujoco model="light_wrist_arm">
  <compiler angle="radian" autolimits="true"/>

  <option integrator="implicitfast"/>

  <default>
    <default class="arm">
      <joint axis="0 1 0" range="-3.1416 3.1416" armature="0.05" damping="1.0" frictionloss="1.5"/>
      <motor ctrlrange="-150 150" forcerange="-150 150"/>
      <geom type="capsule" size="0.04" contype="0" conaffinity="0" mass="0" rgba="0.7 0.7 0.75 1"/>
      <default class="wrist">
        <joint armature="0.003" damping="0.02" frictionloss="0.07"/>
        <motor ctrlrange="-12 12" forcerange="-12 12"/>
        <geom size="0.03"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- base yaw, then shoulder and elbow pitch (upper arm 0.42 m, forearm 0.39 m) -->
    <body name="shoulder_link" pos="0 0 0.15" childclass="arm">
      <joint name="shoulder_pan" axis="0 0 1"/>
      <inertial mass="3.5" pos="0 0 0" diaginertia="0.010 0.010 0.007"/>
      <geom fromto="0 0 -0.05 0 0 0.05"/>
      <body name="upper_arm_link" pos="0 0.13 0">
        <joint name="shoulder_lift"/>
        <inertial mass="7.0" pos="0 0 0.21" diaginertia="0.110 0.110 0.012"/>
        <geom fromto="0 0 0 0 0 0.42"/>
        <body name="forearm_link" pos="0 -0.12 0.42">
          <joint name="elbow" range="-2.8 2.8"/>
          <inertial mass="2.5" pos="0 0 0.19" diaginertia="0.030 0.030 0.004"/>
          <geom fromto="0 0 0 0 0 0.39"/>
          <!-- the light wrist: pitch, yaw, pitch -->
          <body name="wrist_1_link" pos="0 0 0.39" childclass="wrist">
            <joint name="wrist_1"/>
            <inertial mass="0.6" pos="0 0.06 0" diaginertia="6e-4 6e-4 5e-4"/>
            <geom fromto="0 0 0 0 0.1 0"/>
            <body name="wrist_2_link" pos="0 0.1 0">
              <joint name="wrist_2" axis="0 0 1"/>
              <inertial mass="0.45" pos="0 0 0.045" diaginertia="4e-4 4e-4 3e-4"/>
              <geom fromto="0 0 0 0 0 0.09"/>
              <body name="wrist_3_link" pos="0 0 0.09">
                <joint name="wrist_3"/>
                <inertial mass="0.15" pos="0 0.03 0" diaginertia="6e-5 5e-5 5e-5"/>
                <geom fromto="0 0 0 0 0.05 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="shoulder_pan_motor" joint="shoulder_pan" class="arm"/>
    <motor name="shoulder_lift_motor" joint="shoulder_lift" class="arm"/>
    <motor name="elbow_motor" joint="elbow" class="arm" ctrlrange="-80 80" forcerange="-80 80"/>
    <motor name="wrist_1_motor" joint="wrist_1" class="wrist"/>
    <motor name="wrist_2_motor" joint="wrist_2" class="wrist"/>
    <motor name="wrist_3_motor" joint="wrist_3" class="wrist"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -1.0 1.5 -2.0 -1.5708 0"/>
  </keyframe>
</mujoco>
