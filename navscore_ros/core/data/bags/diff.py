"""Comparing two bags by their decoded contents: :func:`diff_bags` (``navscore bags diff A B``).

Two bags written from the same data need not be byte-identical (the file name is recorded in
``metadata.yaml``; floats computed on another machine differ in the last bits, and the compressed
``.mcap``'s length with them), so this compares what the readers give back: the scenes, pools and
selections of each bag, message by message in write order, field by field through the dataclasses
(:mod:`navscore_ros.core.scene`). What "the same bag" means is the **float contract**
(:data:`FLOAT_CONTRACT`, the default of ``navscore bags diff``):

- exact: strings (tokens, ids, names), ints, enums, bools, integer and bool arrays, token sets, shapes,
  dtypes, and per topic the number of messages (a missing tail is one difference);
- floats and float arrays: NaN at the same places (NaN == NaN), the same infinities, and elsewhere
  ``|a - b| <= atol + rtol * max(|a|, |b|)`` with ``atol = rtol = 1e-5``.

Why these numbers: the floats are metres, radians, m/s, seconds and scores in [0, 1]. 1e-5 m (10 µm) and
1e-5 rad are three orders of magnitude below anything the simulation and the metric resolve (boxes,
drivable-area and lane tests at centimetre scale, EPDMS printed to 1e-4 = 0.01 %). The relative part is
what float32 planner / scorer outputs need: a 60 m trajectory coordinate has a float32 spacing of 3.8e-6 m,
and torch reductions in another order (other SIMD kernels) move it by a few of those; docs/DEVELOPING.md
("Floats across machines") has what switching kernels on one machine measured, all well inside the contract. Bit-level checks on one machine use :data:`EXACT`
(``--exact``: ``atol = rtol = 0``).

The result keeps the first ``limit`` differences (topic, message index, token, field path, what differs
and the max absolute difference for numbers), the total count, and the largest absolute difference of
any compared float (also those within the tolerance: how far apart "equal" bags are).
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from navscore_ros.core.data.bags.reader import read_pools, read_scenes, read_selections
from navscore_ros.wire.names import CANDIDATES_TOPIC, SCENE_TOPIC, SELECTION_TOPIC

# What is compared, per topic: the reader of its decoded messages.
READERS: dict[str, Callable[[str | os.PathLike], Iterator]] = {
    SCENE_TOPIC: read_scenes,
    CANDIDATES_TOPIC: read_pools,
    SELECTION_TOPIC: read_selections,
}


@dataclass(frozen=True)
class Tolerance:
    """How far two floats may be apart and still be equal: ``|a - b| <= atol + rtol * max(|a|, |b|)``."""

    atol: float
    rtol: float

    def __post_init__(self):
        for name in ("atol", "rtol"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    @property
    def exact(self) -> bool:
        return self.atol == 0 and self.rtol == 0

    def describe(self) -> str:
        if self.exact:
            return "exact: atol 0, rtol 0"
        name = "the float contract: " if self == FLOAT_CONTRACT else ""
        return f"{name}atol {self.atol:g}, rtol {self.rtol:g}"


FLOAT_CONTRACT = Tolerance(atol=1e-5, rtol=1e-5)  # what "the same bag" means across machines (module docstring)
EXACT = Tolerance(atol=0.0, rtol=0.0)  # bit-identical floats: one machine, one set of kernels


@dataclass(frozen=True)
class Difference:
    """One field that differs: where (topic, message index, the message's scene token, field path) and how."""

    topic: str
    index: int
    token: str
    path: str
    detail: str
    max_abs: float | None = None  # max |a - b| of a numeric field (None: not a numeric difference)

    def line(self) -> str:
        where = f"{self.topic}[{self.index}]" + (f" ({self.token})" if self.token else "")
        return f"{where} {self.path}: {self.detail}"


@dataclass
class BagDiff:
    """The outcome of :func:`diff_bags`; :attr:`equal` is True when no field differs beyond the tolerance."""

    a: str
    b: str
    tolerance: Tolerance
    messages: dict[str, tuple[int, int]] = field(default_factory=dict)  # topic -> (messages in a, in b)
    differences: list[Difference] = field(default_factory=list)  # the first `limit` ones
    count: int = 0  # all differences found
    max_abs_diff: float = 0.0  # largest |a - b| of any compared finite float, within atol or not

    @property
    def equal(self) -> bool:
        return self.count == 0

    def summary(self) -> dict:
        """The one-line JSON summary of ``navscore bags diff``."""
        return {"a": self.a, "b": self.b, "atol": self.tolerance.atol, "rtol": self.tolerance.rtol,
                "contract": self.tolerance == FLOAT_CONTRACT, "equal": self.equal, "differences": self.count,
                "max_abs_diff": self.max_abs_diff,
                "messages": {topic: list(counts) for topic, counts in self.messages.items()}}


class _Walker:
    """Recursive field-by-field comparison of two decoded values, recording into a :class:`BagDiff`."""

    def __init__(self, result: BagDiff, limit: int):
        self.result = result
        self.limit = limit
        self.topic, self.index, self.token = "", 0, ""

    def record(self, path: str, detail: str, max_abs: float | None = None) -> None:
        self.result.count += 1
        if len(self.result.differences) < self.limit:
            self.result.differences.append(Difference(self.topic, self.index, self.token, path or "<message>",
                                                      detail, max_abs))

    def compare(self, a, b, path: str) -> None:
        if dataclasses.is_dataclass(a) and not isinstance(a, type):
            if type(a) is not type(b):
                self.record(path, f"type {type(a).__name__} != {type(b).__name__}")
                return
            for f in dataclasses.fields(a):
                self.compare(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}" if path else f.name)
        elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            self.compare_arrays(a, b, path)
        elif isinstance(a, tuple | list) and isinstance(b, tuple | list):
            if len(a) != len(b):
                self.record(path, f"length {len(a)} != {len(b)}")
                return
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                self.compare(x, y, f"{path}[{i}]")
        elif _is_float(a) and _is_float(b):
            self.compare_floats(float(a), float(b), path)
        elif type(a) is not type(b) and not (isinstance(a, enum.Enum) or isinstance(b, enum.Enum)):
            self.record(path, f"type {type(a).__name__} != {type(b).__name__}")
        elif a != b:
            self.record(path, f"{_short(a)} != {_short(b)}")

    def compare_floats(self, a: float, b: float, path: str) -> None:
        if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                self.record(path, f"{a!r} != {b!r}")
            return
        d = abs(a - b)
        self.result.max_abs_diff = max(self.result.max_abs_diff, d)
        tol = self.result.tolerance
        if d > tol.atol + tol.rtol * max(abs(a), abs(b)):
            self.record(path, f"{a!r} != {b!r}", d)

    def compare_arrays(self, a, b, path: str) -> None:
        if a is None or b is None:
            self.record(path, f"{_short(a)} != {_short(b)}")
            return
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape or x.dtype != y.dtype:
            self.record(path, f"shape/dtype {x.shape} {x.dtype} != {y.shape} {y.dtype}")
            return
        if x.dtype.kind not in "fc":
            if not np.array_equal(x, y):
                self.record(path, f"{int(np.sum(x != y))} of {x.size} elements differ")
            return
        special_differs = bool(np.any(np.isnan(x) != np.isnan(y))  # NaN on one side only
                               or np.any((np.isinf(x) | np.isinf(y)) & (x != y)))  # an inf not matched
        finite = np.isfinite(x) & np.isfinite(y)
        xf, yf = x[finite].astype(np.float64), y[finite].astype(np.float64)  # float32: the bound in float64
        d = np.abs(xf - yf)
        max_abs = float(d.max()) if d.size else 0.0
        self.result.max_abs_diff = max(self.result.max_abs_diff, max_abs)
        tol = self.result.tolerance
        over = int(np.sum(d > tol.atol + tol.rtol * np.maximum(np.abs(xf), np.abs(yf))))
        if special_differs:
            self.record(path, "NaN/inf at different places", max_abs)
        elif over:
            self.record(path, f"{over} of {x.size} elements differ by more than the tolerance", max_abs)


def _is_float(v) -> bool:
    return isinstance(v, float | np.floating)


def _short(v, width: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= width else text[: width - 3] + "..."


def _token(message) -> str:
    """The scene token a decoded message belongs to (Scene.token, CandidatePool / Selection .scene_token)."""
    return str(getattr(message, "token", None) or getattr(message, "scene_token", "") or "")


def diff_bags(a: str | os.PathLike, b: str | os.PathLike, tolerance: Tolerance = FLOAT_CONTRACT, limit: int = 20,
              progress: Callable[[int], None] | None = None) -> BagDiff:
    """Compare the decoded contents of bags ``a`` and ``b`` (see the module docstring) under ``tolerance``
    (default: the float contract); streaming, so memory does not grow with the bags. ``progress(1)`` is
    called after each compared message pair. Raises :class:`BagError` when either bag cannot be read."""
    return diff_messages({topic: read(a) for topic, read in READERS.items()},
                         {topic: read(b) for topic, read in READERS.items()},
                         tolerance, limit, progress, names=(str(a), str(b)))


def diff_messages(a: dict[str, Iterable], b: dict[str, Iterable], tolerance: Tolerance = FLOAT_CONTRACT,
                  limit: int = 20, progress: Callable[[int], None] | None = None,
                  names: tuple[str, str] = ("a", "b")) -> BagDiff:
    """:func:`diff_bags` of decoded messages: ``a`` and ``b`` map a topic to its messages (Scene,
    CandidatePool, Selection dataclasses) in order; a topic missing on one side counts as empty there."""
    result = BagDiff(names[0], names[1], tolerance)
    walker = _Walker(result, limit)
    for topic in dict.fromkeys([*a, *b]):
        n_a = n_b = 0
        for index, (x, y) in enumerate(itertools.zip_longest(a.get(topic, ()), b.get(topic, ()))):
            n_a += x is not None
            n_b += y is not None
            walker.topic, walker.index, walker.token = topic, index, _token(x if x is not None else y)
            if x is None or y is None:
                continue  # counted below: one difference for the whole missing tail
            walker.compare(x, y, "")
            if progress is not None:
                progress(1)
        if n_a or n_b:
            result.messages[topic] = (n_a, n_b)
        if n_a != n_b:
            walker.topic, walker.index, walker.token = topic, min(n_a, n_b), ""
            walker.record("<count>", f"{n_a} messages in a, {n_b} in b")
    return result
