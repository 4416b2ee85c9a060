<!--
  The scaled planar 3-link arm of Luo et al., "Smooth computation without input delay: robust
  tube-based MPC for robot manipulator planning" (numeric simulation section): links
  l1 = l2 = sqrt(5), l3 = sqrt(10) (metres), hinge joints about one axis.

  Plane: the arm moves in the world x-z plane (gravity along -z). Every hinge axis is (0, -1, 0),
  so a positive joint angle turns a link from +x towards +z; the paper's planar coordinates are
  (px, py) = (x, z) and its absolute link angles are measured from +x.
  Zero configuration: all links along +x, so th1 = q1, th2 = q1 + q2, th3 = q1 + q2 + q3.
  Joint ranges: q1 in [pi/2, pi] is the paper's bound on th1 exactly; q2, q3 in [-pi, pi/2]
  is the loosest relative-angle box implied by 0 <= th2 <= pi and 0 <= th3 <= pi/2 (the paper's
  absolute bounds are not a box in q; the MPC enforces them, MuJoCo only the box).

  Links: uniform rods of 1 kg/m, radius 0.05 m (inertia of a solid cylinder about its COM).
  The payload is a point mass at the end effector (site "ee"); its mass is a plant parameter.
  Actuators: velocity servos (force = kv (ctrl - qdot)) whose ctrlrange is the image of the
  paper's |w_i| <= pi/16 under qdot = (w1, w2 - w1, w3 - w2). Link gravity is compensated by the
  drives (gravcomp + actuatorgravcomp, the usual gravity feed-forward); the payload is not.
  No contacts. implicitfast integrates the servo damping implicitly (stable at high kv).
-->
<mujoco model="paper_planar_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.5" actuatorgravcomp="true"/>
    <geom type="capsule" size="0.05" contype="0" conaffinity="0" density="0" rgba="0.6 0.6 0.7 1"/>
  </default>
  <worldbody>
    <geom name="base" type="box" size="0.3 0.3 0.1" pos="0 0 -0.1" rgba="0.3 0.3 0.3 1"/>
    <body name="link1" gravcomp="1">
      <joint name="joint1" range="1.5707963267948966 3.141592653589793"/>
      <inertial pos="1.118033988749895 0 0" mass="2.23606797749979"
                diaginertia="0.0027950849718747376 0.9330925331108499 0.9330925331108499"/>
      <geom fromto="0 0 0 2.23606797749979 0 0"/>
      <body name="link2" pos="2.23606797749979 0 0" gravcomp="1">
        <joint name="joint2" range="-3.141592653589793 1.5707963267948966"/>
        <inertial pos="1.118033988749895 0 0" mass="2.23606797749979"
                  diaginertia="0.0027950849718747376 0.9330925331108499 0.9330925331108499"/>
        <geom fromto="0 0 0 2.23606797749979 0 0"/>
        <body name="link3" pos="2.23606797749979 0 0" gravcomp="1">
          <joint name="joint3" range="-3.141592653589793 1.5707963267948966"/>
          <inertial pos="1.5811388300841898 0 0" mass="3.1622776601683795"
                    diaginertia="0.003952847075210475 2.6372078070112557 2.6372078070112557"/>
          <geom fromto="0 0 0 3.1622776601683795 0 0"/>
          <body name="payload" pos="3.1622776601683795 0 0">
            <inertial pos="0 0 0" mass="0.5" diaginertia="1e-6 1e-6 1e-6"/>
            <site name="ee" size="0.08" rgba="1 0.2 0.2 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="servo1" joint="joint1" kv="20000" ctrlrange="-0.19634954084936207 0.19634954084936207"/>
    <velocity name="servo2" joint="joint2" kv="10000" ctrlrange="-0.39269908169872414 0.39269908169872414"/>
    <velocity name="servo3" joint="joint3" kv="5000" ctrlrange="-0.39269908169872414 0.39269908169872414"/>
  </actuator>
</mujoco>
