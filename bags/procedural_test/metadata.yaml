rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 101567054000000122
  files:
  - duration:
      nanoseconds: 101567054000000122
    message_count: 288
    path: procedural_test.mcap
    starting_time:
      nanoseconds_since_epoch: 1841116544500000000
  message_count: 288
  relative_file_paths:
  - procedural_test.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1841116544500000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 288
    topic_metadata:
      name: /navscore/scene
      offered_qos_profiles: []
      serialization_format: cdr
      type: navscore_msgs/msg/Scene
      type_description_hash: 
        RIHS01_a12b3bb30d0eae57f89d272e31b1a218d33c7bce0c0f314a726d5e5e4f2fafed
  version: 9
