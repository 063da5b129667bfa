<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of every process of hybrid_force_control (graph.use_writer_profile): a
     reliable writer's heartbeat every 0.1 s instead of Fast DDS's default of 3 s. Readers answer a
     heartbeat with their acknowledgement and a request for what they missed. Nothing else differs
     from Fast DDS's defaults; rmw_fastrtps sets the ROS QoS (history, depth, reliability) on top. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="hybrid_force_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
