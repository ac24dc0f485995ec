<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile that keeps every ROS 2 participant of this project on this host.
  scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE here (unless already set) and
  unsets ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOCALHOST_ONLY: with either of those set,
  rmw_fastrtps replaces the transports below and opens sockets on all interfaces again.
  Isolation between concurrent runs on one host comes from ROS_DOMAIN_ID.
  See docs/ros2-setup.md for what was observed.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <!-- shared memory: data between processes of this host -->
      <transport_descriptor>
        <transport_id>hexapole_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <!-- UDP restricted to the loopback interface -->
      <transport_descriptor>
        <transport_id>hexapole_udp_localhost</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="hexapole_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>hexapole_shm</transport_id>
          <transport_id>hexapole_udp_localhost</transport_id>
        </userTransports>
        <!-- no built-in transports: they would listen on every interface -->
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
