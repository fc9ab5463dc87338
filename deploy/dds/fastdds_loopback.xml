<?xml version="1.0" encoding="UTF-8"?>
<!--
  eProsima Fast DDS (2.x) profile for a consumer of the system's topics on
  the same host as the services (which run Cyclone DDS with
  deploy/dds/loopback.xml). Load it with
      FASTRTPS_DEFAULT_PROFILES_FILE=deploy/dds/fastdds_loopback.xml
  (every participant then uses "pp_loopback"), or in code with
  DomainParticipantFactory::load_XML_profiles_file() and
  create_participant_with_profile(domain, "pp_loopback"). Readers:
  create_datareader_with_profile(topic, "pp_features_best_effort" or
  "pp_features_reliable" or "pp_reader", ...). Set the partition of the
  deployment (dds.partition in the services' configs) on the subscriber.

  What is set and why (docs/DEPLOY.md, "Reading the topics with Fast DDS"):
   - Only UDPv4 on 127.0.0.1. The builtin transports add shared memory,
     which Cyclone does not speak, and multicast, which loopback does not do.
   - Unicast discovery: SPDP to 127.0.0.1 on the ports of participant ids
     0..60 (maxInitialPeersRange 61), as Cyclone's loopback profile gives its
     participants indices up to 60 (MaxAutoParticipantIndex).
   - Socket receive buffer 4 MB. A PatchFeatures sample is 0.4-2 MB, sent
     by Cyclone as 64 kB datagrams; with Linux's default buffer (208 kB, about
     three datagrams) the reader lost about half the samples at 30 Hz. The
     kernel clamps the request to net.core.rmem_max: raise that to at least
     4194304 (sysctl -w net.core.rmem_max=4194304).
   - maxMessageSize 65500 to match Cyclone's MaxMessageSize.
   - Readers keep the last 8 samples (a slow listener does not lose a burst)
     with history memory that grows as samples arrive (sizes vary).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>pp_udp_loopback</transport_id>
        <type>UDPv4</type>
        <receiveBufferSize>4194304</receiveBufferSize>
        <sendBufferSize>4194304</sendBufferSize>
        <maxMessageSize>65500</maxMessageSize>
        <maxInitialPeersRange>61</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="pp_loopback" is_default_profile="true">
      <rtps>
        <name>pp-fastdds-consumer</name>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>pp_udp_loopback</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
          <avoid_builtin_multicast>true</avoid_builtin_multicast>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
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
