# Frozen planners: planner_node parameters and the built-in profiles' training overrides.
#
# planner_node:  make run NODE=planner_node ARGS="--ros-args --params-file config/planners.yaml"
# train-planner: navscore train-planner --profile dd20 --scenes DIR   (reads profiles.<profile> below)
#
# The profile defaults live in navscore_ros/core/planners/config.py (PROFILES); the values below are
# applied on top of them by `navscore train-planner` (--config), and every checkpoint stores the full
# config it was trained with, so a loaded planner never depends on this file.
planner_node:
  ros__parameters:
    profile: dd20          # dd20 | mf8 | logged
    checkpoint: ""         # "" = checkpoints/planners/<profile>.pt
    device: cpu            # cpu | cuda | auto
    pools: ""              # logged: bag or .npz with recorded pools
    pool_planner: ""       # logged: planner name when the source holds several
    input_topic: /navscore/scene
    output_topic: /navscore/candidates

profiles:
  dd20: {}
  mf8: {}
