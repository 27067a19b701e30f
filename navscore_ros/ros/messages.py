"""rclpy messages of ``navscore_msgs``: the factory the wire mapping builds them with, and Labels -> SubScores.

The field mapping is ``navscore_ros.wire.mapping`` (the same for bags and topics); what is rclpy's is here:
:func:`rclpy_factory`, the :data:`~navscore_ros.wire.mapping.MessageFactory` of rclpy message classes, and
:func:`labels_to_subscores` (``labeling.Labels`` of N candidates -> N ``SubScores``, what the labeler and rung
services answer). Reading needs no factory: ``mapping.msg_to_*`` works on rclpy messages directly.

    make = rclpy_factory()                              # navscore_msgs.msg classes (cached)
    msg = mapping.scene_to_msg(scene, make)             # navscore_msgs.msg.Scene
    scene = mapping.msg_to_scene(msg)                   # validated Scene
    subs = labels_to_subscores(labels)                  # one SubScores per candidate

``msg_module`` arguments default to ``navscore_msgs.msg``; pass another module (with the same class names)
only for tests.
"""

from __future__ import annotations

import array
import functools
from types import ModuleType

import builtin_interfaces.msg
import navscore_msgs.msg
import numpy as np
import std_msgs.msg

from navscore_ros.core.labeling import SUBSCORES, Labels
from navscore_ros.wire import mapping
from navscore_ros.wire.names import MSG_PACKAGE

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


@functools.cache
def rclpy_factory(msg_module: ModuleType | None = None) -> mapping.MessageFactory:
    """A factory ``make(type_name, **fields)`` building rclpy messages (one per module, cached).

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


def labels_to_subscores(labels: Labels, msg_module: ModuleType | None = None) -> list:
    """``labeling.Labels`` of N candidates -> N ``navscore_msgs.msg.SubScores`` (NaN kept, with the labels'
    ``metric_version``)."""
    make = rclpy_factory(msg_module)
    version = str(labels.metric_version)
    return [
        mapping.subscores_to_msg({**{n: getattr(labels, n)[i] for n in SUBSCORES},
                                  "epdms": labels.epdms[i], "pdms": labels.pdms[i]}, make, version)
        for i in range(len(labels.epdms))
    ]
