"""The ROS graph names of navscore, defined once: packages, frame, message and service types, topics, services.

Plain strings, no import: the wire mapping (``mapping.py``), the ROS-free core (scene bags,
``navscore_ros.core.data.bags``) and the rclpy nodes (``navscore_ros.ros``) all take their names from here,
so a bag's topics and the live topics agree.

Topics (QoS: see docs/ARCHITECTURE.md "QoS per topic"; data topics RELIABLE, VOLATILE, KEEP_LAST 10)::

    /navscore/scene              navscore_msgs/msg/Scene              one per scene (scene_replay_node)
    /navscore/candidates         navscore_msgs/msg/CandidatePool      one per scene and planner (planner_node)
    /navscore/selection          navscore_msgs/msg/Selection          one per pool (scorer_node)
    /navscore/selection/path     nav_msgs/msg/Path                    the chosen trajectory (scorer_node, RViz)
    /navscore/selection/markers  visualization_msgs/msg/MarkerArray   the pool coloured by score (scorer_node)
    /navscore/replay_status      navscore_msgs/msg/ReplayStatus       TRANSIENT_LOCAL depth 1 (scene_replay_node)

Services::

    /navscore/label_candidates   navscore_msgs/srv/LabelCandidates   (labeler_node)
    /navscore/generate_rungs     navscore_msgs/srv/GenerateRungs     (rung_generator_node)
"""

from __future__ import annotations

#: The ament_python package (share/navscore_ros holds config/ and launch/).
PACKAGE = "navscore_ros"
#: The interface package (msg_defs/).
MSG_PACKAGE = "navscore_msgs"
#: ``header.frame_id`` of every message: the ego frame at the scene's t0.
FRAME_ID = "ego_t0"

# Message types
TRAJECTORY_TYPE = f"{MSG_PACKAGE}/msg/Trajectory"
EGO_STATUS_TYPE = f"{MSG_PACKAGE}/msg/EgoStatus"
AGENT_TRACK_TYPE = f"{MSG_PACKAGE}/msg/AgentTrack"
MAP_POLYGON_TYPE = f"{MSG_PACKAGE}/msg/MapPolygon"
TRAFFIC_LIGHT_TYPE = f"{MSG_PACKAGE}/msg/TrafficLight"
SCENE_TYPE = f"{MSG_PACKAGE}/msg/Scene"
POOL_TYPE = f"{MSG_PACKAGE}/msg/CandidatePool"
SUBSCORES_TYPE = f"{MSG_PACKAGE}/msg/SubScores"
RUNG_TYPE = f"{MSG_PACKAGE}/msg/Rung"
SELECTION_TYPE = f"{MSG_PACKAGE}/msg/Selection"
REPLAY_STATUS_TYPE = f"{MSG_PACKAGE}/msg/ReplayStatus"

# Service types
LABEL_CANDIDATES_TYPE = f"{MSG_PACKAGE}/srv/LabelCandidates"
GENERATE_RUNGS_TYPE = f"{MSG_PACKAGE}/srv/GenerateRungs"

# Topics
SCENE_TOPIC = "/navscore/scene"
CANDIDATES_TOPIC = "/navscore/candidates"
SELECTION_TOPIC = "/navscore/selection"
SELECTION_PATH_TOPIC = "/navscore/selection/path"
SELECTION_MARKERS_TOPIC = "/navscore/selection/markers"
REPLAY_STATUS_TOPIC = "/navscore/replay_status"

# Services
LABEL_SERVICE = "/navscore/label_candidates"
RUNGS_SERVICE = "/navscore/generate_rungs"
