"""rclpy messages (``navscore_msgs.msg``) <-> the core dataclasses of ``navscore_ros.core.scene`` and labels.

The field mapping itself lives in ``navscore_ros.core.data.bags.mapping`` (shared with the rosbags bag layer,
so a scene becomes the same message whether it goes to a bag or onto a topic); this module plugs in an
rclpy message factory. Reading (``msg_to_*``) works on rclpy messages directly. The sub-score fields of
``SubScores`` are the metric's ``SUBSCORES`` (NC..EC), lower-cased.

    msg = scene_to_msg(scene)              # navscore_msgs.msg.Scene
    scene = msg_to_scene(msg)              # validated Scene (SceneValidationError on bad input)
    pool_msg = pool_to_msg(pool, timestamp_us=scene.timestamp_us)
    pool = msg_to_pool(pool_msg)
    sel_msg = selection_to_msg(selection, timestamp_us=scene.timestamp_us)
    selection = msg_to_selection(sel_msg)
    sub = subscores_to_msg(values)         # dict/sequence of the nine sub-scores + epdms + pdms
    subs = labels_to_subscores(labels)     # labeling.Labels -> one SubScores per candidate

``msg_module`` arguments default to ``navscore_msgs.msg``; pass another module (with the same class names)
only for tests.
"""

from __future__ import annotations

import array
import functools
from collections.abc import Mapping, Sequence
from types import ModuleType

import builtin_interfaces.msg
import navscore_msgs.msg
import numpy as np
import std_msgs.msg

from navscore_ros.core.data.bags import mapping
from navscore_ros.core.labeling import SUBSCORES, Labels
from navscore_ros.core.scene import CandidatePool, Scene, Selection
from navscore_ros.names import MSG_PACKAGE, SUBSCORES_TYPE

#: ``SubScores`` field names of the nine sub-scores, in NAVSIM order (nc, dac, ..., ec).
SUBSCORE_FIELDS = tuple(name.lower() for name in SUBSCORES)

#: Message modules of the other packages the mapping builds messages of (headers and stamps).
_OTHER_MODULES = {"builtin_interfaces": builtin_interfaces.msg, "std_msgs": std_msgs.msg}


#: Python ``array`` type codes of the ROS basic types an rclpy message stores unbounded sequences of as
#: ``array.array`` (rosidl_generator_py). Such a field given an ``array.array`` of its code is stored as it is;
#: anything else is copied element by element in Python (~0.1 us a value: 1 ms for one pool's context).
_ARRAY_CODES = {"float": "f", "double": "d", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
                "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q"}
_NUMPY_OF_CODE = {c: np.dtype(c) for c in _ARRAY_CODES.values()}


@functools.cache
def _message_class(module: ModuleType, name: str) -> tuple[type, dict[str, str]]:
    """The rclpy class of ``pkg/msg/Name`` and {field: array type code} of its basic-type sequences."""
    pkg, _, short = name.split("/")
    cls = getattr(module if pkg == MSG_PACKAGE else _OTHER_MODULES[pkg], short)
    codes = {}
    for field, kind in cls.get_fields_and_field_types().items():
        if kind.startswith("sequence<") and (code := _ARRAY_CODES.get(kind[len("sequence<"):-1])):
            codes[field] = code
    return cls, codes


def _as_array(value: np.ndarray, code: str) -> array.array:
    out = array.array(code)
    out.frombytes(np.ascontiguousarray(value).tobytes())
    return out


