"""NAVSIM v2.2 EPDMS (and v1 PDMS), batched over candidates x steps x agents.

The metric scores *simulated ego states* ``(N, 41, 11)`` (NAVSIM ``StateIndex`` columns, ego frame at t0)
against one scene's tables (:class:`SceneMaps`), following ``spec/epdms_navsim.md`` §3-5 and the quirks
of §9. Every deliberate deviation is a named option of :class:`EPDMSConfig` (``docs/METRIC.md``).
``navscore_ros.core.labeling.label`` is the public entry point (simulate + score through a
``SceneContext``); this package is the scoring half, usable with states simulated elsewhere.

Rooms, in the order a score is computed:

- ``config``: sub-score names, :class:`EPDMSConfig`;
- ``maps``: :class:`SceneMaps`, the per-scene tables (polygon sets, :class:`DrivableArea`, centerline,
  red lights, track boxes, history), built once per scene by :func:`build_scene_maps`;
- ``areas``: the per-step ego areas of a batch of proposals (footprints vs the map);
- ``contacts``: NC and TTC from one box-contact pass;
- ``map_rules``: DAC, DDC, TLC, LK;
- ``progress``: raw progress and EP normalisation;
- ``comfort``: HC, v1's C, EC;
- ``score``: :func:`proposal_metrics`, the human filter, EPDMS / PDMS, :class:`Labels`.

Geometry (boxes, separating axes, polygon sets, polylines) comes from ``navscore_ros.core.geometry``.
``docs/METRIC.md`` (implementation notes) lists each fast-path shortcut and why it is exact.
``score``, ``proposal_metrics``, ``pdm_closed_scores`` and the room functions take ``backend=``:
``"numba"`` (default, the kernels of ``core.kernels``) or ``"numpy"`` (the baseline), the same bits
(``core.backend``; "Two backends, one set of bits" in ``docs/METRIC.md``).
"""

from navscore_ros.core.metric.comfort import (
    comfortable,
    extended_comfort,
    extended_comfort_pairs,
    history_comfort,
    history_states,
)
from navscore_ros.core.metric.config import DEFAULT_CONFIG, HUMAN_FILTERED, SUBSCORES, EPDMSConfig
from navscore_ros.core.metric.maps import DrivableArea, SceneMaps, build_scene_maps, drivable_area
from navscore_ros.core.metric.progress import batch_ego_progress, ego_progress
from navscore_ros.core.metric.score import (
    Labels,
    ProposalMetrics,
    check_states,
    epdms_score,
    pdm_closed_scores,
    pdm_score,
    proposal_metrics,
    score,
)

__all__ = [
    "DEFAULT_CONFIG", "HUMAN_FILTERED", "SUBSCORES", "EPDMSConfig", "DrivableArea", "SceneMaps", "build_scene_maps",
    "drivable_area", "Labels", "ProposalMetrics", "check_states", "epdms_score", "pdm_closed_scores", "pdm_score",
    "proposal_metrics", "score", "batch_ego_progress", "ego_progress", "comfortable", "extended_comfort",
    "extended_comfort_pairs", "history_comfort", "history_states",
]
