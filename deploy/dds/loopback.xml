<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS profile for everything on one host (the loopback demo and the
  integration tests). Discovery runs over unicast to 127.0.0.1 because the
  loopback interface does not do multicast. Socket buffers are sized for
  2 MB PatchFeatures samples at 30 Hz (the Linux default of ~208 kB drops
  fragments of MB-sized samples); "max" is best effort, so the service still
  starts where net.core.rmem_max is lower (see docs/ARCHITECTURE.md).
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <MaxMessageSize>65500B</MaxMessageSize>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
      <LeaseDuration>2s</LeaseDuration>
    </Discovery>
    <Internal>
      <SocketReceiveBufferSize min="default" max="16MB"/>
      <SocketSendBufferSize min="default" max="4MB"/>
    </Internal>
  </Domain>
</CycloneDDS>
