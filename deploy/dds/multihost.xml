<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS profile for a lab deployment across hosts (GPU host: encoder +
  policy; real-time box: bridge; camera hosts). Copy it per host and set:
   - NetworkInterface: the interface on the robot network;
   - Peers: the other hosts (unicast discovery; many lab networks filter
     multicast). Keep AllowMulticast false when multicast is filtered.
  Large samples (PatchFeatures, 0.2-2 MB): raise net.core.rmem_max to at least
  the receive buffer below (sysctl -w net.core.rmem_max=16777216) on every
  receiving host; Cyclone cannot get more than the kernel allows.
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="eth0"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <MaxMessageSize>65500B</MaxMessageSize>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="gpu-host.local"/>
        <Peer address="rt-box.local"/>
        <Peer address="camera-host.local"/>
      </Peers>
      <LeaseDuration>2s</LeaseDuration>
    </Discovery>
    <Internal>
      <SocketReceiveBufferSize min="default" max="16MB"/>
      <SocketSendBufferSize min="default" max="4MB"/>
    </Internal>
  </Domain>
</CycloneDDS>
