rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 14500000207
  files:
  - duration:
      nanoseconds: 14500000207
    message_count: 294
    path: nuscenes_mini.mcap
    starting_time:
      nanoseconds_since_epoch: 1500000000
  message_count: 294
  relative_file_paths:
  - nuscenes_mini.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1500000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 294
    topic_metadata:
      name: /navscore/scene
      offered_qos_profiles: []
      serialization_format: cdr
      type: navscore_msgs/msg/Scene
      type_description_hash: 
        RIHS01_a12b3bb30d0eae57f89d272e31b1a218d33c7bce0c0f314a726d5e5e4f2fafed
  version: 9
