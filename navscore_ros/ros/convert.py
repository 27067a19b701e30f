"""rclpy messages (``navscore_msgs.msg``) <-> the core dataclasses of ``navscore_ros.core.scene``.

The field mapping itself lives in ``navscore_ros.core.data.bags`` (shared with the rosbags bag layer, so a
scene becomes the same message whether it goes to a bag or onto a topic); this module plugs in an rclpy
message factory. Reading (``msg_to_*``) works on rclpy messages directly.

    msg = scene_to_msg(scene)              # navscore_msgs.msg.Scene
    scene = msg_to_scene(msg)              # validated Scene (SceneValidationError on bad input)
    pool_msg = pool_to_msg(pool, timestamp_us=scene.timestamp_us)
    pool = msg_to_pool(pool_msg)
    sub = subscores_to_msg(values)         # dict/sequence of the nine sub-scores + epdms + pdms

``msg_module`` arguments default to ``navscore_msgs.msg``; pass another module (with the same class names)
only for tests.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from types import ModuleType

import numpy as np

from navscore_ros.core.data import bags
from navscore_ros.core.scene import CandidatePool, Scene

SUBSCORE_FIELDS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


def rclpy_factory(msg_module: ModuleType | None = None) -> bags.MessageFactory:
    """A factory ``make(type_name, **fields)`` building rclpy messages.

    ``navscore_msgs/msg/X`` -> ``msg_module.X`` (default ``navscore_msgs.msg``); other packages' types by
    import (``std_msgs.msg.Header``, ``builtin_interfaces.msg.Time``). rclpy's generated setters want
    Python bools in ``bool[]`` fields, so numpy bool arrays are passed as lists.
    """
    module = msg_module if msg_module is not None else importlib.import_module("navscore_msgs.msg")
    cache: dict[str, type] = {}

    def make(name: str, **fields):
        cls = cache.get(name)
        if cls is None:
            pkg, _, short = name.split("/")
            cls = getattr(module if pkg == bags.PKG else importlib.import_module(f"{pkg}.msg"), short)
            cache[name] = cls
        for key, value in fields.items():
            if isinstance(value, np.ndarray) and value.dtype == bool:
                fields[key] = value.tolist()
        return cls(**fields)

    return make


def scene_to_msg(scene: Scene, msg_module: ModuleType | None = None):
    """A :class:`Scene` -> ``navscore_msgs.msg.Scene``."""
    return bags.scene_to_msg(scene, rclpy_factory(msg_module))


def msg_to_scene(msg) -> Scene:
    """``navscore_msgs.msg.Scene`` -> a validated :class:`Scene` (SceneValidationError names token and field)."""
    return bags.msg_to_scene(msg)


def pool_to_msg(pool: CandidatePool, msg_module: ModuleType | None = None, timestamp_us: int = 0):
    """A :class:`CandidatePool` -> ``navscore_msgs.msg.CandidatePool`` (header stamp = ``timestamp_us``)."""
    return bags.pool_to_msg(pool, rclpy_factory(msg_module), timestamp_us)


def msg_to_pool(msg) -> CandidatePool:
    """``navscore_msgs.msg.CandidatePool`` -> a validated :class:`CandidatePool`."""
    return bags.msg_to_pool(msg)


def trajectories_to_msgs(trajectories: np.ndarray, msg_module: ModuleType | None = None) -> list:
    """(N, 8, 3) ego-frame poses -> N ``navscore_msgs.msg.Trajectory``."""
    return bags.trajectories_to_msgs(rclpy_factory(msg_module), trajectories)


def msgs_to_trajectories(msgs: Sequence, token: str = "?", name: str = "trajectories") -> np.ndarray:
    """N ``Trajectory`` messages -> (N, 8, 3)."""
    return bags.msgs_to_trajectories(msgs, token, name)


def subscores_to_msg(values: Mapping[str, float] | Sequence[float], metric_version: str = "",
                     msg_module: ModuleType | None = None):
    """Sub-scores -> ``navscore_msgs.msg.SubScores``.

    ``values``: a mapping with keys NC..EC (any case) plus optional ``epdms``/``pdms``, or a sequence of
    the nine sub-scores in NAVSIM order (NC DAC DDC TLC EP TTC LK HC EC) optionally followed by epdms,
    pdms. Missing entries are NaN (undefined).
    """
    make = rclpy_factory(msg_module)
    names = (*SUBSCORE_FIELDS, "epdms", "pdms")
    if isinstance(values, Mapping):
        lower = {str(k).lower(): float(v) for k, v in values.items()}
        fields = {n: lower.get(n, float("nan")) for n in names}
    else:
        seq = [float(v) for v in values]
        if len(seq) not in (9, 11):
            raise ValueError(f"sub-scores: expected 9 or 11 values (NC..EC [, epdms, pdms]), got {len(seq)}")
        fields = {n: (seq[i] if i < len(seq) else float("nan")) for i, n in enumerate(names)}
    return make(f"{bags.PKG}/msg/SubScores", metric_version=metric_version, **fields)


def msg_to_subscores(msg) -> dict[str, float]:
    """``SubScores`` -> ``{"NC": .., ..., "EC": .., "epdms": .., "pdms": ..}`` (NaN kept)."""
    out = {n.upper(): float(getattr(msg, n)) for n in SUBSCORE_FIELDS}
    out["epdms"] = float(msg.epdms)
    out["pdms"] = float(msg.pdms)
    return out
