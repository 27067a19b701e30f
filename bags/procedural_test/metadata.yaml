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
    path: bag.mcap
    starting_time:
      nanoseconds_since_epoch: 1841116544500000000
  message_count: 288
  relative_file_paths:
  - bag.mcap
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
        RIHS01_5a98028dfc9dd84e1904b1bec49fed707ea1eb7c7591885148e7ff77dde367ec
  version: 9
