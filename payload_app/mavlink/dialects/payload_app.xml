<?xml version="1.0"?>
<!--
  payload_app private MAVLink dialect.

  Includes pymavlink's bundled common.xml and adds the payload's own messages. Message ids
  53100-53199 are reserved for this dialect: no XML bundled with pymavlink 2.4.50 defines an
  id between 52002 and 59999 (see tests/mavlink/test_dialect.py, which checks it).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>53</dialect>
  <enums>
    <enum name="PAYLOAD_TRACK_STATE">
      <description>Life-cycle state of a ground track reported by the payload.</description>
      <entry value="0" name="PAYLOAD_TRACK_STATE_NEW">
        <description>First report of this track.</description>
      </entry>
      <entry value="1" name="PAYLOAD_TRACK_STATE_UPDATED">
        <description>Track updated by a detection in this frame.</description>
      </entry>
      <entry value="2" name="PAYLOAD_TRACK_STATE_COASTING">
        <description>Track predicted without a detection (out of view or missed).</description>
      </entry>
      <entry value="3" name="PAYLOAD_TRACK_STATE_LOST">
        <description>Track dropped; last report for this id.</description>
      </entry>
    </enum>
    <enum name="PAYLOAD_MODALITY" bitmask="true">
      <description>Sensor modalities that supported a detection (same bits as payload_app.types.Modality).</description>
      <entry value="1" name="PAYLOAD_MODALITY_RGB">
        <description>Visible-light (RGB) camera.</description>
      </entry>
      <entry value="2" name="PAYLOAD_MODALITY_THERMAL">
        <description>Thermal (LWIR) camera.</description>
      </entry>
      <entry value="4" name="PAYLOAD_MODALITY_EVENT">
        <description>Event camera.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="53100" name="PAYLOAD_TRACK_REPORT">
      <description>One ground track of a detected vehicle, geolocated by the payload.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot boot time of the track state.</field>
      <field type="uint64_t" name="time_utc_us" units="us">UTC time of the track state (Unix epoch), 0 = unknown.</field>
      <field type="uint32_t" name="track_id">Track id, unique within a payload session.</field>
      <field type="uint8_t" name="class_id">Detector class id (1 = vehicle).</field>
      <field type="uint8_t" name="state" enum="PAYLOAD_TRACK_STATE">Track state.</field>
      <field type="int32_t" name="lat" units="degE7">Latitude (WGS84).</field>
      <field type="int32_t" name="lon" units="degE7">Longitude (WGS84).</field>
      <field type="float" name="alt" units="m">Altitude of the target (AMSL).</field>
      <field type="float" name="h_acc" units="m">Horizontal position uncertainty (1 sigma).</field>
      <field type="float" name="v_acc" units="m">Vertical position uncertainty (1 sigma).</field>
      <field type="float" name="vn" units="m/s">Velocity north.</field>
      <field type="float" name="ve" units="m/s">Velocity east.</field>
      <field type="float" name="vd" units="m/s">Velocity down.</field>
      <field type="float" name="confidence">Track confidence, 0..1.</field>
      <field type="uint8_t" name="modalities" enum="PAYLOAD_MODALITY" display="bitmask">Modalities that supported the latest detection.</field>
      <field type="uint16_t" name="hits">Number of detections associated with the track.</field>
    </message>
    <message id="53101" name="PAYLOAD_HEALTH">
      <description>Payload processing health, sent at a low rate.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot boot time (0 = time sync not converged).</field>
      <field type="float" name="frame_rate" units="Hz">Frame sets processed per second.</field>
      <field type="float" name="detector_latency_ms" units="ms">Median detector latency.</field>
      <field type="uint16_t" name="tracks">Active tracks.</field>
      <field type="uint32_t" name="frame_drops">Frames dropped since start.</field>
      <field type="float" name="timesync_offset_ms" units="ms">Estimated offset local monotonic minus autopilot boot clock.</field>
      <field type="uint8_t" name="modalities" enum="PAYLOAD_MODALITY" display="bitmask">Modalities currently working.</field>
    </message>
  </messages>
</mavlink>
