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
        RIHS01_5a98028dfc9dd84e1904b1bec49fed707ea1eb7c7591885148e7ff77dde367ec
  version: 9
