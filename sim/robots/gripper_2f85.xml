<!--
  nrp two-finger parallel gripper with Robotiq 2F-85 dimensions (MJCF,
  MuJoCo >= 3.11).  Our own simplified model, no meshes: the 2F-85's
  linkage is replaced by two straight slide (prismatic) fingers, which is
  the motion of the real fingertips when they are parallel.

  Frame: the root body `gripper_base` is mounted with its origin on the
  tool flange face, z pointing out of the flange (approach direction),
  x the closing direction of the fingers.  Use sim.robot.robot_spec() to
  attach it to the UR5e's `flange` site.

  Dimensions / mass (2F-85 data sheet scale):
      stroke 0 .. 85 mm (pad-to-pad opening), 42.5 mm per finger
      flange -> fingertip (pad) centre: 0.150 m   (site `tcp`)
      flange -> finger end:             0.169 m
      pads 37 x 22 mm, high friction, condim 4 (torsional friction)
      total mass 0.90 kg (housing 0.75 kg + 2 x 0.075 kg fingers)

  Joints: `left_finger_joint`, `right_finger_joint` (slide, metres of travel
  of each pad towards the centre, 0 = fully open, 0.0425 = closed), coupled
  by a joint equality so they move symmetrically.

  Actuator `gripper`: ctrl = commanded pad-to-pad OPENING WIDTH in metres
  (0.085 = fully open, 0.0 = fully closed).  It is a position servo on the
  tendon `gripper_closure` = mean finger travel (left + right) / 2:
      force = kp * ((0.085 - ctrl) / 2 - closure) - kv * d(closure)/dt,
  clamped to +-gripper force range (60 N on the tendon, i.e. ~30 N squeeze
  per pad, within the 2F-85's 20..235 N).  Closing on an object therefore
  squeezes it with the saturated force.
-->
<mujoco model="nrp_gripper_2f85">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="g2f85">
      <geom contype="1" conaffinity="1" group="0" condim="3" friction="0.8 0.005 0.0001"
            rgba="0.15 0.15 0.15 1"/>
      <site group="4" size="0.005" rgba="0.2 1 0.2 0.6"/>
      <joint type="slide" axis="-1 0 0" range="0 0.0425" armature="0.01" damping="2"/>
      <default class="g2f85_pad">
        <geom type="box" size="0.0035 0.011 0.0185" pos="0.0035 0 0.15" condim="4"
              friction="1.5 0.02 0.0002" solref="0.005 1" solimp="0.95 0.99 0.001"
              priority="1" rgba="0.45 0.45 0.45 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="gripper_base" childclass="g2f85" gravcomp="1">
      <inertial mass="0.75" pos="0 0 0.06" diaginertia="0.00085 0.00138 0.00098"/>
      <geom name="gripper_coupling" type="cylinder" size="0.0375 0.01" pos="0 0 0.01"/>
      <geom name="gripper_housing" type="box" size="0.055 0.03 0.04" pos="0 0 0.06"/>
      <site name="tcp" pos="0 0 0.15"/>

      <!-- left finger: frame at x = +0.0425 (open pad face), x points outward -->
      <body name="left_finger" pos="0.0425 0 0" gravcomp="1">
        <inertial mass="0.075" pos="0.01 0 0.135" diaginertia="0.000034 0.000033 0.0000055"/>
        <joint name="left_finger_joint"/>
        <geom name="left_finger_link" type="box" size="0.005 0.011 0.035" pos="0.012 0 0.134"/>
        <geom name="left_pad" class="g2f85_pad"/>
      </body>

      <!-- right finger: mirror image (rotated 180 deg about z) -->
      <body name="right_finger" pos="-0.0425 0 0" quat="0 0 0 1" gravcomp="1">
        <inertial mass="0.075" pos="0.01 0 0.135" diaginertia="0.000034 0.000033 0.0000055"/>
        <joint name="right_finger_joint"/>
        <geom name="right_finger_link" type="box" size="0.005 0.011 0.035" pos="0.012 0 0.134"/>
        <geom name="right_pad" class="g2f85_pad"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="gripper_closure">
      <joint joint="left_finger_joint" coef="0.5"/>
      <joint joint="right_finger_joint" coef="0.5"/>
    </fixed>
  </tendon>

  <equality>
    <joint name="finger_coupling" joint1="right_finger_joint" joint2="left_finger_joint"
           polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- force = gain*ctrl + b0 + b1*closure + b2*closure_vel ; kp = 1500 N/m -->
    <general name="gripper" tendon="gripper_closure" ctrlrange="0 0.085"
             forcerange="-60 60" gaintype="fixed" biastype="affine"
             gainprm="-750" biasprm="63.75 -1500 -40"/>
  </actuator>
</mujoco>
