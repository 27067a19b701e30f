cmake_minimum_required(VERSION 3.20)
project(navscore_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Trajectory.msg"
  "msg/EgoStatus.msg"
  "msg/AgentTrack.msg"
  "msg/MapPolygon.msg"
  "msg/TrafficLight.msg"
  "msg/Scene.msg"
  "msg/CandidatePool.msg"
  "msg/SubScores.msg"
  "msg/Rung.msg"
  "msg/Selection.msg"
  "msg/ReplayStatus.msg"
  "srv/GenerateRungs.srv"
  "srv/LabelCandidates.srv"
  DEPENDENCIES builtin_interfaces std_msgs
)

# The ROS 2 wheels on PyPI (ros-*-msgs) were built in a manylinux container and export build-machine
# paths (/opt/python/cp3XX-cp3XX/...) in INTERFACE_INCLUDE_DIRECTORIES of every
# <pkg>::<pkg>__rosidl_generator_py target. CMake's generate step rejects non-existent include paths on
# imported targets (and colcon then fails the package), so drop them; our own target gets the real
# Python/NumPy include dirs from find_package(Python3). A no-op on a regular ROS install.
# See docs/ros2_setup.md.
get_property(_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_tgt IN LISTS _imported_targets)
  if(_tgt MATCHES "__rosidl_generator_py$")
    get_target_property(_inc ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc)
      list(FILTER _inc EXCLUDE REGEX "^/opt/python/")
      set_target_properties(${_tgt} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_inc}")
    endif()
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
