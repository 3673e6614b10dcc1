<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every selftrig_ros node but the recorder (nodes.dds_profile picks it
  unless you set a profiles file, FASTDDS_BUILTIN_TRANSPORTS or another RMW). Transports are
  Fast DDS's defaults (shared memory and UDPv4). One value is changed:

  Writer heartbeat 100 ms (default 3 s). A reliable writer learns that a reader holds a sample
  only from the acknowledgement the reader sends when a heartbeat asks for it, and a reader
  asks for a sample it lost only then. With 3 s, the last samples of a run were acknowledged
  0.7-2.9 s after they were written, later than the 0.6 s a stopping node waits (so every node
  left without the DDS teardown), and a stream a paused recorder had lost samples of was
  repaired only after the run had ended. README "Stopping" has the measurements.

  Bringing your own profiles file: copy the data_writer element into it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="selftrig_ros_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
