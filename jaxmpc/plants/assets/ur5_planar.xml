<!--
  UR5 (CB3) with joints 1 (shoulder_pan), 5 (wrist_2) and 6 (wrist_3) locked at 0, so that
  shoulder_lift, elbow and wrist_1 (parallel axes) move the arm in one vertical plane.

  Source: Universal Robots, "DH parameters for calculations of kinematics and dynamics",
  https://www.universal-robots.com/articles/ur/application-installation/dh-parameters-for-calculations-of-kinematics-and-dynamics/
    UR5:  d1 = 0.089159, a2 = -0.425, a3 = -0.39225, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823,
          alpha = (pi/2, 0, 0, pi/2, -pi/2, 0), all DH theta offsets 0,
          masses (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879) kg,
          centres of mass in DH frame i: (0, -0.02561, 0.00193), (0.2125, 0, 0.11336),
          (0.15, 0, 0.0265), (0, -0.0018, 0.01634), (0, 0.0018, 0.01634), (0, 0, -0.001159).
  UR does not publish inertia tensors for the UR5; as in ros-industrial ur_description, each link
  is approximated by a solid cylinder of radius 0.06 m along the link. Joint speed limit
  180 deg/s (UR5 spec) -> ctrlrange +-pi; torque limits 150 Nm (shoulder, elbow), 28 Nm (wrist);
  gearbox rotor inertia approximated by armature 0.1 kg m^2.

  Bodies follow the DH convention: body i's frame is DH frame i-1 turned by joint i about its
  z axis, and body i+1 sits at Tz(d_i) Tx(a_i) Rx(alpha_i) in it, so the MuJoCo joint angles are
  the UR joint angles (zero pose: arm stretched horizontally along base -x).
  Centres of mass below are (a_i, 0, d_i) + Rx(alpha_i) c_i.

  Plane: the hinge axes are world (0, -1, 0), so the plane is world x-z; planar coordinates are
  (px, py) = (x, z - d1) relative to the shoulder_lift axis, absolute angles from +x:
    th1 = q2 + pi,  th2 = th1 + q3,  th3 = th2 + q4 + pi/2,
  links l1 = 0.425, l2 = 0.39225, l3 = d5 = 0.09465 (d4 + d6 = 0.19145 is out of plane).
  Link gravity is compensated by the drives (gravcomp); the payload at tool0 is not.
-->
<mujoco model="ur5_planar">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="1.0" armature="0.1" actuatorgravcomp="true"/>
    <geom type="capsule" size="0.045" contype="0" conaffinity="0" density="0" rgba="0.7 0.7 0.75 1"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.075 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.3 1"/>
    <body name="shoulder_link">
      <!-- shoulder_pan_joint locked at 0 (removed) -->
      <inertial pos="0 -0.00193 0.063549" mass="3.7" diaginertia="0.0102675 0.0102675 0.00666"/>
      <geom fromto="0 0 0 0 0 0.089159"/>
      <body name="upper_arm_link" pos="0 0 0.089159" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
        <joint name="shoulder_lift_joint" range="-6.283185307179586 6.283185307179586"/>
        <inertial pos="-0.2125 0 0.11336" mass="8.393"
                  diaginertia="0.0151074 0.13388583541666668 0.13388583541666668"/>
        <geom fromto="0 0 0 -0.425 0 0"/>
        <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
          <joint name="elbow_joint" range="-3.141592653589793 3.141592653589793"/>
          <inertial pos="-0.24225 0 0.0265" mass="2.275"
                    diaginertia="0.004095 0.031216803515624992 0.031216803515624992"/>
          <geom fromto="0 0 0 -0.39225 0 0"/>
          <body name="wrist_1_link" pos="-0.39225 0 0" gravcomp="1">
            <joint name="wrist_1_joint" range="-6.283185307179586 6.283185307179586"/>
            <inertial pos="0 -0.01634 0.10735" mass="1.219" diaginertia="0.0025599 0.0025599 0.0021942"/>
            <geom fromto="0 0 0 0 0 0.10915"/>
            <body name="wrist_2_link" pos="0 0 0.10915" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
              <!-- wrist_2_joint locked at 0 (removed) -->
              <inertial pos="0 0.01634 0.09285" mass="1.219" diaginertia="0.0025599 0.0025599 0.0021942"/>
              <geom fromto="0 0 0 0 0 0.09465"/>
              <body name="wrist_3_link" pos="0 0 0.09465" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1">
                <!-- wrist_3_joint locked at 0 (removed) -->
                <inertial pos="0 0 0.081141" mass="0.1879" diaginertia="0.00019416 0.00019416 0.00033822"/>
                <geom fromto="0 0 0 0 0 0.0823"/>
                <body name="tool0" pos="0 0 0.0823">
                  <inertial pos="0 0 0" mass="0.5" diaginertia="1e-6 1e-6 1e-6"/>
                  <site name="ee" size="0.02" rgba="1 0.2 0.2 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="shoulder_lift" joint="shoulder_lift_joint" kv="300" ctrlrange="-3.141592653589793 3.141592653589793" forcerange="-150 150"/>
    <velocity name="elbow" joint="elbow_joint" kv="200" ctrlrange="-3.141592653589793 3.141592653589793" forcerange="-150 150"/>
    <velocity name="wrist_1" joint="wrist_1_joint" kv="30" ctrlrange="-3.141592653589793 3.141592653589793" forcerange="-28 28"/>
  </actuator>
</mujoco>
