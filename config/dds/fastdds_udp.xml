<?xml version="1.0" encoding="UTF-8" ?>
<!-- fishrig-dds-profile: written by fish_node.dds.profile_xml (python -m fish_node.dds), do not edit by hand.
     Scope: this machine only. UDPv4 only (no shared memory) on
     127.0.0.1 only: every socket is bound to those addresses, never to 0.0.0.0.
     Discovery: unicast to 127.0.0.1 (participant ports up to 32 per
     host), no multicast.
     No shared memory: a participant restarted after a SIGKILL cannot be left deaf by
     a stale shared-memory port (Fast DDS 2.14); for small messages, not camera frames.
     fishrig processes set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST to SYSTEM_DEFAULT when this profile
     is in force (in LOCALHOST mode rmw_fastrtps adds its own UDP transport bound to all interfaces). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>fishrig_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaces>
        <allowlist>
          <interface name="127.0.0.1"/>
        </allowlist>
      </interfaces>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="fishrig_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>fishrig_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <!-- a unicast locator of any address: no default multicast locator; Fast DDS puts the
             allowed addresses in -->
        <metatrafficUnicastLocatorList>
          <locator><udpv4/></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
