"""Which point of the SDC a ScenarioNet file's ego ``position`` is: the rear axle or the box centre.

ScenarioNet copies each source's ego pose unchanged, so the point depends on the source:

- **nuScenes**: the ``ego_pose`` translation, whose frame origin is the midpoint of the rear axle
  (LIDAR_TOP's calibrated x = +0.94 m puts the roof lidar mid-roof from a rear-axle origin);
- **Waymo**: the SDC is a track of the motion dataset, whose states are box centres;
- other sources: unknown here; decided from the data (below).

The data settles it: a point on the rear axle moves without side slip, while a point ``d`` metres ahead
of it has a body-frame lateral velocity of ``d x yaw rate``. :func:`slip_offset` regresses lateral
velocity on yaw rate (through the origin) over the turning, moving steps of a track (speed > 3 m/s,
|yaw rate| > 0.1 rad/s, central differences at 10 Hz). On the ten shared nuScenes files (pooled) the SDC
gives d = -0.07 m (213 steps; a rear-axle track) and their vehicles' box centres d = +1.01 m (1256 steps).

:func:`resolve_ego_reference` decides, in this order: the ``--ego-reference`` option when it is not
``auto``; a ``position_reference`` entry in the SDC track's ``metadata``; the dataset's documented default
(:data:`DATASET_EGO_REFERENCE`); the slip regression (rear axle when d is below half the rear-axle to
centre offset, else centre); the box centre (ScenarioNet's convention for object tracks) when the track
turns too little to measure. Every decision carries the d it measured, so an import can report it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REAR_AXLE = "rear_axle"
CENTER = "center"
AUTO = "auto"
EGO_REFERENCES = (AUTO, REAR_AXLE, CENTER)

#: Where each source's SDC position sits, as ScenarioNet's converters copy it (``metadata["dataset"]``).
DATASET_EGO_REFERENCE = {"nuscenes": REAR_AXLE, "waymo": CENTER}

MIN_SPEED = 3.0  # m/s
MIN_YAW_RATE = 0.1  # rad/s
MIN_SAMPLES = 20  # turning steps needed before the regression decides


@dataclass(frozen=True)
class EgoReference:
    """The decided reference point of a scenario's SDC positions, why, and the slip evidence."""

    point: str  # REAR_AXLE or CENTER
    because: str  # "option", "track metadata", "dataset nuscenes", "slip regression", "default"
    slip_d: float  # regressed distance of the logged point ahead of the rear axle [m] (NaN: too few samples)
    samples: int  # turning steps behind slip_d

    def describe(self) -> str:
        d = f"d = {self.slip_d:+.2f} m over {self.samples} turning steps" if np.isfinite(self.slip_d) else \
            f"d not measurable ({self.samples} turning steps)"
        return f"{self.point} ({self.because}; slip regression {d})"


def slip_samples(position: np.ndarray, heading: np.ndarray, valid: np.ndarray, dt: float = 0.1
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(yaw rate, body-frame lateral velocity) at the moving, turning steps of a track (speed > MIN_SPEED,
    |yaw rate| > MIN_YAW_RATE): central differences over 2 dt, steps with an invalid or non-finite
    neighbour left out. position (T, >=2) global metres, heading (T,) rad, valid (T,)."""
    p = np.asarray(position, np.float64)[:, :2]
    h = np.asarray(heading, np.float64).reshape(-1)
    ok = np.asarray(valid, bool).reshape(-1) & np.all(np.isfinite(p), axis=1) & np.isfinite(h)
    if len(h) < 3:
        return np.zeros(0), np.zeros(0)
    h = np.unwrap(np.where(ok, h, 0.0))
    vel = (p[2:] - p[:-2]) / (2 * dt)
    yaw_rate = (h[2:] - h[:-2]) / (2 * dt)
    mid = h[1:-1]
    lateral = -np.sin(mid) * vel[:, 0] + np.cos(mid) * vel[:, 1]
    use = ok[2:] & ok[1:-1] & ok[:-2] & (np.hypot(vel[:, 0], vel[:, 1]) > MIN_SPEED) & (np.abs(yaw_rate) > MIN_YAW_RATE)
    return yaw_rate[use], lateral[use]


def slip_offset(position: np.ndarray, heading: np.ndarray, valid: np.ndarray, dt: float = 0.1
                ) -> tuple[float, int]:
    """(d, samples): least-squares d in ``lateral velocity = d x yaw rate`` (through the origin) over
    :func:`slip_samples`; d is NaN when fewer than MIN_SAMPLES steps remain."""
    w, lat = slip_samples(position, heading, valid, dt)
    if len(w) < MIN_SAMPLES:
        return float("nan"), len(w)
    return float(w @ lat / (w @ w)), len(w)


def resolve_ego_reference(scenario: dict, option: str, rear_to_center: float) -> EgoReference:
    """The reference point of ``scenario``'s SDC positions (see the module docstring for the order)."""
    if option not in EGO_REFERENCES:
        raise ValueError(f"ego_reference must be one of {EGO_REFERENCES}, got {option!r}")
    meta = scenario.get("metadata", {})
    track = scenario.get("tracks", {}).get(meta.get("sdc_id"), {})
    st = track.get("state", {})
    try:
        d, n = slip_offset(st["position"], st["heading"], st["valid"])
    except (KeyError, TypeError, ValueError, IndexError):
        d, n = float("nan"), 0
    if option != AUTO:
        return EgoReference(option, "option", d, n)
    declared = (track.get("metadata") or {}).get("position_reference")
    if declared is not None:
        if declared not in (REAR_AXLE, CENTER):
            raise ValueError(f"position_reference must be {REAR_AXLE!r} or {CENTER!r}, got {declared!r}")
        return EgoReference(declared, "track metadata", d, n)
    dataset = str(meta.get("dataset", "")).lower()
    if dataset in DATASET_EGO_REFERENCE:
        return EgoReference(DATASET_EGO_REFERENCE[dataset], f"dataset {dataset}", d, n)
    if np.isfinite(d):
        return EgoReference(REAR_AXLE if d < 0.5 * rear_to_center else CENTER, "slip regression", d, n)
    return EgoReference(CENTER, "default", d, n)
