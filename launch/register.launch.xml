<?xml version="1.0"?>
<!-- The register node, optionally with RViz (the same arguments as register.launch.py):
     ros2 launch integer_ros register.launch.xml points:=/velodyne_points rviz:=true -->
<launch>
  <arg name="points" default="/points" description="PointCloud2 topic of the LiDAR"/>
  <arg name="params_file" default="$(find-pkg-share integer_ros)/config/register.yaml"
       description="parameters of the register node"/>
  <arg name="use_sim_time" default="false" description="follow /clock (bag replay)"/>
  <arg name="rviz" default="false" description="start RViz"/>
  <arg name="namespace" default="" description="namespace of the node (one per LiDAR)"/>

  <node pkg="integer_ros" exec="register" name="register" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <remap from="points" to="$(var points)"/>
  </node>

  <node pkg="rviz2" exec="rviz2" if="$(var rviz)" output="log"
        args="-d $(find-pkg-share integer_ros)/rviz/integer_ros.rviz">
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
