<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS for a real-time run under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST without shared memory
     (hybrid_force_control.timebase.realtime_environment): the reach of rmw_fastrtps's own LOCALHOST
     setup, UDPv4 on 127.0.0.1 with the peers found at 127.0.0.1, and not its shared-memory transport. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_localhost</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hfc_realtime_udp_localhost" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_localhost</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
