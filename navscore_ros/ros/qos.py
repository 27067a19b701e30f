"""The QoS profiles of the navscore topics, and their rosbags form.

``reliable_qos(depth=10)``
    RELIABLE, VOLATILE, KEEP_LAST(depth): the profile of every navscore data topic.

``transient_local_qos(depth=1)``
    RELIABLE, TRANSIENT_LOCAL, KEEP_LAST(depth): a latched topic (a late subscriber gets the last message).

``qos_to_rosbags(profile)``
    An rclpy QoSProfile -> the rosbags ``Qos`` a bag's ``metadata.yaml`` records (offered_qos_profiles).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def reliable_qos(depth: int = 10) -> QoSProfile:
    """RELIABLE + VOLATILE + KEEP_LAST(depth): the QoS of the navscore data topics."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def transient_local_qos(depth: int = 1) -> QoSProfile:
    """RELIABLE + TRANSIENT_LOCAL + KEEP_LAST(depth): a latched topic (a late subscriber gets the last message)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_to_rosbags(profile: QoSProfile):
    """An rclpy QoSProfile -> ``rosbags.interfaces.Qos`` (what rosbag2 writes as an offered QoS profile)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(d) -> QosTime:
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        if sec >= 0x7FFFFFFF:  # rmw's "infinite" (the default): written as rosbag2 writes it
            return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
        return QosTime(sec, nsec)

    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)), durability=QosDurability(int(profile.durability)),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))
