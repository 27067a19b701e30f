"""LoggedPoolPlanner: a frozen planner that replays recorded pools, the way to attach a real planner.

A real planner (DiffusionDrive, MeanFuser, ...) runs where its sensors and weights are (NAVSIM); its
pools, its own scores and its scene-context tokens are dumped per scene token, and this planner serves
them back by token. Two sources (see docs/PLANNERS.md for the exact formats):

- a rosbag2 bag with ``/navscore/candidates`` (navscore_msgs/CandidatePool) messages, read with
  ``navscore_ros.core.data.bags.read_pools`` (:meth:`LoggedPoolPlanner.from_bag`);
- a NumPy ``.npz`` dump with arrays ``scene_tokens`` (S,), ``trajectories`` (S, N, 8, 3),
  ``planner_scores`` (S, N), ``context`` (S, T, D) and optionally ``planner`` (a 0-d string) and
  ``scene_sha256`` (S,) (each scene's ``core.scene.scene_sha256``; absent or '' = unknown, filled in from
  the scene it is served for) (:meth:`LoggedPoolPlanner.from_npz`), the easiest thing to write from
  NAVSIM's agent code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from navscore_ros.core.data.bags import read_pools
from navscore_ros.core.planners.base import PlannerCheckpointError, PlannerInputError
from navscore_ros.core.scene import CandidatePool, Scene, SceneValidationError, check_pool_matches, scene_sha256

NPZ_KEYS = ("scene_tokens", "trajectories", "planner_scores", "context")


class LoggedPoolPlanner:
    """Serves recorded pools by scene token.

    pools: the recorded pools; when they come from several planners, ``planner`` selects one.
    source: where they came from (named in errors).
    """

    def __init__(self, pools: Iterable[CandidatePool], planner: str | None = None, source: str = "<memory>"):
        self.source = source
        by_planner: dict[str, dict[str, CandidatePool]] = {}
        for pool in pools:
            table = by_planner.setdefault(pool.planner, {})
            if pool.scene_token in table:
                raise PlannerInputError(f"{source}: two pools of planner {pool.planner!r} for scene {pool.scene_token!r}")
            table[pool.scene_token] = pool
        if planner is None:
            if len(by_planner) > 1:
                raise PlannerInputError(f"{source}: pools of several planners {sorted(by_planner)}; choose one")
            if not by_planner:
                raise PlannerInputError(f"{source}: no pools recorded")
            planner = next(iter(by_planner))
        if planner not in by_planner:
            raise PlannerInputError(f"{source}: no pools of planner {planner!r} (found {sorted(by_planner)})")
        self.name = planner
        self.pools = by_planner[planner]
        first = next(iter(self.pools.values()))
        self.num_proposals = max(len(p) for p in self.pools.values())
        self.context_dim = int(first.context.shape[1])
        wrong = [t for t, p in self.pools.items() if p.context.shape[1] != self.context_dim]
        if wrong:
            raise PlannerInputError(f"{source}: scene {wrong[0]!r} has context width "
                                    f"{self.pools[wrong[0]].context.shape[1]}, others {self.context_dim}")

    def __len__(self) -> int:
        return len(self.pools)

    def __contains__(self, token: str) -> bool:
        return token in self.pools

    def propose(self, scene: Scene | str) -> CandidatePool:
        """The recorded pool of ``scene`` (a Scene or its token). For a Scene the pool's checksum of its
        scene, when recorded, must be the scene's (``check_pool_matches``: a pool recorded on other
        content of the same token is a PlannerInputError); an unknown one ('') is filled in with it, so
        what a planner node publishes always carries the checksum of the scene it got."""
        token = scene if isinstance(scene, str) else scene.token
        try:
            pool = self.pools[token]
        except KeyError:
            raise PlannerInputError(f"{self.source}: no recorded pool of planner {self.name!r} "
                                    f"for scene {token!r}") from None
        if isinstance(scene, str):
            return pool
        try:
            check_pool_matches(scene, pool)
        except SceneValidationError as exc:
            raise PlannerInputError(f"{self.source}: {exc}") from None
        return pool if pool.scene_sha256 else dataclasses.replace(pool, scene_sha256=scene_sha256(scene))

    def propose_batch(self, scenes: Sequence[Scene | str]) -> list[CandidatePool]:
        return [self.propose(s) for s in scenes]

    @classmethod
    def from_bag(cls, bag_dir: str | Path, planner: str | None = None) -> LoggedPoolPlanner:
        return cls(read_pools(bag_dir), planner, source=str(bag_dir))

    @classmethod
    def from_npz(cls, path: str | Path, planner: str | None = None) -> LoggedPoolPlanner:
        return cls(read_npz_pools(path, planner), None, source=str(path))


def read_npz_pools(path: str | Path, planner: str | None = None) -> list[CandidatePool]:
    """Pools from a NumPy dump (format in the module docstring); errors name the file, key and scene."""
    path = Path(path)
    if not path.is_file():
        raise PlannerCheckpointError(f"pool dump {str(path)!r} not found")
    try:
        data = np.load(path, allow_pickle=False)
        arrays = {k: data[k] for k in data.files}
    except Exception as exc:  # zip / format errors of a corrupt file
        raise PlannerCheckpointError(f"pool dump {str(path)!r} cannot be read: {type(exc).__name__}: {exc}") from None
    missing = [k for k in NPZ_KEYS if k not in arrays]
    if missing:
        raise PlannerInputError(f"pool dump {str(path)!r}: missing arrays {missing} (needs {list(NPZ_KEYS)})")
    tokens = [str(t) for t in arrays["scene_tokens"].tolist()]
    trajs, scores, context = arrays["trajectories"], arrays["planner_scores"], arrays["context"]
    s = len(tokens)
    for key, arr, nd in (("trajectories", trajs, 4), ("planner_scores", scores, 2), ("context", context, 3)):
        if arr.ndim != nd or arr.shape[0] != s:
            raise PlannerInputError(f"pool dump {str(path)!r}: {key} has shape {arr.shape}, expected {nd} axes "
                                    f"with {s} scenes first")
    name = planner or (str(arrays["planner"]) if "planner" in arrays else path.stem)
    shas = [str(x) for x in arrays["scene_sha256"].tolist()] if "scene_sha256" in arrays else [""] * s
    if len(shas) != s:
        raise PlannerInputError(f"pool dump {str(path)!r}: scene_sha256 has {len(shas)} entries for {s} scenes")
    pools = []
    for i, token in enumerate(tokens):
        try:
            pools.append(CandidatePool(token, name, trajs[i], scores[i], context[i], shas[i]))
        except SceneValidationError as exc:
            raise PlannerInputError(f"pool dump {str(path)!r}: {exc}") from None
    return pools


def write_npz_pools(path: str | Path, pools: Sequence[CandidatePool]) -> None:
    """Write pools of one planner (equal N, T, D) in the dump format :func:`read_npz_pools` reads."""
    if not pools:
        raise ValueError("write_npz_pools: no pools")
    np.savez_compressed(
        path,
        scene_tokens=np.array([p.scene_token for p in pools]),
        trajectories=np.stack([p.trajectories for p in pools]),
        planner_scores=np.stack([p.planner_scores for p in pools]),
        context=np.stack([p.context for p in pools]).astype(np.float32),
        planner=np.array(pools[0].planner),
        scene_sha256=np.array([p.scene_sha256 for p in pools]),
    )
