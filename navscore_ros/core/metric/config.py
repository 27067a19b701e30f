"""The metric's names and options: sub-score names, nuPlan's angle thresholds, :class:`EPDMSConfig`.

Every deliberate deviation from NAVSIM v2.2 is a named option of :class:`EPDMSConfig`, documented here
and in ``docs/METRIC.md``; a non-default option shows in :attr:`EPDMSConfig.metric_version`. The
simulated state layout (NAVSIM's ``StateIndex`` columns) is owned by ``core.sim``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core.scene import SIM_STEPS

SUBSCORES = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")  # NAVSIM's order
HUMAN_FILTERED = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC")  # EC is never filtered
#: EPDMS = prod(MULTIPLIERS) * sum(w_k * k over WEIGHTED) / sum(w_k); where EC is undefined (NaN: no previous
#: frame) its term and weight drop out (/14 instead of /16). The one copy of the formula's constants
#: (metric.score.epdms_score, its torch twin scorer.compose.compose_epdms); the oracle keeps its own, on purpose.
MULTIPLIERS = ("NC", "DAC", "DDC", "TLC")
WEIGHTED = {"EP": 5.0, "TTC": 5.0, "LK": 2.0, "HC": 2.0, "EC": 2.0}
WEIGHTS_WITHOUT_EC = sum(w for k, w in WEIGHTED.items() if k != "EC")  # 14
WEIGHTS_WITH_EC = sum(WEIGHTED.values())  # 16

AHEAD = np.deg2rad(30.0)  # nuPlan: a track within 30 deg of the heading is ahead
BEHIND = np.deg2rad(150.0)  # ... beyond 150 deg it is behind


@dataclass(frozen=True)
class EPDMSConfig:
    """Scoring options. The defaults reproduce NAVSIM v2.2 (post-#151) one-stage scoring.

    Every field that differs from its default is a deliberate deviation and shows in
    :attr:`metric_version`, so numbers from different settings are never compared by accident.

    human_filter: apply NAVSIM's human filter (spec §5.2) when the scene has a human trajectory.
    filter_recomputes_score: True = post-#151 (v2.2): EPDMS is recomputed from the filtered columns.
        False = pre-fix: the displayed columns are filtered but EPDMS uses the unfiltered ones.
    ep_variant: "v2" (raw progress over the masked best of {reference, candidate}) or "v1"
        (masked numerator with NC*DAC; spec §4 EP).
    remove_initial_overlap: v2 log replay drops every track whose box intersects the ego box at t0.
        False = v1 behaviour (those tracks count).
    ttc_last_step: last evaluated TTC step (v2: 31, so that t + 9 <= 40).
    ec_frame_interval: seconds between the previous frame and this one (EC overlap offset).
    """

    human_filter: bool = True
    filter_recomputes_score: bool = True
    ep_variant: str = "v2"
    remove_initial_overlap: bool = True
    ttc_last_step: int = 31
    ec_frame_interval: float = 0.5
    # constants of NAVSIM's PDMScorerConfig (spec §10); not meant to be changed
    stopped_speed: float = 5e-2
    ttc_stopped_speed: float = 5e-3
    ttc_offsets: tuple[int, ...] = (0, 3, 6, 9)
    ddc_horizon_steps: int = 10
    ddc_compliance: float = 2.0
    ddc_violation: float = 6.0
    progress_threshold: float = 5.0
    lk_max_deviation: float = 0.5
    lk_steps: int = 20

    def __post_init__(self):
        if self.ep_variant not in ("v1", "v2"):
            raise ValueError(f"EPDMSConfig.ep_variant must be 'v1' or 'v2', got {self.ep_variant!r}")
        if not 0.0 < self.ec_frame_interval < 0.55:
            raise ValueError(f"EPDMSConfig.ec_frame_interval must be in (0, 0.55) s, got {self.ec_frame_interval}")
        if not self.ttc_offsets or min(self.ttc_offsets) < 0:
            raise ValueError(f"EPDMSConfig.ttc_offsets must be non-negative steps, got {self.ttc_offsets}")
        if not 0 <= self.ttc_last_step <= SIM_STEPS - 1 - max(self.ttc_offsets):
            raise ValueError(f"EPDMSConfig.ttc_last_step {self.ttc_last_step} leaves the 41-step observation")

    @property
    def metric_version(self) -> str:
        """E.g. ``epdms-navsim-v2.2-postfix``; non-default options are appended (``+ep-v1``)."""
        version = "epdms-navsim-v2.2-" + ("postfix" if self.filter_recomputes_score else "prefix")
        if not self.human_filter:
            version += "+no-human-filter"
        if self.ep_variant != "v2":
            version += "+ep-" + self.ep_variant
        if not self.remove_initial_overlap:
            version += "+keep-t0-overlap"
        if self.ttc_last_step != 31:
            version += f"+ttc-steps-0-{self.ttc_last_step}"
        return version

    @property
    def contact_offsets(self) -> tuple[int, ...]:
        """Offsets [steps] of the contact pass: TTC's, in TTC's loop order, then 0 for NC if TTC lacks it."""
        offs = tuple(int(o) for o in self.ttc_offsets)
        return offs if 0 in offs else offs + (0,)


DEFAULT_CONFIG = EPDMSConfig()
