"""The wire room: how navscore's data looks on a ROS topic and in a bag. ROS-free (no rclpy import): the
rclpy nodes (``navscore_ros.ros``) and the bag layer of the core (``navscore_ros.core.data.bags``) both take
their names, message types and field mapping from here, so a scene becomes the same message either way.

- ``names.py``      the ROS graph's names, defined once: packages, frame id, message and service types,
                   topics, services (plain strings)
- ``msgtypes.py``   our ``.msg`` definitions for rosbags: :func:`msg_dir`, the :func:`typestore` built from
                   them, :func:`deserialize` (CDR, also rclpy's padded bytes), :func:`rosbags_factory`
- ``mapping.py``    the one field mapping ``Scene`` / ``CandidatePool`` / ``Selection`` / trajectories /
                   sub-scores <-> messages, through a :data:`MessageFactory`, with the shape checks of
                   every received array
- ``errors.py``     :class:`BagError`, raised where a bag or our message definitions cannot be read

Nothing is re-exported here (importing the names must not load rosbags): import the module you need,
``from navscore_ros.wire import mapping, names``.
"""
