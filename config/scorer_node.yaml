# scorer_node parameters (ros2 run navscore_ros scorer_node --ros-args --params-file config/scorer_node.yaml)
scorer_node:
  ros__parameters:
    checkpoint: ""          # '' = the shipped default of each pool's planner (checkpoints/scorers/<planner>_default.pt)
    planner: ""             # '' = dd20 and mf8 (shipped scorers), or the checkpoint's planner
    composition: ""         # epdms | epdms_no_ec; '' = the checkpoint's own
    exact: ""               # components computed exactly (DAC,DDC,EP,LK,HC,EC | all | none); '' = the checkpoint's own
    device: cpu             # cpu | cuda | auto
    markers: true           # also /navscore/selection/path (nav_msgs/Path) and /markers (MarkerArray)
    stats_json: ""
    scene_buffer: 32        # scenes kept for their pools / pools kept waiting for their scene
    input_topic: /navscore/candidates
    output_topic: /navscore/selection
    scene_topic: /navscore/scene
