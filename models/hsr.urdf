<?xml version="1.0"?>
<!--
  kiip_hsr: Toyota HSR-B (hsrb4s) for Drake, primitive geometry only (boxes and cylinders, no meshes).

  Kinematics (joint names, parents/children, origins, axes, position/velocity/effort limits, mimics)
  are the real hsrb4s values, from /work/shared/hsr_kinematics.md (sections 2-5; source S1 =
  hsr-project/hsrb_description robots/hsrb4s.urdf). Simplifications:
    * world -> base_footprint is a planar joint (x, y, yaw) standing in for the odom_x/odom_y/odom_t
      virtual joints; wheels, casters, bumpers, lasers, IMU and stereo cameras are left out.
    * wrist_roll_joint drives wrist_roll_link directly (as in TRI's hsr_description 1.1.0): the two
      F/T-sensor joints of S1 cancel each other.
  Geometry: bounding boxes of the collision meshes (sheet section 6), each as a visual AND a
  collision. The finger boxes are Toyota's own primitives (hsrb_common hand_v0). The head boxes are
  cut so that every head/camera box lies behind the lens (z < 0 in head_rgbd_sensor_link) or outside
  the 60 deg x 46.8 deg frustum of the head RGB-D camera, which therefore never sees its own head.
  Inertials: the S1 masses, with solid-box inertias of each link's bounding box.
  Mimic couplings are also enforced in code (kiip_drake/robot.py, HsrCoupling); see the note there on
  what Drake does with <mimic>.
  Units: m, rad, kg, m/s, rad/s, N, N*m.
-->
<robot name="hsrb" xmlns:drake="http://drake.mit.edu">
  <material name="body_main"><color rgba="0.85 0.85 0.85 1"/></material>
  <material name="body_sub"><color rgba="0.33 0.33 0.33 1"/></material>
  <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="finger"><color rgba="0.25 0.25 0.28 1"/></material>

  <!-- ============================== base ============================== -->
  <link name="world"/>
  <joint name="base_planar_joint" type="planar">
    <!-- x, y, yaw of base_footprint on the floor (odom_x, odom_y, odom_t). Drake ignores URDF limits on planar joints; kiip_drake.robot.add_hsr sets the velocity limits 0.2 m/s, 0.2 m/s, 1.0 rad/s (S6). -->
    <parent link="world"/>
    <child link="base_footprint"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="base_footprint">
    <!-- carries the mass of S1's base_roll_link (the steered drive-wheel module, 10.24 kg), which this model leaves out -->
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="10.24"/>
      <inertia ixx="9.3525e-02" ixy="0" ixz="0" iyy="9.3525e-02" iyz="0" izz="1.5360e-01"/>
    </inertial>
  </link>
  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <!-- base.stl: lower disc r 0.219 for z 0.012..0.14, body column x -0.187..0.038, y +-0.187, z 0.14..0.70 -->
    <inertial>
      <origin xyz="0 0 0.3585" rpy="0 0 0"/>
      <mass value="50"/>
      <inertia ixx="2.7859e+00" ixy="0" ixz="0" iyy="2.7931e+00" iyz="0" izz="1.5769e+00"/>
    </inertial>
    <visual name="base_disc">
      <origin xyz="0 0 0.076" rpy="0 0 0"/>
      <geometry><cylinder radius="0.219" length="0.128"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="base_disc">
      <origin xyz="0 0 0.076" rpy="0 0 0"/>
      <geometry><cylinder radius="0.219" length="0.128"/></geometry>
    </collision>
    <visual name="base_column">
      <origin xyz="-0.0745 0 0.42" rpy="0 0 0"/>
      <geometry><box size="0.225 0.374 0.56"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="base_column">
      <origin xyz="-0.0745 0 0.42" rpy="0 0 0"/>
      <geometry><box size="0.225 0.374 0.56"/></geometry>
    </collision>
  </link>

  <!-- ============================== torso and head ============================== -->
  <joint name="torso_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="torso_lift_link"/>
    <origin xyz="0 0 0.752" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.345" velocity="0.1" effort="300"/>
    <mimic joint="arm_lift_joint" multiplier="0.5" offset="0"/>
  </joint>
  <link name="torso_lift_link">
    <!-- torso.stl, hangs below the joint and slides inside the body column -->
    <inertial>
      <origin xyz="-0.0385 0 -0.3165" rpy="0 0 0"/>
      <mass value="3.42"/>
      <inertia ixx="9.3215e-02" ixy="0" ixz="0" iyy="9.4459e-02" iyz="0" izz="1.2099e-02"/>
    </inertial>
    <visual name="torso">
      <origin xyz="-0.0385 0 -0.3165" rpy="0 0 0"/>
      <geometry><box size="0.153 0.138 0.555"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="torso">
      <origin xyz="-0.0385 0 -0.3165" rpy="0 0 0"/>
      <geometry><box size="0.153 0.138 0.555"/></geometry>
    </collision>
  </link>
  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="head_pan_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.84" upper="1.75" velocity="1" effort="100"/>
  </joint>
  <link name="head_pan_link">
    <inertial>
      <origin xyz="-0.007 0.0005 -0.0125" rpy="0 0 0"/>
      <mass value="0.572"/>
      <inertia ixx="9.8927e-04" ixy="0" ixz="0" iyy="7.8369e-04" iyz="0" izz="1.2367e-03"/>
    </inertial>
    <visual name="head_pan">
      <origin xyz="-0.007 0.0005 -0.0125" rpy="0 0 0"/>
      <geometry><box size="0.104 0.123 0.075"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="head_pan">
      <origin xyz="-0.007 0.0005 -0.0125" rpy="0 0 0"/>
      <geometry><box size="0.104 0.123 0.075"/></geometry>
    </collision>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/>
    <child link="head_tilt_link"/>
    <origin xyz="0.02 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.57" upper="0.52" velocity="1" effort="100"/>
  </joint>
  <link name="head_tilt_link">
    <!-- head.stl bounding box x -0.150..0.044, y -0.108..0.110, z -0.026..0.250, split at the lens (x = -0.0798) into a rear block behind the lens and a chin below the camera's lower frustum plane (top z 0.155 < 0.2152 - 0.433 * 0.124) -->
    <inertial>
      <origin xyz="-0.053 0.001 0.112" rpy="0 0 0"/>
      <mass value="2.124"/>
      <inertia ixx="2.1895e-02" ixy="0" ixz="0" iyy="2.0145e-02" iyz="0" izz="1.5073e-02"/>
    </inertial>
    <visual name="head_rear">
      <origin xyz="-0.116 0.001 0.112" rpy="0 0 0"/>
      <geometry><box size="0.068 0.218 0.276"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="head_rear">
      <origin xyz="-0.116 0.001 0.112" rpy="0 0 0"/>
      <geometry><box size="0.068 0.218 0.276"/></geometry>
    </collision>
    <visual name="head_chin">
      <origin xyz="-0.019 0.001 0.0645" rpy="0 0 0"/>
      <geometry><box size="0.126 0.218 0.181"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="head_chin">
      <origin xyz="-0.019 0.001 0.0645" rpy="0 0 0"/>
      <geometry><box size="0.126 0.218 0.181"/></geometry>
    </collision>
  </link>
  <joint name="head_rgbd_sensor_joint" type="fixed">
    <!-- optical frame of the Xtion: +z out of the lens, +x right, +y down (Drake camera convention) -->
    <parent link="head_tilt_link"/>
    <child link="head_rgbd_sensor_link"/>
    <origin xyz="-0.079796 0.022 0.215172" rpy="-1.57079632679 0 -1.57079632679"/>
  </joint>
  <link name="head_rgbd_sensor_link">
    <!-- xtion.stl x -0.068..0.113, y -0.013..0.030, z -0.033..0.003 (optical axes); the front 3 mm are cut off (z <= -0.002) to keep the bar behind the lens. Mass: the xacro's 0.25 kg. -->
    <inertial>
      <origin xyz="0.0225 0.0085 -0.0175" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="5.8542e-05" ixy="0" ixz="0" iyy="7.0254e-04" iyz="0" izz="7.2104e-04"/>
    </inertial>
    <visual name="xtion">
      <origin xyz="0.0225 0.0085 -0.0175" rpy="0 0 0"/>
      <geometry><box size="0.181 0.043 0.031"/></geometry>
      <material name="black"/>
    </visual>
    <collision name="xtion">
      <origin xyz="0.0225 0.0085 -0.0175" rpy="0 0 0"/>
      <geometry><box size="0.181 0.043 0.031"/></geometry>
    </collision>
  </link>

  <!-- ============================== arm ============================== -->
  <joint name="arm_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="arm_lift_link"/>
    <origin xyz="0 0 0.34" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.69" velocity="0.2" effort="300"/>
  </joint>
  <link name="arm_lift_link">
    <!-- shoulder.stl -->
    <inertial>
      <origin xyz="0.112 0.034 -0.0515" rpy="0 0 0"/>
      <mass value="1.276"/>
      <inertia ixx="8.3847e-03" ixy="0" ixz="0" iyy="5.1284e-03" iyz="0" izz="6.8504e-03"/>
    </inertial>
    <visual name="shoulder">
      <origin xyz="0.112 0.034 -0.0515" rpy="0 0 0"/>
      <geometry><box size="0.13 0.218 0.177"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="shoulder">
      <origin xyz="0.112 0.034 -0.0515" rpy="0 0 0"/>
      <geometry><box size="0.13 0.218 0.177"/></geometry>
    </collision>
  </link>
  <joint name="arm_flex_joint" type="revolute">
    <parent link="arm_lift_link"/>
    <child link="arm_flex_link"/>
    <origin xyz="0.141 0.078 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.62" upper="0" velocity="1.2" effort="100"/>
  </joint>
  <link name="arm_flex_link">
    <!-- arm_flex.stl (upper arm) -->
    <inertial>
      <origin xyz="-0.001 0.0085 0.0995" rpy="0 0 0"/>
      <mass value="1.339"/>
      <inertia ixx="9.7919e-03" ixy="0" ixz="0" iyy="8.9607e-03" iyz="0" izz="2.1202e-03"/>
    </inertial>
    <visual name="arm_flex">
      <origin xyz="-0.001 0.0085 0.0995" rpy="0 0 0"/>
      <geometry><box size="0.076 0.115 0.273"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="arm_flex">
      <origin xyz="-0.001 0.0085 0.0995" rpy="0 0 0"/>
      <geometry><box size="0.076 0.115 0.273"/></geometry>
    </collision>
  </link>
  <joint name="arm_roll_joint" type="revolute">
    <parent link="arm_flex_link"/>
    <child link="arm_roll_link"/>
    <origin xyz="0.005 0 0.345" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="3.84" velocity="2" effort="100"/>
  </joint>
  <link name="arm_roll_link">
    <!-- arm_roll.stl (forearm) -->
    <inertial>
      <origin xyz="-0.006 0.0055 -0.04" rpy="0 0 0"/>
      <mass value="0.248"/>
      <inertia ixx="6.2779e-04" ixy="0" ixz="0" iyy="5.0162e-04" iyz="0" izz="3.6491e-04"/>
    </inertial>
    <visual name="arm_roll">
      <origin xyz="-0.006 0.0055 -0.04" rpy="0 0 0"/>
      <geometry><box size="0.076 0.109 0.136"/></geometry>
      <material name="body_main"/>
    </visual>
    <collision name="arm_roll">
      <origin xyz="-0.006 0.0055 -0.04" rpy="0 0 0"/>
      <geometry><box size="0.076 0.109 0.136"/></geometry>
    </collision>
  </link>
  <joint name="wrist_flex_joint" type="revolute">
    <parent link="arm_roll_link"/>
    <child link="wrist_flex_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.92" upper="1.22" velocity="1.5" effort="100"/>
  </joint>
  <link name="wrist_flex_link">
    <!-- S1's collision cylinder: r 0.017, length 0.04, centred at z 0.03 -->
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.681"/>
      <inertia ixx="1.4000e-04" ixy="0" ixz="0" iyy="1.4000e-04" iyz="0" izz="9.8405e-05"/>
    </inertial>
    <visual name="wrist_flex">
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.017" length="0.04"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="wrist_flex">
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.017" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="wrist_roll_joint" type="revolute">
    <!-- drives wrist_roll_link directly (S4); in S1 it drives wrist_ft_sensor_mount_link and two F/T-sensor joints (0.0735, roll pi, then back) cancel out -->
    <parent link="wrist_flex_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.92" upper="3.67" velocity="1.5" effort="100"/>
  </joint>
  <link name="wrist_roll_link">
    <!-- wrist_roll.stl -->
    <inertial>
      <origin xyz="-0.008 0 0.094" rpy="0 0 0"/>
      <mass value="0.762"/>
      <inertia ixx="1.1981e-03" ixy="0" ixz="0" iyy="9.2380e-04" iyz="0" izz="1.0470e-03"/>
    </inertial>
    <visual name="wrist_roll">
      <origin xyz="-0.008 0 0.094" rpy="0 0 0"/>
      <geometry><box size="0.078 0.102 0.092"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="wrist_roll">
      <origin xyz="-0.008 0 0.094" rpy="0 0 0"/>
      <geometry><box size="0.078 0.102 0.092"/></geometry>
    </collision>
  </link>
  <joint name="hand_palm_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="hand_palm_link"/>
    <origin xyz="0.012 0 0.1405" rpy="0 0 3.14159265359"/>
  </joint>

  <!-- ============================== hand (hand_v0) ============================== -->
  <link name="hand_palm_link">
    <!-- palm.stl; +z is the approach direction, the fingers close along +-y -->
    <inertial>
      <origin xyz="0 0 -0.024" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="7.3800e-05" ixy="0" ixz="0" iyy="4.5000e-05" iyz="0" izz="6.1200e-05"/>
    </inertial>
    <visual name="palm">
      <origin xyz="0 0 -0.024" rpy="0 0 0"/>
      <geometry><box size="0.036 0.06 0.048"/></geometry>
      <material name="body_sub"/>
    </visual>
    <collision name="palm">
      <origin xyz="0 0 -0.024" rpy="0 0 0"/>
      <geometry><box size="0.036 0.06 0.048"/></geometry>
    </collision>
  </link>
  <joint name="hand_camera_frame_joint" type="fixed">
    <parent link="hand_palm_link"/>
    <child link="hand_camera_frame"/>
    <origin xyz="0.039 0 -0.0045" rpy="0 0 0"/>
  </joint>
  <link name="hand_camera_frame">
    <!-- hand camera (RGB only), looks along +z -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1.6667e-08" ixy="0" ixz="0" iyy="1.6667e-08" iyz="0" izz="1.6667e-08"/>
    </inertial>
  </link>
  <joint name="hand_motor_joint" type="revolute">
    <!-- the one actuated gripper DOF; > 0 opens -->
    <parent link="hand_palm_link"/>
    <child link="hand_motor_dummy_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.798" upper="1.24" velocity="1" effort="100"/>
  </joint>
  <link name="hand_motor_dummy_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="1.6667e-07" ixy="0" ixz="0" iyy="1.6667e-07" iyz="0" izz="1.6667e-07"/>
    </inertial>
  </link>
  <!-- left finger -->
  <joint name="hand_l_proximal_joint" type="revolute">
    <parent link="hand_palm_link"/>
    <child link="hand_l_proximal_link"/>
    <origin xyz="-0.01675 -0.0245 -0.0175" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.798" upper="1.24" velocity="1" effort="100"/>
    <mimic joint="hand_motor_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="hand_l_proximal_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="3.3333e-07" ixy="0" ixz="0" iyy="3.3333e-07" iyz="0" izz="3.3333e-07"/>
    </inertial>
  </link>
  <joint name="hand_l_spring_proximal_joint" type="revolute">
    <!-- passive spring; 0 = rigid finger -->
    <parent link="hand_l_proximal_link"/>
    <child link="hand_l_spring_proximal_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.698" velocity="1" effort="10"/>
  </joint>
  <link name="hand_l_spring_proximal_link">
    <!-- Toyota's primitive box (hsrb_common hand_v0) -->
    <inertial>
      <origin xyz="0.0169 -0.004125 0.035" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="6.7762e-06" ixy="0" ixz="0" iyy="1.0672e-05" iyz="0" izz="5.7145e-06"/>
    </inertial>
    <visual name="l_spring_proximal">
      <origin xyz="0.0169 -0.004125 0.035" rpy="0 0 0"/>
      <geometry><box size="0.0362 0.01575 0.04"/></geometry>
      <material name="finger"/>
    </visual>
    <collision name="l_spring_proximal">
      <origin xyz="0.0169 -0.004125 0.035" rpy="0 0 0"/>
      <geometry><box size="0.0362 0.01575 0.04"/></geometry>
    </collision>
  </link>
  <joint name="hand_l_mimic_distal_joint" type="revolute">
    <parent link="hand_l_spring_proximal_link"/>
    <child link="hand_l_mimic_distal_link"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.698" upper="0" velocity="1" effort="100"/>
    <mimic joint="hand_l_spring_proximal_joint" multiplier="-1" offset="0"/>
  </joint>
  <link name="hand_l_mimic_distal_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="3.3333e-07" ixy="0" ixz="0" iyy="3.3333e-07" iyz="0" izz="3.3333e-07"/>
    </inertial>
  </link>
  <joint name="hand_l_distal_joint" type="revolute">
    <!-- keeps the distal pads nearly parallel (the gripper acts as a parallel gripper) -->
    <parent link="hand_l_mimic_distal_link"/>
    <child link="hand_l_distal_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.24" upper="0.798" velocity="1" effort="100"/>
    <mimic joint="hand_motor_joint" multiplier="-1" offset="-0.087"/>
  </joint>
  <link name="hand_l_distal_link">
    <!-- Toyota's primitive boxes: the inner pad and the finger body -->
    <inertial>
      <origin xyz="0.02 0.0045 0.0205" rpy="0 0 0"/>
      <mass value="0.028"/>
      <inertia ixx="5.8847e-06" ixy="0" ixz="0" iyy="7.6557e-06" iyz="0" izz="5.6957e-06"/>
    </inertial>
    <visual name="l_distal_pad">
      <origin xyz="0.02 0.014 0.025" rpy="0 0 0"/>
      <geometry><box size="0.04 0.01 0.032"/></geometry>
      <material name="black"/>
    </visual>
    <collision name="l_distal_pad">
      <origin xyz="0.02 0.014 0.025" rpy="0 0 0"/>
      <geometry><box size="0.04 0.01 0.032"/></geometry>
    </collision>
    <visual name="l_distal_body">
      <origin xyz="0.02 0.0015 0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.023 0.04"/></geometry>
      <material name="finger"/>
    </visual>
    <collision name="l_distal_body">
      <origin xyz="0.02 0.0015 0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.023 0.04"/></geometry>
    </collision>
  </link>
  <joint name="hand_l_finger_tip_frame_joint" type="fixed">
    <parent link="hand_l_distal_link"/>
    <child link="hand_l_finger_tip_frame"/>
    <origin xyz="0.01675 0.01865 0.04289" rpy="-1.57079632679 0 0"/>
  </joint>
  <link name="hand_l_finger_tip_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1.6667e-08" ixy="0" ixz="0" iyy="1.6667e-08" iyz="0" izz="1.6667e-08"/>
    </inertial>
  </link>
  <!-- right finger -->
  <joint name="hand_r_proximal_joint" type="revolute">
    <parent link="hand_palm_link"/>
    <child link="hand_r_proximal_link"/>
    <origin xyz="-0.01675 0.0245 -0.0175" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.798" upper="1.24" velocity="1" effort="100"/>
    <mimic joint="hand_motor_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="hand_r_proximal_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="3.3333e-07" ixy="0" ixz="0" iyy="3.3333e-07" iyz="0" izz="3.3333e-07"/>
    </inertial>
  </link>
  <joint name="hand_r_spring_proximal_joint" type="revolute">
    <!-- passive spring; 0 = rigid finger -->
    <parent link="hand_r_proximal_link"/>
    <child link="hand_r_spring_proximal_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.698" velocity="1" effort="10"/>
  </joint>
  <link name="hand_r_spring_proximal_link">
    <!-- Toyota's primitive box (hsrb_common hand_v0) -->
    <inertial>
      <origin xyz="0.0169 0.004125 0.035" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="6.7762e-06" ixy="0" ixz="0" iyy="1.0672e-05" iyz="0" izz="5.7145e-06"/>
    </inertial>
    <visual name="r_spring_proximal">
      <origin xyz="0.0169 0.004125 0.035" rpy="0 0 0"/>
      <geometry><box size="0.0362 0.01575 0.04"/></geometry>
      <material name="finger"/>
    </visual>
    <collision name="r_spring_proximal">
      <origin xyz="0.0169 0.004125 0.035" rpy="0 0 0"/>
      <geometry><box size="0.0362 0.01575 0.04"/></geometry>
    </collision>
  </link>
  <joint name="hand_r_mimic_distal_joint" type="revolute">
    <parent link="hand_r_spring_proximal_link"/>
    <child link="hand_r_mimic_distal_link"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.698" upper="0" velocity="1" effort="100"/>
    <mimic joint="hand_r_spring_proximal_joint" multiplier="-1" offset="0"/>
  </joint>
  <link name="hand_r_mimic_distal_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="3.3333e-07" ixy="0" ixz="0" iyy="3.3333e-07" iyz="0" izz="3.3333e-07"/>
    </inertial>
  </link>
  <joint name="hand_r_distal_joint" type="revolute">
    <!-- keeps the distal pads nearly parallel (the gripper acts as a parallel gripper) -->
    <parent link="hand_r_mimic_distal_link"/>
    <child link="hand_r_distal_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.24" upper="0.798" velocity="1" effort="100"/>
    <mimic joint="hand_motor_joint" multiplier="-1" offset="-0.087"/>
  </joint>
  <link name="hand_r_distal_link">
    <!-- Toyota's primitive boxes: the inner pad and the finger body -->
    <inertial>
      <origin xyz="0.02 -0.0045 0.0205" rpy="0 0 0"/>
      <mass value="0.021"/>
      <inertia ixx="4.4135e-06" ixy="0" ixz="0" iyy="5.7418e-06" iyz="0" izz="4.2718e-06"/>
    </inertial>
    <visual name="r_distal_pad">
      <origin xyz="0.02 -0.014 0.025" rpy="0 0 0"/>
      <geometry><box size="0.04 0.01 0.032"/></geometry>
      <material name="black"/>
    </visual>
    <collision name="r_distal_pad">
      <origin xyz="0.02 -0.014 0.025" rpy="0 0 0"/>
      <geometry><box size="0.04 0.01 0.032"/></geometry>
    </collision>
    <visual name="r_distal_body">
      <origin xyz="0.02 -0.0015 0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.023 0.04"/></geometry>
      <material name="finger"/>
    </visual>
    <collision name="r_distal_body">
      <origin xyz="0.02 -0.0015 0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.023 0.04"/></geometry>
    </collision>
  </link>
  <joint name="hand_r_finger_tip_frame_joint" type="fixed">
    <parent link="hand_r_distal_link"/>
    <child link="hand_r_finger_tip_frame"/>
    <origin xyz="0.01675 -0.01865 0.04289" rpy="1.57079632679 0 0"/>
  </joint>
  <link name="hand_r_finger_tip_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1.6667e-08" ixy="0" ixz="0" iyy="1.6667e-08" iyz="0" izz="1.6667e-08"/>
    </inertial>
  </link>

  <!-- ============================== actuators ============================== -->
  <!-- One actuator per commanded joint (kiip_drake.robot.MEASURED_JOINTS), effort limits as above. -->
  <transmission name="arm_lift_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="arm_lift_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="arm_lift_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="arm_flex_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="arm_flex_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="arm_flex_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="arm_roll_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="arm_roll_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="arm_roll_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="wrist_flex_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_flex_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="wrist_flex_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="wrist_roll_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_roll_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="wrist_roll_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="head_pan_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="head_pan_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="head_pan_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="head_tilt_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="head_tilt_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="head_tilt_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="hand_motor_joint_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="hand_motor_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="hand_motor_joint_actuator"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>

  <!-- ============================== collision filters ============================== -->
  <!-- The fingers swing through the palm, the wrist and each other's parents; these overlaps are
       not contacts. The left and right fingers still collide with each other. -->
  <drake:collision_filter_group name="hsr_hand_l">
    <drake:member link="arm_roll_link"/>
    <drake:member link="wrist_flex_link"/>
    <drake:member link="wrist_roll_link"/>
    <drake:member link="hand_palm_link"/>
    <drake:member link="hand_l_proximal_link"/>
    <drake:member link="hand_l_spring_proximal_link"/>
    <drake:member link="hand_l_mimic_distal_link"/>
    <drake:member link="hand_l_distal_link"/>
    <drake:ignored_collision_filter_group name="hsr_hand_l"/>
  </drake:collision_filter_group>
  <drake:collision_filter_group name="hsr_hand_r">
    <drake:member link="arm_roll_link"/>
    <drake:member link="wrist_flex_link"/>
    <drake:member link="wrist_roll_link"/>
    <drake:member link="hand_palm_link"/>
    <drake:member link="hand_r_proximal_link"/>
    <drake:member link="hand_r_spring_proximal_link"/>
    <drake:member link="hand_r_mimic_distal_link"/>
    <drake:member link="hand_r_distal_link"/>
    <drake:ignored_collision_filter_group name="hsr_hand_r"/>
  </drake:collision_filter_group>
  <!-- The head tilts over the top of the torso; the real head's underside is shaped for it, its
       bounding boxes are not. -->
  <drake:collision_filter_group name="hsr_head">
    <drake:member link="torso_lift_link"/>
    <drake:member link="head_pan_link"/>
    <drake:member link="head_tilt_link"/>
    <drake:member link="head_rgbd_sensor_link"/>
    <drake:ignored_collision_filter_group name="hsr_head"/>
  </drake:collision_filter_group>
</robot>
