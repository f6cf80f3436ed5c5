<?xml version="1.0" encoding="UTF-8"?>
<!-- Loopy's Fast DDS profile. The default shared-memory segment (512 KiB) is smaller than one
     640x480 image, so Fast DDS falls back to fragmented UDP and best-effort samples are silently lost.
     A 64 MiB segment holds our largest message (an active-submap model PointCloud2) several times over.
     UDPv4 stays enabled for peers on other hosts. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>loopy_shm</transport_id>
        <type>SHM</type>
        <segment_size>67108864</segment_size>
        <port_queue_capacity>512</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>loopy_udp4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="loopy_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>loopy_shm</transport_id>
          <transport_id>loopy_udp4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
