<?xml version="1.0"?>
<robot name="coman_like">
<link name="base"><inertial><origin xyz="0 0 0"/><mass value="5.0"/><inertia ixx="0.0032" iyy="0.0032" izz="0.0032" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="waist_lat"><inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="0.00032" iyy="0.00032" izz="0.00032" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="waist_sag"><inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="0.00032" iyy="0.00032" izz="0.00032" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="torso"><inertial><origin xyz="0 0 0.15"/><mass value="8.0"/><inertia ixx="0.00512" iyy="0.00512" izz="0.00512" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="WaistLat" type="revolute"><parent link="base"/><child link="waist_lat"/><origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.5" upper="0.5" effort="80" velocity="5.0"/></joint>
<joint name="WaistSag" type="revolute"><parent link="waist_lat"/><child link="waist_sag"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-0.3" upper="0.8" effort="80" velocity="5.0"/></joint>
<joint name="WaistYaw" type="revolute"><parent link="waist_sag"/><child link="torso"/><origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-0.8" upper="0.8" effort="80" velocity="5.0"/></joint>
<link name="LShSag_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.6"/><inertia ixx="0.000384" iyy="0.000384" izz="0.000384" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LShSag" type="revolute"><parent link="torso"/><child link="LShSag_link"/><origin xyz="0 0.15 0.25" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3.4" upper="1.6" effort="40.0" velocity="5.0"/></joint>
<link name="LShLat_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.6"/><inertia ixx="0.000384" iyy="0.000384" izz="0.000384" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LShLat" type="revolute"><parent link="LShSag_link"/><child link="LShLat_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.3" upper="2.0" effort="40.0" velocity="5.0"/></joint>
<link name="LShYaw_link"><inertial><origin xyz="0 0 -0.04"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LShYaw" type="revolute"><parent link="LShLat_link"/><child link="LShYaw_link"/><origin xyz="0 0 -0.12" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.6" upper="1.6" effort="30.0" velocity="5.0"/></joint>
<link name="LElbj_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.5"/><inertia ixx="0.00032" iyy="0.00032" izz="0.00032" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LElbj" type="revolute"><parent link="LShYaw_link"/><child link="LElbj_link"/><origin xyz="0 0 -0.1" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.4" upper="0.05" effort="30.0" velocity="5.0"/></joint>
<link name="LForearmPlate_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.8"/><inertia ixx="0.0005120000000000001" iyy="0.0005120000000000001" izz="0.0005120000000000001" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LForearmPlate" type="revolute"><parent link="LElbj_link"/><child link="LForearmPlate_link"/><origin xyz="0 0 -0.08" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.6" upper="1.6" effort="15.0" velocity="5.0"/></joint>
<link name="LWrj1_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.2"/><inertia ixx="0.00012800000000000002" iyy="0.00012800000000000002" izz="0.00012800000000000002" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LWrj1" type="revolute"><parent link="LForearmPlate_link"/><child link="LWrj1_link"/><origin xyz="0 0 -0.14" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.4" upper="1.4" effort="10.0" velocity="5.0"/></joint>
<link name="LWrj2_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.3"/><inertia ixx="0.000192" iyy="0.000192" izz="0.000192" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LWrj2" type="revolute"><parent link="LWrj1_link"/><child link="LWrj2_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.0" upper="1.0" effort="10.0" velocity="5.0"/></joint>
<link name="left_ft_sensor"/>
<joint name="LFtSensorFixed" type="fixed"><parent link="LForearmPlate_link"/><child link="left_ft_sensor"/><origin xyz="0 0 -0.08300000000000002" rpy="0 0 0"/></joint>
<link name="left_hand"><inertial><origin xyz="0 0 0"/><mass value="0.4"/><inertia ixx="0.00025600000000000004" iyy="0.00025600000000000004" izz="0.00025600000000000004" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LHandFixed" type="fixed"><parent link="LWrj2_link"/><child link="left_hand"/><origin xyz="0 0 -0.10" rpy="3.141592653589793 0 0"/></joint>
<link name="left_finger"><inertial><origin xyz="0 0 0"/><mass value="0.05"/><inertia ixx="3.2000000000000005e-05" iyy="3.2000000000000005e-05" izz="3.2000000000000005e-05" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LSoftHandSynergy" type="revolute"><parent link="left_hand"/><child link="left_finger"/><origin xyz="0 0 0.03" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="0.0" upper="1.0" effort="2.0" velocity="5.0"/></joint>
<link name="LHipSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LHipSag" type="revolute"><parent link="base"/><child link="LHipSag_link"/><origin xyz="0 0.08 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="LHipLat_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LHipLat" type="revolute"><parent link="LHipSag_link"/><child link="LHipLat_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="LHipYaw_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LHipYaw" type="revolute"><parent link="LHipLat_link"/><child link="LHipYaw_link"/><origin xyz="0 0 -0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="LKneeSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LKneeSag" type="revolute"><parent link="LHipYaw_link"/><child link="LKneeSag_link"/><origin xyz="0 0 -0.12" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="LAnkLat_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LAnkLat" type="revolute"><parent link="LKneeSag_link"/><child link="LAnkLat_link"/><origin xyz="0 0 -0.22" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="LAnkSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="LAnkSag" type="revolute"><parent link="LAnkLat_link"/><child link="LAnkSag_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RShSag_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.6"/><inertia ixx="0.000384" iyy="0.000384" izz="0.000384" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RShSag" type="revolute"><parent link="torso"/><child link="RShSag_link"/><origin xyz="0 -0.15 0.25" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3.4" upper="1.6" effort="40.0" velocity="5.0"/></joint>
<link name="RShLat_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.6"/><inertia ixx="0.000384" iyy="0.000384" izz="0.000384" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RShLat" type="revolute"><parent link="RShSag_link"/><child link="RShLat_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-2.0" upper="0.3" effort="40.0" velocity="5.0"/></joint>
<link name="RShYaw_link"><inertial><origin xyz="0 0 -0.04"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RShYaw" type="revolute"><parent link="RShLat_link"/><child link="RShYaw_link"/><origin xyz="0 0 -0.12" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.6" upper="1.6" effort="30.0" velocity="5.0"/></joint>
<link name="RElbj_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.5"/><inertia ixx="0.00032" iyy="0.00032" izz="0.00032" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RElbj" type="revolute"><parent link="RShYaw_link"/><child link="RElbj_link"/><origin xyz="0 0 -0.1" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.4" upper="0.05" effort="30.0" velocity="5.0"/></joint>
<link name="RForearmPlate_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.8"/><inertia ixx="0.0005120000000000001" iyy="0.0005120000000000001" izz="0.0005120000000000001" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RForearmPlate" type="revolute"><parent link="RElbj_link"/><child link="RForearmPlate_link"/><origin xyz="0 0 -0.08" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.6" upper="1.6" effort="15.0" velocity="5.0"/></joint>
<link name="RWrj1_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.2"/><inertia ixx="0.00012800000000000002" iyy="0.00012800000000000002" izz="0.00012800000000000002" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RWrj1" type="revolute"><parent link="RForearmPlate_link"/><child link="RWrj1_link"/><origin xyz="0 0 -0.14" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.4" upper="1.4" effort="10.0" velocity="5.0"/></joint>
<link name="RWrj2_link"><inertial><origin xyz="0 0 -0.04"/><mass value="0.3"/><inertia ixx="0.000192" iyy="0.000192" izz="0.000192" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RWrj2" type="revolute"><parent link="RWrj1_link"/><child link="RWrj2_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.0" upper="1.0" effort="10.0" velocity="5.0"/></joint>
<link name="right_ft_sensor"/>
<joint name="RFtSensorFixed" type="fixed"><parent link="RForearmPlate_link"/><child link="right_ft_sensor"/><origin xyz="0 0 -0.08300000000000002" rpy="0 0 0"/></joint>
<link name="right_hand"><inertial><origin xyz="0 0 0"/><mass value="0.4"/><inertia ixx="0.00025600000000000004" iyy="0.00025600000000000004" izz="0.00025600000000000004" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RHandFixed" type="fixed"><parent link="RWrj2_link"/><child link="right_hand"/><origin xyz="0 0 -0.10" rpy="3.141592653589793 0 0"/></joint>
<link name="right_finger"><inertial><origin xyz="0 0 0"/><mass value="0.05"/><inertia ixx="3.2000000000000005e-05" iyy="3.2000000000000005e-05" izz="3.2000000000000005e-05" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RSoftHandSynergy" type="revolute"><parent link="right_hand"/><child link="right_finger"/><origin xyz="0 0 0.03" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="0.0" upper="1.0" effort="2.0" velocity="5.0"/></joint>
<link name="RHipSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RHipSag" type="revolute"><parent link="base"/><child link="RHipSag_link"/><origin xyz="0 -0.08 -0.05" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RHipLat_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RHipLat" type="revolute"><parent link="RHipSag_link"/><child link="RHipLat_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RHipYaw_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RHipYaw" type="revolute"><parent link="RHipLat_link"/><child link="RHipYaw_link"/><origin xyz="0 0 -0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RKneeSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RKneeSag" type="revolute"><parent link="RHipYaw_link"/><child link="RKneeSag_link"/><origin xyz="0 0 -0.12" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RAnkLat_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RAnkLat" type="revolute"><parent link="RKneeSag_link"/><child link="RAnkLat_link"/><origin xyz="0 0 -0.22" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="RAnkSag_link"><inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/><inertia ixx="0.00064" iyy="0.00064" izz="0.00064" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="RAnkSag" type="revolute"><parent link="RAnkLat_link"/><child link="RAnkSag_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="80.0" velocity="5.0"/></joint>
<link name="neck_yaw"><inertial><origin xyz="0 0 0"/><mass value="0.2"/><inertia ixx="0.00012800000000000002" iyy="0.00012800000000000002" izz="0.00012800000000000002" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="head"><inertial><origin xyz="0 0 0"/><mass value="0.8"/><inertia ixx="0.0005120000000000001" iyy="0.0005120000000000001" izz="0.0005120000000000001" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="NeckYawj" type="revolute"><parent link="torso"/><child link="neck_yaw"/><origin xyz="0 0 0.35" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.0" upper="1.0" effort="5.0" velocity="5.0"/></joint>
<joint name="NeckPitchj" type="revolute"><parent link="neck_yaw"/><child link="head"/><origin xyz="0 0 0.03" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-0.5" upper="0.8" effort="5.0" velocity="5.0"/></joint>
<link name="camera"/>
<joint name="CameraFixed" type="fixed"><parent link="torso"/><child link="camera"/><origin xyz="0.08 0 0.40" rpy="-2.0707963267948966 0 -1.5707963267948966"/></joint>
</robot>
