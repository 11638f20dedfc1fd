<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>integer_ros</name>
  <version>0.1.0</version>
  <description>
    Unsupervised learned LiDAR scan registration (INTEGER, NeurIPS 2024) for ROS 2:
    a sparse-voxel student network plus the SC2-PCR estimator, trained without pose labels,
    with online self-adaptation to a new LiDAR from bag playback.
  </description>
  <maintainer email="maintainers@integer-ros.invalid">integer_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>       <!-- odom -> base on /tf (node.publish_tf) -->
  <exec_depend>launch_ros</exec_depend>     <!-- launch/*.launch.py, *.launch.xml -->
  <exec_depend>rviz2</exec_depend>          <!-- rviz/integer_ros.rviz (launch rviz:=true) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- torch, open3d, rosbags and mcap have no rosdep keys: pip-install them next to ROS
       (see README, "Use on a real ROS 2 Jazzy install"). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
