"""Scene bags: rosbag2 directories (``metadata.yaml`` + one zstd-chunked ``.mcap``) of navscore_msgs messages,
written and read with ``rosbags`` only (no ROS runtime). Import from here; each job has its own module:

- ``writer.py``     :class:`BagWriter` (streaming, staged: renamed into place only when complete and non-empty),
                   :func:`write_scenes`, ``TOPIC_TYPES`` (the bag's topics)
- ``reader.py``     :func:`read_scenes` (also with their stored bytes: :func:`read_scene_messages`), :func:`read_pools` (streaming), :class:`ReadStats`, connection checks
- ``recovery.py``   :func:`recover` (the ``.mcap`` of a writer that died -> a new bag)
- ``info.py``       :class:`BagInfo`, :func:`bag_info` (``navscore bags info``), :func:`message_counts`
- ``diff.py``       :class:`BagDiff`, :func:`diff_bags`, :func:`diff_messages` (``navscore bags diff``: decoded
                   contents under the float contract :data:`FLOAT_CONTRACT`, or :data:`EXACT`)

What a message looks like is the wire room's (``navscore_ros.wire``, shared with the rclpy nodes): topic, type
and frame names (``wire.names``), our ``.msg`` definitions and the typestore (``wire.msgtypes``), the field
mapping (``wire.mapping``) and :class:`BagError` (``wire.errors``, re-exported here: every module of this
package raises it).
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
from navscore_ros.core.data.bags.info import BagInfo, bag_info, message_counts
from navscore_ros.core.data.bags.reader import ReadStats, read_pools, read_scene_messages, read_scenes, read_selections
from navscore_ros.core.data.bags.recovery import recover
from navscore_ros.core.data.bags.writer import TOPIC_TYPES, BagWriter, EmptyBagError, qos, write_scenes
from navscore_ros.wire.errors import BagError

__all__ = [
    "EXACT", "FLOAT_CONTRACT", "TOPIC_TYPES", "BagDiff", "BagError", "BagInfo", "BagWriter", "Difference",
    "EmptyBagError", "ReadStats", "Tolerance", "bag_info", "diff_bags", "diff_messages", "message_counts", "qos",
    "read_pools", "read_scene_messages", "read_scenes", "read_selections", "recover", "write_scenes",
]
