"""Aggregation: the per-proposal sub-metrics of a batch, the human filter, EPDMS / PDMS and :class:`Labels`.

- :func:`proposal_metrics` computes every sub-metric that does not depend on other proposals (NC, DAC,
  DDC, TLC, TTC, LK, raw progress). Proposals in one call never interact, so any set of them can be
  stacked, and a proposal that is the same for every pool of a scene (the reference, the human) can be
  scored once per scene and reused (``SceneContext`` does).
- :func:`score` assembles the :class:`Labels` of candidates from their metrics and those of the
  reference (EP normaliser) and the human (human filter): EP, HC, EC, the filter, EPDMS and v1 PDMS.
- :func:`epdms_score`, :func:`pdm_score`: NAVSIM's aggregation formulas; :func:`pdm_closed_scores`: the
  batch-wide score PDM-Closed maximises.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass

import numpy as np

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend
from navscore_ros.core.metric.areas import ego_areas
from navscore_ros.core.metric.comfort import comfortable, extended_comfort, history_comfort
from navscore_ros.core.metric.config import (
    HUMAN_FILTERED,
    MULTIPLIERS,
    SUBSCORES,
    WEIGHTED,
    WEIGHTS_WITH_EC,
    WEIGHTS_WITHOUT_EC,
    EPDMSConfig,
)
from navscore_ros.core.metric.contacts import box_contacts, first_contacts, no_collision, time_to_collision
from navscore_ros.core.metric.map_rules import drivable_area_compliance, driving_direction, lane_keeping, traffic_lights
from navscore_ros.core.metric.maps import SceneMaps
from navscore_ros.core.metric.progress import batch_ego_progress, ego_progress, raw_progress
from navscore_ros.core.scene import MAX_ACCEL, MAX_COORD, MAX_HEADING, MAX_SPEED, SIM_STEPS, SceneValidationError
from navscore_ros.core.sim import MAX_STEERING_ANGLE, N_STATE, STATE_COLUMNS

#: Physical bounds of a simulated state's columns (``sim.STATE_COLUMNS`` order: |value| <= bound): positions
#: and heading as for poses (core/scene.py), velocity and acceleration components as for the ego, the
#: simulator's steering clip, and rates no car reaches (steering 100 rad/s, yaw 100 rad/s, yaw acceleration
#: 1e4 rad/s^2). Every state given from outside (previous_states of EC, reference and human states) is checked.
#: The shipped bags' simulated states stay far inside them (docs/METRIC.md, "Bounds of a simulated state").
STATE_BOUNDS = (MAX_COORD, MAX_COORD, MAX_HEADING, MAX_SPEED, MAX_SPEED, MAX_ACCEL, MAX_ACCEL,
                MAX_STEERING_ANGLE + 1e-9, 100.0, 100.0, 1e4)


@dataclass(frozen=True)
class ProposalMetrics:
    """Per-proposal results (arrays (B,)) that do not depend on other proposals."""

    NC: np.ndarray
    DAC: np.ndarray
    DDC: np.ndarray
    TLC: np.ndarray
    TTC: np.ndarray
    LK: np.ndarray
    progress: np.ndarray  # raw progress along the centerline [m], >= 0

    @property
    def multiplier(self) -> np.ndarray:
        return self.NC * self.DAC * self.DDC * self.TLC


def proposal_metrics(maps: SceneMaps, states: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> ProposalMetrics:
    """NC, DAC, DDC, TLC, TTC, LK and raw progress of every proposal in ``states`` (B, 41, 11).

    backend: "numba" (the kernels: ego areas, first contacts, LK grid, EP projection) or "numpy" (the
    baseline: every contact listed, batched numpy); the same bits (``core.backend``)."""
    ego = ego_areas(maps, states, backend)
    contacts = first_contacts(maps, ego) if check_backend(backend) == "numba" else box_contacts(maps, ego)
    return ProposalMetrics(
        NC=no_collision(maps, ego, contacts),
        DAC=drivable_area_compliance(ego),
        DDC=driving_direction(maps, ego),
        TLC=traffic_lights(maps, ego, backend),
        TTC=time_to_collision(maps, ego, contacts),
        LK=lane_keeping(maps, ego, backend),
        progress=raw_progress(maps, ego, backend),
    )


def epdms_parts(cols):
    """(product of the multipliers, weighted sum of the terms without EC) of EPDMS, in the metric's order of
    operations (numpy arrays or torch tensors alike)."""
    mult = functools.reduce(operator.mul, (cols[k] for k in MULTIPLIERS))
    base = sum(w * cols[k] for k, w in WEIGHTED.items() if k != "EC")  # 0 + x is x (a zero's sign aside)
    return mult, base


def epdms_score(cols: dict[str, np.ndarray]) -> np.ndarray:
    """NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC+2EC)/16, or /14 where EC is NaN (``config.WEIGHTED``)."""
    mult, base = epdms_parts(cols)
    ec = cols["EC"]
    with np.errstate(invalid="ignore"):  # the /16 branch is NaN where EC is NaN, and not selected there
        return mult * np.where(np.isnan(ec), base / WEIGHTS_WITHOUT_EC,
                               (base + WEIGHTED["EC"] * ec) / WEIGHTS_WITH_EC)


def pdm_score(cols: dict[str, np.ndarray]) -> np.ndarray:
    """The scorer's internal column NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC)/14 (EC excluded)."""
    mult, base = epdms_parts(cols)
    return mult * base / WEIGHTS_WITHOUT_EC


