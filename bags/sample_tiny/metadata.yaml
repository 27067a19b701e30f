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
        RIHS01_a12b3bb30d0eae57f89d272e31b1a218d33c7bce0c0f314a726d5e5e4f2fafed
  - message_count: 6
    topic_metadata:
      name: /navscore/candidates
      offered_qos_profiles: []
      serialization_format: cdr
      type: navscore_msgs/msg/CandidatePool
      type_description_hash: 
        RIHS01_52af804d1610fbaba510a4e3a26c84f86cc7dd09b805f6f4cac440283e1182f6
  version: 9
