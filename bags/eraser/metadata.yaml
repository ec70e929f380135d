rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 480000000
  files:
  - duration:
      nanoseconds: 480000000
    message_count: 100
    path: eraser.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
  message_count: 100
  relative_file_paths:
  - eraser.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 49
    topic_metadata:
      name: /dmdsm/raw
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 4294967295
          sec: 2147483647
        depth: 0
        durability: volatile
        history: keep_all
        lifespan:
          nsec: 4294967295
          sec: 2147483647
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 4294967295
          sec: 2147483647
        reliability: reliable
      serialization_format: cdr
      type: dmdsm_msgs/msg/RawScan
      type_description_hash: 
        RIHS01_13565d02e6f843b0b88d1333d4ed26577cd55d7613bc725881002110b9fa93c8
  - message_count: 49
    topic_metadata:
      name: /dmdsm/sim/truth
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 4294967295
          sec: 2147483647
        depth: 0
        durability: volatile
        history: keep_all
        lifespan:
          nsec: 4294967295
          sec: 2147483647
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 4294967295
          sec: 2147483647
        reliability: reliable
      serialization_format: cdr
      type: dmdsm_msgs/msg/GroundTruth
      type_description_hash: 
        RIHS01_c47eddecefff5eaa6ed930fb6430a760af1f09433647b3cff182a61bd646b30e
  - message_count: 1
    topic_metadata:
      name: /dmdsm/sim/classes
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 4294967295
          sec: 2147483647
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 4294967295
          sec: 2147483647
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 4294967295
          sec: 2147483647
        reliability: reliable
      serialization_format: cdr
      type: dmdsm_msgs/msg/ClassSet
      type_description_hash: 
        RIHS01_00adb60d74de2bc1428e6149388c67ddca9707bd94a6bc478e1d6f71f1d89ab1
  - message_count: 1
    topic_metadata:
      name: /dmdsm/sim/scene
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 4294967295
          sec: 2147483647
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 4294967295
          sec: 2147483647
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 4294967295
          sec: 2147483647
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 9
