<!--
  nrp UR5e arm model (MJCF, MuJoCo >= 3.11).  Written for this project from
  Universal Robots' published UR5e DH parameters and link masses; no meshes
  (capsules/cylinders only).  The link lengths are UR's DH lengths rounded to the
  millimetre, as in the MuJoCo Menagerie UR5e, so that our FK equals that
  reference model (UR's unrounded values: d1 0.1625, a3 -0.3922, d4 0.1333,
  d5 0.0997, d6 0.0996; the flange moves by at most 1.5 mm between the two).

  DH (UR convention, metres / radians):
      d     = [0.163,  0,      0,       0.134,  0.1,    0.1   ]
      a     = [0,     -0.425, -0.392,   0,      0,      0     ]
      alpha = [pi/2,   0,      0,       pi/2,  -pi/2,   0     ]

  Where each DH length appears below (body positions):
      d1 = shoulder_link z,   |a2| = forearm_link z,   |a3| = wrist_1_link z,
      d4 = upper_arm y + forearm y + wrist_2 y = 0.138 - 0.131 + 0.127,
      d5 = wrist_3_link z,    d6 = flange y.
  The 0.138 / -0.131 split of d4 is only where the upper-arm and forearm
  tubes sit along the (parallel) shoulder/elbow/wrist-1 axes; it does not
  change any FK of the flange.

  Frame conventions (identical to the MuJoCo Menagerie UR5e so that FK
  agrees): the model root ("mount") frame is the frame the robot is placed
  at; body `base` is the UR `base_link` frame, rotated +90 deg about z from
  the mount; every body frame and joint axis/zero matches the Menagerie
  model.  The UR controller's base frame (DH frame 0, the frame the teach
  pendant reports poses in) is the mount frame rotated -90 deg about z
  (sim.robot.T_MOUNT_URBASE).

  Inertials: UR's published UR5e link masses, centres of mass and inertia
  tensors (given at the COM in DH-frame orientation), re-expressed in the
  body frames below.

  Sites on body `flange` (child of wrist_3_link, located at DH frame 6 =
  the UR tool flange / ROS `tool0` frame, z out of the flange):
      flange     - tool flange frame, where end effectors are attached
      ft_sensor  - force/torque sensor frame (sensors ft_force / ft_torque
                   report the wrench the wrist applies to everything mounted
                   on the flange, in this site frame)
      tcp        - tool centre point of the bare arm (= flange).  When a
                   gripper is attached with sim.robot.robot_spec() this site
                   is replaced by the gripper's `tcp`.

  Control: one position servo per joint (actuator names = joint names
  without "_joint").  Gravity of the arm links is compensated through the
  actuators (gravcomp + actuatorgravcomp), like the UR controller does; the
  joint torque limits (150 Nm / 28 Nm) clamp servo + compensation together.
  Scenes should use integrator="implicitfast" (set by sim.robot helpers).
