"""Frozen planners: the FrozenPlanner protocol, the two built-in learned planners and the logged-pool planner.

- ``dd20``: DiffusionDrive-shaped, 20 proposals, 256-wide context tokens (:mod:`.dd20`);
- ``mf8``: MeanFuser-shaped, 8 proposals, 128-wide context tokens (:mod:`.mf8`);
- :class:`LoggedPoolPlanner`: replays pools (+ context tokens) recorded in bags, e.g. a real planner's dump.

torch is imported only by the learned planners' modules; ``from navscore_ros.core.planners import ...``
of the protocol or the logged planner stays light.
"""

from navscore_ros.core.planners.base import FrozenPlanner, PlannerCheckpointError, PlannerInputError
from navscore_ros.core.planners.logged import LoggedPoolPlanner


def load_planner(path=None, profile=None, device="cpu", name=None, engine=None):
    """Load a built-in planner checkpoint (see :func:`navscore_ros.core.planners.learned.load_planner`)."""
    from navscore_ros.core.planners.learned import load_planner as _load  # deferred: learned imports torch

    return _load(path, profile, device, name, engine)


__all__ = ["FrozenPlanner", "PlannerCheckpointError", "PlannerInputError", "LoggedPoolPlanner", "load_planner"]
