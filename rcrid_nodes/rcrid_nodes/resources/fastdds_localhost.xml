<?xml version="1.0" encoding="UTF-8" ?>
<!--
  rcrid: Fast DDS profile that keeps all DDS traffic on this machine.
  Loaded through FASTRTPS_DEFAULT_PROFILES_FILE by every process rcrid starts
  (together with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, see README).
  - no builtin transports (they would bind 0.0.0.0 and join multicast)
  - shared memory plus UDPv4 restricted to 127.0.0.1
  - discovery by unicast to 127.0.0.1 only, with enough initial peers
    (participant ids) for a whole rig and the tests.
  - no defaultUnicastLocatorList: the participant then announces a locator of
    each user transport, so samples between processes travel by shared memory
    (an explicit UDPv4 list here sent every sample through the loopback
    socket instead); the UDPv4 transport's whitelist keeps its locators on
    127.0.0.1 (tests/test_dds_loopback.py checks the sockets and the path).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rcrid_shm</transport_id>
      <type>SHM</type>
      <!-- room for the rig's bursts (excitation lead, recorder batches) without drops
           that would wait for a reliable repair -->
      <segment_size>4194304</segment_size>
      <port_queue_capacity>4096</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rcrid_udp_loopback</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>64</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>

  <!-- Reliable writers announce their state every 100 ms (Fast DDS default: 3 s), so a
       sample lost in transport is repaired well inside the rig's stall timeouts. -->
  <data_writer profile_name="rcrid_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>

  <participant profile_name="rcrid_localhost_participant" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>rcrid_shm</transport_id>
        <transport_id>rcrid_udp_loopback</transport_id>
      </userTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
        <discovery_config>
          <leaseDuration>
            <sec>10</sec>
          </leaseDuration>
        </discovery_config>
      </builtin>
      <participantID>-1</participantID>
    </rtps>
  </participant>
</profiles>