def rclpy_factory(msg_module: ModuleType | None = None) -> mapping.MessageFactory:
    """A factory ``make(type_name, **fields)`` building rclpy messages.

    ``navscore_msgs/msg/X`` -> ``msg_module.X`` (default ``navscore_msgs.msg``); ``std_msgs/msg/Header``
    and ``builtin_interfaces/msg/Time`` from those packages. rclpy's generated setters want Python bools
    in ``bool[]`` fields, so numpy bool arrays are passed as lists; a numpy array of exactly a number
    sequence field's type is passed as an ``array.array`` (one copy instead of a Python loop over its values;
    any other dtype goes the element-wise way, with rclpy's own conversion and range checks).
    """
    module = msg_module if msg_module is not None else navscore_msgs.msg

    def make(name: str, **fields):
        cls, codes = _message_class(module, name)
        for key, value in fields.items():
            if isinstance(value, np.ndarray):
                if value.dtype == bool:
                    fields[key] = value.tolist()
                elif key in codes and value.dtype == _NUMPY_OF_CODE[codes[key]]:
                    fields[key] = _as_array(value, codes[key])
        return cls(**fields)

    return make


def scene_to_msg(scene: Scene, msg_module: ModuleType | None = None):
    """A :class:`Scene` -> ``navscore_msgs.msg.Scene``."""
    return mapping.scene_to_msg(scene, rclpy_factory(msg_module))


def msg_to_scene(msg) -> Scene:
    """``navscore_msgs.msg.Scene`` -> a validated :class:`Scene` (SceneValidationError names token and field)."""
    return mapping.msg_to_scene(msg)


def pool_to_msg(pool: CandidatePool, msg_module: ModuleType | None = None, timestamp_us: int = 0):
    """A :class:`CandidatePool` -> ``navscore_msgs.msg.CandidatePool`` (header stamp = ``timestamp_us``)."""
    return mapping.pool_to_msg(pool, rclpy_factory(msg_module), timestamp_us)


def msg_to_pool(msg) -> CandidatePool:
    """``navscore_msgs.msg.CandidatePool`` -> a validated :class:`CandidatePool`."""
    return mapping.msg_to_pool(msg)


def selection_to_msg(selection: Selection, msg_module: ModuleType | None = None, timestamp_us: int = 0):
    """A :class:`Selection` -> ``navscore_msgs.msg.Selection`` (header stamp = ``timestamp_us``)."""
    return mapping.selection_to_msg(selection, rclpy_factory(msg_module), timestamp_us)


def msg_to_selection(msg) -> Selection:
    """``navscore_msgs.msg.Selection`` -> a validated :class:`Selection`."""
    return mapping.msg_to_selection(msg)


def trajectories_to_msgs(trajectories: np.ndarray, msg_module: ModuleType | None = None) -> list:
    """(N, 8, 3) ego-frame poses -> N ``navscore_msgs.msg.Trajectory``."""
    return mapping.trajectories_to_msgs(rclpy_factory(msg_module), trajectories)


def msgs_to_trajectories(msgs: Sequence, token: str = "?", name: str = "trajectories") -> np.ndarray:
    """N ``Trajectory`` messages -> (N, 8, 3)."""
    return mapping.msgs_to_trajectories(msgs, token, name)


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
    return make(SUBSCORES_TYPE, metric_version=metric_version, **fields)


def labels_to_subscores(labels: Labels, msg_module: ModuleType | None = None) -> list:
    """``labeling.Labels`` of N candidates -> N ``navscore_msgs.msg.SubScores`` (NaN kept, with the labels'
    ``metric_version``)."""
    version = str(labels.metric_version)
    return [
        subscores_to_msg({**{n: getattr(labels, n)[i] for n in SUBSCORES},
                          "epdms": labels.epdms[i], "pdms": labels.pdms[i]}, version, msg_module)
        for i in range(len(labels.epdms))
    ]


def msg_to_subscores(msg) -> dict[str, float]:
    """``SubScores`` -> ``{"NC": .., ..., "EC": .., "epdms": .., "pdms": ..}`` (NaN kept)."""
    out = {n.upper(): float(getattr(msg, n)) for n in SUBSCORE_FIELDS}
    out["epdms"] = float(msg.epdms)
    out["pdms"] = float(msg.pdms)
    return out
