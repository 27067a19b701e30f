"""The frozen-planner interface every planner in this package implements, and its error type.

A *frozen planner* maps one scene to a :class:`~navscore_ros.core.scene.CandidatePool`: N trajectories
(8 poses x (x, y, heading), ego frame at t0), the planner's own confidence per candidate (higher is
better; its own pick is the argmax) and its scene-context tokens (T x D float32) that a scorer reads.
Nothing downstream ever changes a frozen planner: the scorer only re-ranks its pools.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from navscore_ros.core.scene import CandidatePool, Scene


class PlannerCheckpointError(ValueError):
    """A planner checkpoint is missing, corrupt, or does not fit the requested profile (names the file)."""


class PlannerInputError(ValueError):
    """A scene (or a batch of scenes) cannot be planned on; the message names the scene token."""


@runtime_checkable
class FrozenPlanner(Protocol):
    """What the rest of navscore_ros needs from a planner.

    name: the planner's name, stored in every pool it emits (``CandidatePool.planner``).
    num_proposals: N, the pool size.
    context_dim: D, the width of the context tokens.
    """

    name: str
    num_proposals: int
    context_dim: int

    def propose(self, scene: Scene) -> CandidatePool:
        """One scene -> its pool (deterministic given the scene)."""
        ...

    def propose_batch(self, scenes: Sequence[Scene]) -> list[CandidatePool]:
        """Many scenes at once (the fast path); element i equals ``propose(scenes[i])`` up to float rounding."""
        ...
