<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the recorder (nodes.dds_profile picks it unless you set a profiles file,
  FASTDDS_BUILTIN_TRANSPORTS or another RMW): UDPv4 only, no shared memory.

  A recorder can be paused (Ctrl-Z, SIGSTOP, a debugger, a machine swapping) and must not lose
  anything when it resumes, nor slow the graph down while it is paused. Over shared memory a
  recorder paused for 1.5-3 s at 10x lost whole streams from the pause on (the estimates, 7 of
  67): a writer that finds a paused reader's port full checks the reader and can replace its
  port (healthy_check_timeout_ms, 1 s), and the check blocks the writer meanwhile. Over UDP the
  kernel drops what the paused recorder's socket cannot hold, and the writers resend it from
  their history when the recorder asks (the 100 ms writer heartbeat below makes it ask soon):
  40 of 40 runs of a 3 s pause kept every sample. README "Stopping" has the measurements.

  This variant is for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the RMW gives a LOCALHOST
  participant a shared-memory transport whatever the profile says, so the recorder runs as
  SUBNET with this loopback-only UDP transport and 127.0.0.1 as its static peer instead, which
  is what LOCALHOST means, without shared memory (nodes.dds_profile sets the environment).

  The recorder probes 32 participant ports of every static peer (Fast DDS's default is 4):
  one robot's graph is 5 or more participants, the recorder may start last, and it is the one
  that must find everybody.

  Bringing your own profiles file: copy the transport descriptor, the participant's transports
  and the data_writer element into it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>selftrig_recorder_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="selftrig_ros_recorder" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>selftrig_recorder_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="selftrig_ros_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
