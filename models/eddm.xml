<!--
  EDDM: the planar two-link experimental direct-drive manipulator of the paper (§3.1), nominal set.

  The arm swings in the vertical x-z plane about two horizontal hinges (axis -y, so a positive
  angle swings the arm towards +x when seen from the "side" camera). q = (0, 0) hangs straight
  down, where the gravity torque is zero.

  Inertials are chosen so that MuJoCo's M(q), C(q, qd) qd and g(q) equal the paper's lumped model
  (33)-(36) exactly:
    p1 = m1 lc1^2 + I1 + m2 l1^2 + m2 lc2^2 + I2,  p2 = m2 lc2^2 + I2,  p3 = m2 l1 lc2,
    p4 = g (m1 lc1 + m2 l1),                       p5 = g m2 lc2,
  with l1 = g p3 / p5. Free choices: m1 = 23.9 kg and m2 = 3.88 kg (the arm's published masses).
  Solving for the nominal p1..p5 gives (written below at full precision: they parse to exactly
  the doubles that models/mjcf.py computes, which tests/test_mjcf.py checks):
    l1  = 0.45152876712328777 m   (joint 1 to joint 2)
    lc1 = 0.090760221798863436 m  (joint 1 to the centre of mass of link 1)
    lc2 = 0.04794707693601101 m   (joint 2 to the centre of mass of link 2)
    I1  = 1.2620781902678848 kg m^2   (link 1 about its centre of mass, around the hinge axis)
    I2  = 0.093080181915573892 kg m^2 (link 2 likewise)
  Only the inertia about the hinge axis (the y entry of diaginertia) enters the planar dynamics;
  the x entry equals it and the z entry (along the link) is a tenth of it, a thin-link shape that
  satisfies the triangle inequality.

  Friction (35): viscous friction is joint damping (fv1, fv2). Coulomb friction is MuJoCo's
  joint frictionloss. Joint 1's asymmetry (7.17 N m moving +, 8.05 N m moving -) is the mean
  7.61 N m as frictionloss plus a constant +0.44 N m torque from the zero-gain actuator
  "shoulder_coulomb_offset": moving + the net friction torque is -7.61 + 0.44 = -7.17 N m, moving -
  it is +7.61 + 0.44 = +8.05 N m, and at rest the joint breaks away at +7.17 N m or -8.05 N m.
  The friction constraint is made stiff (solreffriction time constant 2e-4 s = 2 timesteps,
  impedance 0.9999) so that a joint held below breakaway creeps less than 1e-4 rad per second.

  models/mjcf.py:build_model edits this file through MjSpec for other parameter sets and payloads.
-->
<mujoco model="eddm">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>

  <!-- Tp = 1e-4 s, the paper's simulation step. MuJoCo's Euler is semi-implicit (velocity first)
       and integrates joint damping implicitly; at this step both differ from the paper's explicit
       Euler by O(Tp). -->
  <option timestep="1e-4" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <statistic center="0 0 -0.3" extent="1.2"/>

  <default>
    <default class="eddm">
      <joint type="hinge" axis="0 -1 0" limited="false" solreffriction="0.0002 1"
             solimpfriction="0.9999 0.9999 0.001"/>
      <geom type="capsule" contype="0" conaffinity="0" group="1" density="0"/>
      <site type="sphere" size="0.015" group="2" rgba="0.9 0.3 0.2 1"/>
      <default class="motor">
        <motor ctrllimited="true"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.25 0.28 0.32"
             rgb2="0.2 0.22 0.26"/>
    <material name="grid" texture="grid" texrepeat="4 4"/>
    <material name="link1" rgba="0.25 0.45 0.75 1"/>
    <material name="link2" rgba="0.85 0.6 0.2 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0 -2 1.5" dir="0 1 -0.6"/>
    <!-- A back wall behind the plane of motion, for orientation only (contacts are disabled). -->
    <geom name="wall" type="plane" size="1.2 1.2 0.01" pos="0 0.2 -0.3" zaxis="0 -1 0" material="grid"
          contype="0" conaffinity="0"/>
    <camera name="side" pos="0 -2.2 -0.3" xyaxes="1 0 0 0 0 1"/>
    <site name="base" class="eddm" pos="0 0 0" size="0.03"/>

    <!-- Link 1: joint 1 at the world origin, joint 2 at distance l1 below it. -->
    <body name="link1" childclass="eddm" pos="0 0 0">
      <joint name="shoulder" damping="2.288" frictionloss="7.61"/>
      <inertial pos="0 0 -0.090760221798863436" mass="23.9"
                diaginertia="1.2620781902678848 1.2620781902678848 0.1262078190267885"/>
      <geom name="link1" fromto="0 0 0 0 0 -0.45152876712328777" size="0.03" material="link1"/>

      <!-- Link 2: joint 2 at the end of link 1. -->
      <body name="link2" pos="0 0 -0.45152876712328777">
        <joint name="elbow" damping="0.175" frictionloss="1.734"/>
        <inertial pos="0 0 -0.04794707693601101" mass="3.88"
                  diaginertia="0.093080181915573892 0.093080181915573892 0.00930801819155739"/>
        <site name="elbow" size="0.025"/>
        <!-- Visual length 0.168 m: the payload distance that best fits the paper's P1 set. -->
        <geom name="link2" fromto="0 0 0 0 0 -0.168" size="0.02" material="link2"/>
        <site name="tip" pos="0 0 -0.168"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Direct-drive torque motors, |u1| <= 200 N m, |u2| <= 15 N m. -->
    <motor name="shoulder_motor" class="motor" joint="shoulder" ctrlrange="-200 200"/>
    <motor name="elbow_motor" class="motor" joint="elbow" ctrlrange="-15 15"/>
    <!-- Constant +0.44 N m on joint 1 (zero gain, affine bias): Coulomb asymmetry of joint 1. -->
    <general name="shoulder_coulomb_offset" joint="shoulder" gainprm="0" biastype="affine"
             biasprm="0.44 0 0"/>
  </actuator>

  <keyframe>
    <key name="hanging" qpos="0 0" qvel="0 0"/>
  </keyframe>
</mujoco>
