"""Replay a scene bag and count the scenes: `ros2 launch navscore_ros scene_replay.launch.py bag:=PATH`.

For a real ROS 2 install only (launch / launch_ros are not on PyPI, so this file is installed for layout
parity and is not exercised by the PyPI-based tests; `make demo` does the same with two processes).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    bag = LaunchConfiguration("bag")
    rate = LaunchConfiguration("rate_hz")
    return LaunchDescription([
        DeclareLaunchArgument("bag", description="scene bag directory"),
        DeclareLaunchArgument("rate_hz", default_value="2.0"),
        Node(package="navscore_ros", executable="scene_counter_node", output="screen"),
        Node(package="navscore_ros", executable="scene_replay_node", output="screen",
             parameters=[{"bag": bag, "rate_hz": rate, "wait_for_subscribers": 1}]),
    ])
