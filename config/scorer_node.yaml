# scorer_node parameters (ros2 run navscore_ros scorer_node --ros-args --params-file config/scorer_node.yaml)
scorer_node:
  ros__parameters:
    checkpoint: ""          # '' = the shipped plain scorer of each pool's planner (checkpoints/scorers/<planner>_plain.pt)
    planner: ""             # '' = dd20 and mf8 (shipped scorers), or the checkpoint's planner
    composition: ""         # epdms | epdms_no_ec; '' = the checkpoint's own
    device: cpu             # cpu | cuda | auto
    markers: true           # also /navscore/selection/path (nav_msgs/Path) and /markers (MarkerArray)
    stats_json: ""
    input_topic: /navscore/candidates
    output_topic: /navscore/selection
