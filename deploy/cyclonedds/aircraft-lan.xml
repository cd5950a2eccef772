<?xml version="1.0" encoding="UTF-8"?>
<!-- Example for the aircraft's sensor LAN: the INS, the lidar and the processing computer on one
     dedicated interface with multicast discovery. Replace eth1 with the sensor LAN interface. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="eth1" priority="default" multicast="default"/>
      </Interfaces>
      <AllowMulticast>spdp</AllowMulticast>
      <MaxMessageSize>65500B</MaxMessageSize>
    </General>
    <Internal>
      <SocketReceiveBufferSize min="8MB"/>
    </Internal>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <LeaseDuration>5s</LeaseDuration>
    </Discovery>
  </Domain>
</CycloneDDS>
