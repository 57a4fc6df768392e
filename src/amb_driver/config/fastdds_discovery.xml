<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for the AMB graph (rmw_fastrtps_cpp, ROS 2 Jazzy / Fast DDS 2.x).
  scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already; on a stock
  install export it yourself (README, "On a stock ROS 2 Jazzy install").

  One change from the defaults: participants re-announce themselves every 0.25 s instead of every
  3 s. Measured here, a node that starts after the others is matched to a running participant at
  once about half the time, and otherwise only at that participant's next announcement. So with
  the default 3 s a graph's start can wait up to 3 s, and with this file up to 0.25 s. The lockstep
  driver waits for all its subscribers before sample 0, and a restarted stabilizer waits the same
  way. The cost is four small discovery packets a second per participant. The lease stays 20 s.
  benchmarks/graph_startup.py measures the start with and without this file.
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
</profiles>
