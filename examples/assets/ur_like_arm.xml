<!--
  A six-joint industrial arm written by hand in this project the way published MJCF arms are
  (a UR5e-style chain after the layout of MuJoCo Menagerie's universal_robots_ur5e/ur5e.xml,
  from memory, not copied from it: capsules instead of meshes, our own rounded masses, gains
  and poses; a stand-in, not the published file): every joint driven by a position servo
  (<general biastype="affine">), the tool point a site (`attachment_site`, 0.1 m along
  wrist_3_link's y axis, its z axis pointing out of the flange), a `home` keyframe sized for
  all six joints (qpos and ctrl), the default Euler integrator, gravity on.
  examples/mjcf_arm.py and tests/test_mjcf.py load it unchanged.
-->
<mujoco model="ur_like_arm">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319" armature="0.1" damping="0.5"/>
    <geom type="capsule" size="0.04" contype="0" conaffinity="0" density="0"/>
    <default class="size3">
      <general gaintype="fixed" biastype="affine" ctrlrange="-6.2831 6.2831" gainprm="2000"
               biasprm="0 -2000 -400" forcerange="-150 150"/>
    </default>
    <default class="size1">
      <general gaintype="fixed" biastype="affine" ctrlrange="-6.2831 6.2831" gainprm="500"
               biasprm="0 -500 -100" forcerange="-28 28"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <inertial pos="0 0 0" mass="4" diaginertia="0.0044 0.0044 0.0072"/>
      <body name="shoulder_link" pos="0 0 0.163">
        <inertial pos="0 0 0" mass="3.7" diaginertia="0.0103 0.0103 0.0067"/>
        <joint name="shoulder_pan_joint" axis="0 0 1"/>
        <geom fromto="0 0 -0.05 0 0 0.05"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <inertial pos="0 0 0.2125" mass="8.4" diaginertia="0.134 0.134 0.0151"/>
          <joint name="shoulder_lift_joint"/>
          <geom fromto="0 0 0 0 0 0.425"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <inertial pos="0 0 0.196" mass="2.3" diaginertia="0.0312 0.0312 0.004"/>
            <joint name="elbow_joint" range="-3.1415 3.1415"/>
            <geom fromto="0 0 0 0 0 0.392"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <inertial pos="0 0.127 0" mass="1.2" diaginertia="0.0026 0.0026 0.0022"/>
              <joint name="wrist_1_joint"/>
              <geom fromto="0 0 0 0 0.127 0"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <inertial pos="0 0 0.1" mass="1.2" diaginertia="0.0026 0.0026 0.0022"/>
                <joint name="wrist_2_joint" axis="0 0 1"/>
                <geom fromto="0 0 0 0 0 0.1"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <inertial pos="0 0.07 0" mass="0.4" diaginertia="0.0002 0.0002 0.0003"/>
                  <joint name="wrist_3_joint"/>
                  <geom fromto="0 0 0 0 0.1 0"/>
                  <site name="attachment_site" pos="0 0.1 0" quat="1 -1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general class="size3" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <general class="size3" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <general class="size3" name="elbow" joint="elbow_joint"/>
    <general class="size1" name="wrist_1" joint="wrist_1_joint"/>
    <general class="size1" name="wrist_2" joint="wrist_2_joint"/>
    <general class="size1" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>
  <keyframe>
    <!-- Our own pose: shoulder_lift, elbow, wrist_1 at examples/mjcf_arm.py's start, the other
         three away from 0 (a loader that locks them must drop their values, not keep them). -->
    <key name="home" qpos="0.4 -1.2 1.0 -0.5 0.7 -0.3" ctrl="0.4 -1.2 1.0 -0.5 0.7 -0.3"/>
  </keyframe>
</mujoco>