-->
<mujoco model="nrp_ur5e">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur5e">
      <joint axis="0 1 0" range="-6.283185307179586 6.283185307179586" armature="0.1" damping="1"/>
      <position ctrlrange="-6.283185307179586 6.283185307179586"/>
      <geom type="capsule" contype="1" conaffinity="1" group="0" condim="3"
            friction="0.8 0.005 0.0001" rgba="0.75 0.77 0.8 1"/>
      <site group="4" rgba="1 0.2 0.2 0.6" size="0.005"/>
      <!-- UR5e joint "size 3" (base, shoulder, elbow): 150 Nm -->
      <default class="ur5e_size3">
        <joint actuatorfrcrange="-150 150"/>
        <position kp="3500" dampratio="1"/>
        <default class="ur5e_size3_elbow">
          <joint range="-3.141592653589793 3.141592653589793"/>
          <position ctrlrange="-3.141592653589793 3.141592653589793"/>
        </default>
      </default>
      <!-- UR5e joint "size 1" (wrists): 28 Nm -->
      <default class="ur5e_size1">
        <joint actuatorfrcrange="-28 28"/>
        <position kp="1000" dampratio="1"/>
      </default>
      <default class="ur5e_blue">
        <geom rgba="0.49 0.678 0.8 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- base_link frame: mount frame rotated +90 deg about z -->
    <body name="base" childclass="ur5e" quat="0.7071067811865476 0 0 0.7071067811865476">
      <inertial mass="4.0" pos="0 0 0.03" diaginertia="0.0061063 0.0061063 0.01125"/>
      <geom name="base_collision" type="cylinder" size="0.075 0.045" pos="0 0 0.045"/>

      <body name="shoulder_link" pos="0 0 0.163" gravcomp="1">
        <inertial mass="3.761" pos="0 0.00193 -0.02561"
                  fullinertia="0.0070021 0.00657286 0.00648091 0.00001053 -0.00000073 0.00049994"/>
        <joint name="shoulder_pan_joint" class="ur5e_size3" axis="0 0 1" actuatorgravcomp="true"/>
        <geom name="shoulder_collision" class="ur5e_blue" size="0.06" fromto="0 0 -0.065 0 0 0.05"/>

        <body name="upper_arm_link" pos="0 0.138 0" quat="0.7071067811865476 0 0.7071067811865476 0" gravcomp="1">
          <inertial mass="8.058" pos="0 -0.02464 0.2125"
                  fullinertia="0.33388086 0.33247207 0.01505885 0.00000181 -0.000054 -0.00000563"/>
          <joint name="shoulder_lift_joint" class="ur5e_size3" actuatorgravcomp="true"/>
          <geom name="upper_arm_joint_collision" class="ur5e_blue" type="cylinder" size="0.06" fromto="0 -0.1 0 0 0.03 0"/>
          <geom name="upper_arm_collision" size="0.05" fromto="0 0 0.07 0 0 0.36"/>

          <body name="forearm_link" pos="0 -0.131 0.425" gravcomp="1">
            <inertial mass="2.846" pos="0 0.0195 0.2422"
                  fullinertia="0.07879254 0.0784851 0.00399632 0.0000066 -0.00001365 -0.00137272"/>
            <joint name="elbow_joint" class="ur5e_size3_elbow" actuatorgravcomp="true"/>
            <geom name="elbow_collision" class="ur5e_blue" type="cylinder" size="0.055" fromto="0 0.015 0 0 0.135 0"/>
            <geom name="forearm_collision" size="0.038" fromto="0 0 0.06 0 0 0.34"/>

            <body name="wrist_1_link" pos="0 0 0.392" quat="0.7071067811865476 0 0.7071067811865476 0" gravcomp="1">
              <inertial mass="1.37" pos="0 0.1245 0.01634"
                  fullinertia="0.00165491 0.00135962 0.00126279 -0.00000282 -0.00000438 0.00010157"/>
              <joint name="wrist_1_joint" class="ur5e_size1" actuatorgravcomp="true"/>
              <geom name="wrist_1_collision" class="ur5e_blue" type="cylinder" size="0.045" fromto="0 -0.035 0 0 0.085 0"/>

              <body name="wrist_2_link" pos="0 0.127 0" gravcomp="1">
                <inertial mass="1.3" pos="0 0.01634 0.0979"
                  fullinertia="0.00135617 0.00096614 0.00127827 0.00000444 0.00000274 0.00005048"/>
                <joint name="wrist_2_joint" class="ur5e_size1" axis="0 0 1" actuatorgravcomp="true"/>
                <geom name="wrist_2_collision" class="ur5e_blue" type="cylinder" size="0.045" fromto="0 0 -0.045 0 0 0.06"/>
                <geom name="wrist_3_joint_collision" class="ur5e_blue" type="cylinder" size="0.045" fromto="0 -0.035 0.1 0 0.055 0.1"/>

                <body name="wrist_3_link" pos="0 0 0.1" gravcomp="1">
                  <inertial mass="0.365" pos="0 0.098441 0"
                  fullinertia="0.00018694 0.00025756 0.00018908 -0.00000017 -0.00000006 0.00000092"/>
                  <joint name="wrist_3_joint" class="ur5e_size1" actuatorgravcomp="true"/>
                  <geom name="flange_collision" type="cylinder" size="0.0375" fromto="0 0.06 0 0 0.1 0"/>

                  <!-- DH frame 6 / tool0: z out of the flange -->
                  <body name="flange" pos="0 0.1 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
                    <site name="flange"/>
                    <site name="ft_sensor"/>
                    <site name="tcp"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="base" body2="shoulder_link"/>
    <exclude body1="shoulder_link" body2="upper_arm_link"/>
    <exclude body1="upper_arm_link" body2="forearm_link"/>
    <exclude body1="forearm_link" body2="wrist_1_link"/>
    <exclude body1="wrist_1_link" body2="wrist_2_link"/>
    <exclude body1="wrist_2_link" body2="wrist_3_link"/>
  </contact>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan_joint" class="ur5e_size3"/>
    <position name="shoulder_lift" joint="shoulder_lift_joint" class="ur5e_size3"/>
    <position name="elbow" joint="elbow_joint" class="ur5e_size3_elbow"/>
    <position name="wrist_1" joint="wrist_1_joint" class="ur5e_size1"/>
    <position name="wrist_2" joint="wrist_2_joint" class="ur5e_size1"/>
    <position name="wrist_3" joint="wrist_3_joint" class="ur5e_size1"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft_sensor"/>
    <torque name="ft_torque" site="ft_sensor"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="-1.5707963 -1.5707963 1.5707963 -1.5707963 -1.5707963 0"
         ctrl="-1.5707963 -1.5707963 1.5707963 -1.5707963 -1.5707963 0"/>
  </keyframe>
</mujoco>
