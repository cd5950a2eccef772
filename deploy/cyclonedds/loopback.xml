<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS on loopback only, without multicast: demo, tests, a single processing computer.
     All three discovery settings are needed (see CYCLONEDDS-NOTES.md). -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
      <LeaseDuration>2s</LeaseDuration>
    </Discovery>
  </Domain>
</CycloneDDS>
