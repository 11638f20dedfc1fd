<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for 2 MB LiDAR clouds on one machine.
  Use: export FASTRTPS_DEFAULT_PROFILES_FILE=<share>/integer_ros/config/fastdds_shm.xml
  - a 32 MiB shared-memory segment: a 120k-point cloud (~2 MB) fits many times, so
    best-effort delivery between two participants with this profile stops dropping
    fragments, and reliable delivery avoids UDP fragmentation (~8 ms instead of ~20 ms
    per cloud on a 2-core CPU);
  - UDP restricted to the loopback interface: nothing leaves the machine. Also set
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
  A driver without this profile (Fast DDS defaults) still reaches a node with it, over
  UDP loopback or the driver's own (512 KiB) segment; for 2 MB clouds from such a driver
  the register node subscribes reliably while the driver publishes reliably (node.qos
  auto, docs/ROS_INTERFACE.md "QoS"): a best-effort reader loses a whole cloud with any
  of its fragments, and only the writer's side can keep them.
  For a multi-machine setup replace the 127.0.0.1 whitelist with your interface.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>integer_ros_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>integer_ros_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="integer_ros_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>integer_ros_shm</transport_id>
        <transport_id>integer_ros_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
