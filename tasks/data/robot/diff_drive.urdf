<?xml version="1.0"?>
<!-- FactoryNav differential-drive base. The three virtual root joints (x, y, yaw) are the trick
     ManiSkill's Fetch uses for a mobile base: the root is fixed and the base is driven by joint
     velocity targets, so contacts with static geometry are real PhysX contacts. -->
<robot name="factorynav_diff_drive">
  <link name="root"/>
  <link name="root_x_link"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="root_y_link"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="base_link">
    <inertial><mass value="20"/><inertia ixx="0.4" iyy="0.4" izz="0.5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual>
      <origin xyz="0 0 0.19"/>
      <geometry><cylinder radius="0.22" length="0.30"/></geometry>
      <material name="body"><color rgba="0.15 0.15 0.17 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.05 0 0.36"/>
      <geometry><box size="0.24 0.2 0.04"/></geometry>
      <material name="top"><color rgba="0.9 0.5 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.21"/>
      <geometry><cylinder radius="0.22" length="0.34"/></geometry>
    </collision>
  </link>
  <link name="camera_link">
    <inertial><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual>
      <geometry><box size="0.04 0.1 0.04"/></geometry>
      <material name="cam"><color rgba="0.05 0.05 0.05 1"/></material>
    </visual>
  </link>
  <joint name="root_x_joint" type="prismatic">
    <parent link="root"/><child link="root_x_link"/>
    <axis xyz="1 0 0"/><limit lower="-100" upper="100" effort="1000" velocity="10"/>
  </joint>
  <joint name="root_y_joint" type="prismatic">
    <parent link="root_x_link"/><child link="root_y_link"/>
    <axis xyz="0 1 0"/><limit lower="-100" upper="100" effort="1000" velocity="10"/>
  </joint>
  <joint name="root_yaw_joint" type="continuous">
    <parent link="root_y_link"/><child link="base_link"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="camera_joint" type="fixed">
    <parent link="base_link"/><child link="camera_link"/>
    <origin xyz="0.2 0 0.36"/>
  </joint>
</robot>
