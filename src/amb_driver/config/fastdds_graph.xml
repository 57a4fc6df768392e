<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profiles for the AMB and rectifier graphs (rmw_fastrtps_cpp, ROS 2 Jazzy / Fast DDS 2.x).
  scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already; on a stock
  install export it yourself (README, "On a stock ROS 2 Jazzy install").

  Two changes from the defaults, both timings; every QoS policy ROS sets stays the node's own.

  Participants re-announce themselves every 0.25 s instead of every 3 s. Measured here, a node that
  starts after the others is matched to a running participant at once about half the time, and
  otherwise only at that participant's next announcement. So with the default 3 s a graph's start
  can wait up to 3 s, and with this file up to 0.25 s. The lockstep driver waits for all its
  subscribers before sample 0, and a restarted stabilizer waits the same way. The cost is four
  small discovery packets a second per participant. The lease stays 20 s.
  benchmarks/graph_startup.py measures the start with and without this file.

  Reliable writers send a heartbeat every 0.1 s instead of every 3 s. A reader acknowledges (and
  asks for what it missed) only in answer to a heartbeat, so with the default a node that ends
  waits up to 3 s to learn that its readers have its last samples (wait_for_all_acked, in every
  node's final report), and a lost sample is repaired up to 3 s late. Measured here with one
  reader in another process: 2.5-3.0 s to the acknowledgement with the default, 0.1 s with this
  file. The cost is one small packet per writer and reader every 0.1 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="amb_graph" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="amb_graph_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
