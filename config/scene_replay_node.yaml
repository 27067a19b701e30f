# Parameters of scene_replay_node (navscore_ros/ros/nodes/scene_replay_node.py).
# Use: make run NODE=scene_replay_node ARGS="--ros-args --params-file config/scene_replay_node.yaml"
scene_replay_node:
  ros__parameters:
    bag: "bags/sample_tiny"      # rosbag2 directory (or a single .mcap file) holding navscore_msgs/msg/Scene
    rate_hz: 2.0                 # scenes published per second
    loop: false                  # start over at the end of the bag instead of stopping
    topic: "/navscore/scene"     # output topic (RELIABLE, KEEP_LAST depth 10)
