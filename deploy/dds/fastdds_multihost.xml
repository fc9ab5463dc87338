<?xml version="1.0" encoding="UTF-8"?>
<!--
  eProsima Fast DDS (2.x) profile for a consumer of the system's topics on
  another host of the robot network than the services (which run Cyclone
  DDS with deploy/dds/multihost.xml). Copy it to the consumer's host and set:
   - interfaceWhiteList and the three locator lists: this host's address on
     the robot network (192.168.1.50 below);
   - initialPeersList: every host that runs a service (as Peers in
     multihost.xml), one <locator> each;
   - net.core.rmem_max >= 16777216 on this host (sysctl -w
     net.core.rmem_max=16777216, persisted in /etc/sysctl.d/): the kernel
     clamps the 16 MB receive buffer below to it without an error, and with
     Linux's default buffer a reader loses most 0.4-2 MB PatchFeatures
     samples (docs/DEPLOY.md, "Reading the topics with other software").
  Load it with FASTRTPS_DEFAULT_PROFILES_FILE, or create_participant_with_profile(
  domain, "pp_multihost"); readers as in fastdds_loopback.xml. Discovery is
  unicast to participant ids 0..30 of each peer (multihost.xml's
  MaxAutoParticipantIndex 30). Features across hosts: output_dtype F16 on the
  camera-encoder halves them.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>pp_udp_robot_network</transport_id>
        <type>UDPv4</type>
        <receiveBufferSize>16777216</receiveBufferSize>
        <sendBufferSize>4194304</sendBufferSize>
        <maxMessageSize>65500</maxMessageSize>
        <maxInitialPeersRange>31</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>192.168.1.50</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="pp_multihost" is_default_profile="true">
      <rtps>
        <name>pp-fastdds-consumer</name>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>pp_udp_robot_network</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
          <avoid_builtin_multicast>true</avoid_builtin_multicast>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>192.168.1.50</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>192.168.1.10</address></udpv4></locator> <!-- GPU host -->
            <locator><udpv4><address>192.168.1.20</address></udpv4></locator> <!-- real-time box -->
            <locator><udpv4><address>192.168.1.30</address></udpv4></locator> <!-- camera host -->
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>192.168.1.50</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>

    <!-- PatchFeatures for monitoring and logging: newest samples, no repair. -->
    <data_reader profile_name="pp_features_best_effort">
      <topic>
        <historyQos><kind>KEEP_LAST</kind><depth>8</depth></historyQos>
      </topic>
      <qos>
        <reliability><kind>BEST_EFFORT</kind></reliability>
        <durability><kind>VOLATILE</kind></durability>
      </qos>
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_reader>

    <!-- PatchFeatures for a consumer that must see every sample (a recorder,
         a second policy): lost fragments are repaired. The camera-encoder's
         writer is reliable (the topic registry, common/msgs). -->
    <data_reader profile_name="pp_features_reliable">
      <topic>
        <historyQos><kind>KEEP_LAST</kind><depth>8</depth></historyQos>
      </topic>
      <qos>
        <reliability><kind>RELIABLE</kind></reliability>
        <durability><kind>VOLATILE</kind></durability>
      </qos>
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_reader>

    <!-- Every other topic: best effort matches reliable and best-effort
         writers alike; the newest 8 samples. -->
    <data_reader profile_name="pp_reader">
      <topic>
        <historyQos><kind>KEEP_LAST</kind><depth>8</depth></historyQos>
      </topic>
      <qos>
        <reliability><kind>BEST_EFFORT</kind></reliability>
        <durability><kind>VOLATILE</kind></durability>
      </qos>
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_reader>
  </profiles>
</dds>
