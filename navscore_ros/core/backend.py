"""Which implementation of the labeler's hot loops runs: ``"numba"`` (default) or ``"numpy"`` (the baseline).

The simulator (``sim.simulate_poses``), the per-step ego areas, the NC/TTC contact pass, LK's segment
grid, EP's projection and the reference planner's IDM unroll and corridor occupancy
(``reference.plan_reference``; ``tests/core/test_reference.py``) each have two implementations that return the same bits (``core.kernels``
says how; ``tests/core/test_labeling_dense.py`` checks whole label sets of dense pools on every shipped
bag and the golden cases in one process):

- ``"numpy"``: the batched numpy path the project had first, kept as the named baseline (and the
  figure ``navscore bench labeling`` prints beside the fast one);
- ``"numba"``: loop kernels of ``core.kernels``, compiled on first use and cached on disk.

A backend is chosen per call (``backend=`` of ``labeling.label``, ``metric.score``,
``metric.proposal_metrics``, ``sim.simulate_poses``, ...), never by module state. This module does not
import numba: :func:`kernels` imports ``core.kernels`` on first use, so a process that never labels with
the fast path never pays numba's import.
"""

from __future__ import annotations

from types import ModuleType
from typing import Literal

Backend = Literal["numba", "numpy"]
BACKENDS: tuple[str, ...] = ("numba", "numpy")
DEFAULT_BACKEND: Backend = "numba"


def check_backend(backend: str) -> str:
    """``backend`` itself, or ValueError naming the valid ones."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    return backend


def kernels() -> ModuleType:
    """The numba kernels (``navscore_ros.core.kernels``), imported on first use."""
    from navscore_ros.core import kernels as module

    return module
