"""The scoring pipeline: replay -> planner -> scorer -> recorder.

    ros2 launch navscore_ros pipeline.launch.py bag:=bags/procedural_test planner:=dd20 out:=runs/NAME/bag

For a real ROS 2 install only: launch / launch_ros are not on PyPI, so this file is installed for users
with a ROS install and is NOT exercised by this project's tests or CI. On the PyPI setup the same graph
runs with ``navscore run-pipeline`` (one process per node, a private ROS domain, counted and stopped).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    bag, planner, out = LaunchConfiguration("bag"), LaunchConfiguration("planner"), LaunchConfiguration("out")
    scorer = LaunchConfiguration("scorer")
    return LaunchDescription([
        DeclareLaunchArgument("bag", description="scene bag to replay"),
        DeclareLaunchArgument("planner", default_value="dd20", description="dd20 | mf8"),
        DeclareLaunchArgument("scorer", default_value="", description="scorer checkpoint ('' = shipped)"),
        DeclareLaunchArgument("out", description="output bag directory (must not exist)"),
        Node(package="navscore_ros", executable="selection_recorder_node", output="screen",
             parameters=[{"bag": out, "stop_after_replay": True}]),
        Node(package="navscore_ros", executable="scorer_node", output="screen",
             parameters=[{"checkpoint": scorer, "planner": planner}]),
        Node(package="navscore_ros", executable="planner_node", output="screen", parameters=[{"profile": planner}]),
        Node(package="navscore_ros", executable="scene_replay_node", output="screen",
             parameters=[{"bag": bag, "paced": True, "wait_for_subscribers": 2, "candidates_subscribers": 2,
                          "selection_subscribers": 2}]),
    ])
