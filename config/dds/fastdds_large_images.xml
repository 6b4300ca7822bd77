<?xml version="1.0" encoding="UTF-8" ?>
<!-- fishrig: Fast DDS with a 32 MB shared-memory segment so 4 MB camera frames (1280x1080 bgr8) go
     through shared memory between processes on one host. With the default 512 KB segment they fall
     back to UDP fragments, and best-effort (sensor-data) samples are lost whenever one fragment is:
     measured 30-39 of 60 fps arriving. Use: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>
     in every process of the graph (bench/bench_camera.py does so for its two processes). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="participant_profile" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
