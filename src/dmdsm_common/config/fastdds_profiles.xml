<?xml version="1.0" encoding="UTF-8" ?>
<!--
  dmdsm's default Fast DDS endpoint profiles (loaded by every dmdsm node through
  FASTDDS_DEFAULT_PROFILES_FILE with RMW_FASTRTPS_USE_QOS_FROM_XML=1, unless the environment
  already names a profiles file; dmdsm_common.memory.use_dynamic_dds_history).

  DYNAMIC history memory: a sample's payload is allocated when it enters a writer's or
  reader's history and freed when it leaves. rmw_fastrtps's own default
  (PREALLOCATED_WITH_REALLOC) keeps every payload buffer a history ever held, so after one
  backlog of 16 KB RawScans (a reader stalled for seconds at 1000/s) a process kept ~50 MB
  for the rest of its life (docs/performance.md, "Tenth session"). The QoS policies the
  nodes set in code (reliability, history depth, durability) still take precedence over the
  XML; the publication mode is set here to rmw_fastrtps's default (synchronous), since with
  RMW_FASTRTPS_USE_QOS_FROM_XML=1 an unspecified one would be Fast DDS's.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <data_writer profile_name="dmdsm_default_writer" is_default_profile="true">
      <qos>
        <!-- rmw_fastrtps's own default, which the XML replaces once it is used -->
        <publishMode><kind>SYNCHRONOUS</kind></publishMode>
      </qos>
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_writer>
    <data_reader profile_name="dmdsm_default_reader" is_default_profile="true">
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_reader>
  </profiles>
</dds>
