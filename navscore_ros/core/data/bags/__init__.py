"""Scene bags: rosbag2 directories (``metadata.yaml`` + one zstd-chunked ``.mcap``) of navscore_msgs messages,
written and read with ``rosbags`` only (no ROS runtime). Import from here; each job has its own module:

- ``errors.py``     :class:`BagError`, the one exception (names the bag path and the problem)
- ``msgtypes.py``   :func:`msg_dir`, :func:`typestore` (built from ``msg_defs/msg``), :func:`deserialize`,
  :func:`rosbags_factory`
- ``mapping.py``    the one Scene / CandidatePool / trajectory <-> message field mapping, through a
  :data:`MessageFactory` (also used by ``navscore_ros.ros.convert`` for rclpy messages)
- ``writer.py``     :class:`BagWriter` (streaming, staged: renamed into place only when complete and non-empty),
                   :func:`write_scenes`, ``TOPIC_TYPES`` (the bag's topics)
- ``reader.py``     :func:`read_scenes` (also with their stored bytes: :func:`read_scene_messages`), :func:`read_pools` (streaming), :class:`ReadStats`, connection checks
- ``recovery.py``   :func:`recover` (the ``.mcap`` of a writer that died -> a new bag)
- ``info.py``       :class:`BagInfo`, :func:`bag_info` (``navscore bags info``), :func:`message_counts`
- ``diff.py``       :class:`BagDiff`, :func:`diff_bags`, :func:`diff_messages` (``navscore bags diff``: decoded
                   contents under the float contract :data:`FLOAT_CONTRACT`, or :data:`EXACT`)

Topic, type and frame names come from ``navscore_ros.names`` (the old ``PKG`` is ``names.MSG_PACKAGE``,
``POOL_TOPIC`` is ``names.CANDIDATES_TOPIC``).
"""

from navscore_ros.core.data.bags.diff import (
    EXACT,
    FLOAT_CONTRACT,
    BagDiff,
    Difference,
    Tolerance,
    diff_bags,
    diff_messages,
)
from navscore_ros.core.data.bags.errors import BagError
from navscore_ros.core.data.bags.info import BagInfo, bag_info, message_counts
from navscore_ros.core.data.bags.mapping import (
    MessageFactory,
    msg_to_pool,
    msg_to_scene,
    msg_to_selection,
    msg_to_trajectory,
    msgs_to_trajectories,
    pool_to_msg,
    scene_to_msg,
    selection_to_msg,
    trajectories_to_msgs,
    trajectory_to_msg,
)
from navscore_ros.core.data.bags.msgtypes import deserialize, msg_dir, rosbags_factory, typestore
from navscore_ros.core.data.bags.reader import ReadStats, read_pools, read_scene_messages, read_scenes, read_selections
from navscore_ros.core.data.bags.recovery import recover
from navscore_ros.core.data.bags.writer import TOPIC_TYPES, BagWriter, EmptyBagError, qos, write_scenes
from navscore_ros.names import (
    CANDIDATES_TOPIC,
    FRAME_ID,
    POOL_TYPE,
    SCENE_TOPIC,
    SCENE_TYPE,
    SELECTION_TOPIC,
    SELECTION_TYPE,
)

__all__ = [
    "CANDIDATES_TOPIC", "FRAME_ID", "POOL_TYPE", "SCENE_TOPIC", "SCENE_TYPE", "SELECTION_TOPIC", "SELECTION_TYPE",
    "TOPIC_TYPES", "BagDiff", "BagError", "BagInfo", "BagWriter", "EmptyBagError", "MessageFactory", "ReadStats", "bag_info", "deserialize",
    "EXACT", "FLOAT_CONTRACT", "Difference", "Tolerance", "diff_bags", "diff_messages", "message_counts",
    "msg_dir", "msg_to_pool", "msg_to_scene", "msg_to_selection", "msg_to_trajectory", "msgs_to_trajectories",
    "pool_to_msg", "qos", "read_pools", "read_scene_messages", "read_scenes", "read_selections", "recover", "rosbags_factory",
    "scene_to_msg", "selection_to_msg", "trajectories_to_msgs", "trajectory_to_msg", "typestore", "write_scenes",
]
