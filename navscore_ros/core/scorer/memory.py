"""What the scorer deployed in the previous frame: the memory behind an exact EC.

NAVSIM scores EC of a frame against the trajectory the policy deployed in the frame 0.5 s earlier of the
same log (its predecessor: at most 0.55 s before). :class:`SelectionMemory` keeps the simulated states of
the last deployed trajectory and hands them out only for that frame's successor:

- ``first``: nothing deployed yet;
- ``log change``: the last pick was in another log (the slot is dropped);
- ``gap``: the scene's previous token is not the last pick's scene (a frame was skipped or lost);
- ``time jump``: the scenes are not 0 < dt <= 0.55 s apart (a replay restarted, a clock jumped).

One slot: the scorer deploys one log at a time, in time order. ``scorer_node`` counts the outcomes;
``evaluate.deploy`` applies the same rule (:func:`predecessor`) to the dataset's scenes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core.scene import Scene

#: NAVSIM's predecessor rule: the previous frame is at most this long before (0.5 s frames + slack).
MAX_PREDECESSOR_US = 550_000
USED = "used"
RESETS = ("first", "log change", "gap", "time jump")


@dataclass(frozen=True)
class Deployed:
    """One deployed pick: its scene's log, token and t0, the index and the simulated states (41, 11)."""

    log_name: str
    token: str
    timestamp_us: int
    index: int
    states: np.ndarray


def predecessor(last_log: str, last_token: str, last_timestamp_us: int, scene: Scene) -> str:
    """``"used"`` when the pick made in (last_log, last_token, last_timestamp_us) is ``scene``'s
    predecessor, else the reason it is not (one of :data:`RESETS` but "first")."""
    if last_log != scene.log_name:
        return "log change"
    if not scene.previous_token or scene.previous_token != last_token:
        return "gap"
    if not 0 < scene.timestamp_us - last_timestamp_us <= MAX_PREDECESSOR_US:
        return "time jump"
    return USED


class SelectionMemory:
    """The last deployed pick, handed out for its successor frame only (see the module doc)."""

    def __init__(self) -> None:
        self.last: Deployed | None = None
        self.outcome = ""  # of the last previous_for: "used" or one of RESETS

    def previous_for(self, scene: Scene) -> tuple[Deployed | None, str]:
        """(the previous deployed pick or None, "used" or why not); a pick of another log is dropped."""
        if self.last is None:
            self.outcome = "first"
            return None, self.outcome
        self.outcome = predecessor(self.last.log_name, self.last.token, self.last.timestamp_us, scene)
        if self.outcome == "log change":
            self.last = None
        return (self.last, self.outcome) if self.outcome == USED else (None, self.outcome)

    def remember(self, scene: Scene, index: int, states: np.ndarray) -> None:
        """Keep the pick ``index`` deployed in ``scene`` with its simulated states (41, 11)."""
        self.last = Deployed(scene.log_name, scene.token, int(scene.timestamp_us), int(index),
                             np.array(states, np.float64))

    def clear(self) -> None:
        self.last = None
