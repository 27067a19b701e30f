rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 61000000001
  files:
  - duration:
      nanoseconds: 61000000001
    message_count: 12
    path: sample_tiny.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
  message_count: 12
  relative_file_paths:
  - sample_tiny.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 6
    topic_metadata:
      name: /navscore/scene
      offered_qos_profiles: []
      serialization_format: cdr
      type: navscore_msgs/msg/Scene
      type_description_hash: 
        RIHS01_5a98028dfc9dd84e1904b1bec49fed707ea1eb7c7591885148e7ff77dde367ec
  - message_count: 6
    topic_metadata:
      name: /navscore/candidates
      offered_qos_profiles: []
      serialization_format: cdr
      type: navscore_msgs/msg/CandidatePool
      type_description_hash: 
        RIHS01_f931adbcafaa9ed65a4c9fd755f25ed7b96c25faf029710cec4005c9ce6a1518
  version: 9