def pdm_closed_scores(maps: SceneMaps, states: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """NAVSIM's internal ``pdm_score`` of a batch (B, 41, 11) scored *together*: batch-wide EP, no
    history (HC = 1), no human filter. This is what PDM-Closed maximises to pick its proposal."""
    states = check_states(maps.token, states, "states")
    m = proposal_metrics(maps, states, backend)
    cols = {"NC": m.NC, "DAC": m.DAC, "DDC": m.DDC, "TLC": m.TLC, "TTC": m.TTC, "LK": m.LK,
            "HC": np.ones(len(states)), "EP": batch_ego_progress(m.progress, m.multiplier, maps.config)}
    return pdm_score(cols)


@dataclass(frozen=True)
class Labels:
    """EPDMS labels of a candidate pool (arrays (N,); NaN where undefined).

    NC..EC: the nine sub-scores after the human filter (EC is never filtered; NaN without a previous
    frame). epdms: NAVSIM v2.2's final score (post- or pre-#151 per the config). pdms: v1 PDMS
    NC*DAC*(5TTC+5EP_v1+2C)/12 from the unfiltered NC, DAC, TTC, v1 EP and v1 comfort C on the 41
    states. pdm_score: the scorer's internal column (unfiltered, EC excluded). unfiltered: the nine
    sub-scores and "EPDMS" with the human filter off. filtered_by_human: (N, 8) which of
    HUMAN_FILTERED the filter changed. human: the human trajectory's own scores (or None).
    states: (N, 41, 11) the simulated states that were scored. metric_version: see EPDMSConfig.
    """

    NC: np.ndarray
    DAC: np.ndarray
    DDC: np.ndarray
    TLC: np.ndarray
    EP: np.ndarray
    TTC: np.ndarray
    LK: np.ndarray
    HC: np.ndarray
    EC: np.ndarray
    epdms: np.ndarray
    pdms: np.ndarray
    pdm_score: np.ndarray
    states: np.ndarray
    unfiltered: dict[str, np.ndarray]
    filtered_by_human: np.ndarray
    human: dict[str, float] | None
    metric_version: str

    def __len__(self) -> int:
        return len(self.epdms)

    def subscores(self) -> np.ndarray:
        """(N, 9) sub-scores in SUBSCORES order."""
        return np.stack([getattr(self, k) for k in SUBSCORES], axis=1)


def check_states(token: str, states, name: str, n: int | None = None, physical: bool = True) -> np.ndarray:
    """Simulated states as float64 (B, 41, 11) ((41, 11) is one proposal), finite; ``n``: B must be 1 or n.
    physical: every column within :data:`STATE_BOUNDS` (off only for the states this process simulated
    itself from validated trajectories; everything given from outside is checked)."""
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (SIM_STEPS, N_STATE) or (n is not None and len(arr) not in (1, n)):
        want = f"({n if n is not None else 'N'}, {SIM_STEPS}, {N_STATE})"
        raise SceneValidationError(token, name, f"shape {arr.shape}, expected {want}")
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    if not finite.all():
        raise SceneValidationError(token, f"{name}[{int(np.argmin(finite))}]", "non-finite simulated state")
    beyond = np.abs(arr) > np.asarray(STATE_BOUNDS) if physical else np.zeros(0, bool)
    if beyond.any():
        b, t, c = (int(i) for i in np.argwhere(beyond)[0])
        raise SceneValidationError(token, f"{name}[{b}]", f"{STATE_COLUMNS[c]} {arr[b, t, c]:.3g} at step {t} is beyond "
                                                          f"the physical bound {STATE_BOUNDS[c]:g}")
    return arr


def _human_scores(h: ProposalMetrics, config: EPDMSConfig) -> dict[str, float]:
    """The human trajectory's own scores, EP normalised against itself alone (as NAVSIM scores it)."""
    mask = h.multiplier if config.ep_variant == "v2" else h.NC * h.DAC
    human = {"NC": h.NC[0], "DAC": h.DAC[0], "DDC": h.DDC[0], "TLC": h.TLC[0],
             "EP": float(ego_progress(h.progress, mask, None, config)[0]), "TTC": h.TTC[0], "LK": h.LK[0], "HC": 1.0}
    human = {k: float(v) for k, v in human.items()}
    human["pdm_score"] = float(pdm_score({k: np.array([v]) for k, v in human.items()})[0])
    return human


def score(maps: SceneMaps, states: np.ndarray, *, reference: ProposalMetrics | None,
          human: ProposalMetrics | None = None, previous_states: np.ndarray | None = None,
          backend: Backend = DEFAULT_BACKEND) -> Labels:
    """Labels of candidates' simulated states (N, 41, 11) with NAVSIM v2.2 semantics (``maps.config``).

    reference: the reference's metrics (EP normaliser), or None to normalise each candidate against
        itself alone. human: the human trajectory's metrics for the human filter (None: no filter; also
        when the config switches the filter off). previous_states: the previous frame's simulated states,
        (N, 41, 11) paired by index or (41, 11) for all; None -> EC NaN and the /14 form.
    backend: "numba" (kernels) or "numpy" (the baseline) for the metrics and comfort; the same bits.
    """
    config = maps.config
    token = maps.token
    states = check_states(token, states, "states", physical=False)  # the caller's: labeling or score_states
    n = len(states)
    if n == 0:
        raise SceneValidationError(token, "states", "empty pool")
    m = proposal_metrics(maps, states, backend)
    ref_masked_v2 = ref_masked_v1 = None
    if reference is not None:
        ref_masked_v2 = float((reference.progress * reference.multiplier)[0])
        ref_masked_v1 = float((reference.progress * reference.NC * reference.DAC)[0])
    mask = m.multiplier if config.ep_variant == "v2" else m.NC * m.DAC
    ref_masked = ref_masked_v2 if config.ep_variant == "v2" else ref_masked_v1
    ep = ego_progress(m.progress, mask, ref_masked, config)

    if previous_states is not None:
        ec = extended_comfort(states, check_states(token, previous_states, "previous", n), config, backend)
    else:
        ec = np.full(n, np.nan)
    raw = {"NC": m.NC, "DAC": m.DAC, "DDC": m.DDC, "TLC": m.TLC, "EP": ep, "TTC": m.TTC, "LK": m.LK,
           "HC": history_comfort(maps.history, states, backend), "EC": ec}

    human_scores = None
    filtered = {k: v.copy() for k, v in raw.items()}
    changed = np.zeros((n, len(HUMAN_FILTERED)), bool)
    if human is not None and config.human_filter:
        human_scores = _human_scores(human, config)
        for j, k in enumerate(HUMAN_FILTERED):
            if human_scores[k] == 0.0:
                changed[:, j] = filtered[k] != 1.0
                filtered[k] = np.ones(n)

    unfiltered_epdms = epdms_score(raw)
    final = epdms_score(filtered) if config.filter_recomputes_score else unfiltered_epdms

    # v1 PDMS on the same simulation: NC*DAC*(5TTC + 5EP_v1 + 2C)/12 (no human filter in v1)
    v1 = EPDMSConfig(ep_variant="v1", progress_threshold=config.progress_threshold)
    ep_v1 = ego_progress(m.progress, m.NC * m.DAC, ref_masked_v1, v1)
    c_v1 = comfortable(states, center_shift=False, backend=backend).astype(float)
    pdms = m.NC * m.DAC * (5 * m.TTC + 5 * ep_v1 + 2 * c_v1) / 12.0

    unfiltered = dict(raw)
    unfiltered["EPDMS"] = unfiltered_epdms
    return Labels(**filtered, epdms=final, pdms=pdms, pdm_score=pdm_score(raw), states=states,
                  unfiltered=unfiltered, filtered_by_human=changed, human=human_scores,
                  metric_version=config.metric_version)
