<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every selftrig_ros node (nodes.runtime.use_fast_dds_profile sets
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless a profiles file is already set).

  A reliable writer learns that a reader has a sample from the reader's acknowledgement, which
  the reader sends when the writer's heartbeat asks for it. Fast DDS's default heartbeat period
  is 3 s, and a sample that is not followed by many others waits for that heartbeat: at the end
  of a run the last /diagnostics, schedule or readiness sample was acknowledged 0.7-2.9 s after it
  was written, longer than the 0.6 s a stopping node waits, so every node left without the DDS
  teardown. 250 ms: acknowledged within about one period, at the cost of a heartbeat every 250 ms
  only while a writer has unacknowledged samples. 50 ms was tried first and lost a whole stream
  of a recorder frozen for 1.5 s (from the freeze on: 3 of 20 runs of
  tests/test_faults_recorder.py's stall test; 0 of 20 with 250 ms), probably because every
  writer then sent a heartbeat every 50 ms into the frozen reader's shared-memory port. If you bring your own
  profiles file, copy this element into its default data_writer profile.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="selftrig_ros_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>250000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
