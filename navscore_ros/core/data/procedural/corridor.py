"""The corridor: the reference curve of the ego's route, and Frenet (s, lat) <-> map-frame conversion.

Every road the ego drives along (and everything on it: lanes, junction lane connectors, traffic) is laid
out in Frenet coordinates of one reference curve: ``s`` = arc length along the curve [m], ``lat`` = signed
lateral offset, positive to the left [m]. The curve is the road's center divider: the ego's direction
lanes lie at ``lat < 0``, oncoming lanes at ``lat > 0``. It is built from pieces of constant curvature
(straights, arcs) joined by linear curvature ramps, sampled densely (0.25 m) and interpolated linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SAMPLE_M = 0.25
TRANSITION_M = 10.0  # curvature ramps in and out over this length


@dataclass(frozen=True)
class Corridor:
    """A densely sampled reference curve: s (K,), x, y, heading (unwrapped), curvature (K,)."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @staticmethod
    def from_pieces(origin: tuple[float, float, float], pieces: list[tuple[float, float]],
                    transition_m: float = TRANSITION_M) -> Corridor:
        """Integrate (length, curvature) pieces from ``origin`` = (x, y, heading).

        The piecewise-constant curvature is smoothed with a ``transition_m`` box kernel (so every curve
        starts and ends with a clothoid-like linear curvature ramp: no yaw-rate steps for drivers) and
        integrated on the 0.25 m grid. The kernel preserves each piece's total heading change.
        """
        lengths = np.array([p[0] for p in pieces], dtype=np.float64)
        kappas = np.array([p[1] for p in pieces], dtype=np.float64)
        total = float(lengths.sum())
        n = max(2, int(np.ceil(total / SAMPLE_M)) + 1)
        s = np.linspace(0.0, total, n)
        ds = s[1] - s[0]
        idx = np.clip(np.searchsorted(np.cumsum(lengths), s, side="right"), 0, len(pieces) - 1)
        kappa = kappas[idx]
        width = max(1, int(round(transition_m / ds)))
        if width > 1:
            pad = np.concatenate([np.full(width, kappa[0]), kappa, np.full(width, kappa[-1])])
            kappa = np.convolve(pad, np.ones(width) / width, mode="same")[width:-width]
        heading = origin[2] + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
        # exact per-step chord of a constant-curvature step: midpoint heading
        mid = 0.5 * (heading[1:] + heading[:-1])
        x = origin[0] + np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
        y = origin[1] + np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
        return Corridor(s, x, y, heading, kappa)

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.heading)

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.curvature)

    def to_global(self, s: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame (x, y) of Frenet points (broadcast shapes)."""
        s = np.asarray(s, dtype=np.float64)
        h = np.interp(s, self.s, self.heading)
        x = np.interp(s, self.s, self.x) - np.asarray(lat) * np.sin(h)
        y = np.interp(s, self.s, self.y) + np.asarray(lat) * np.cos(h)
        return x, y

    def band_ring(self, s0: float, s1: float, l_right, l_left, step_m: float = 5.0,
                  max_turn_rad: float = 0.06) -> np.ndarray:
        """Closed ring (N, 2) of the band s0..s1 between lateral offsets l_right(s) < l_left(s).

        ``l_right`` / ``l_left`` are floats or callables of an s array. Samples are spaced at most
        ``step_m`` apart and close enough that the heading turns by at most ``max_turn_rad`` between them.
        """
        return self.band_ring_at(self.sample_s(s0, s1, step_m, max_turn_rad), l_right, l_left)

    def band_ring_at(self, s: np.ndarray, l_right, l_left) -> np.ndarray:
        """Like :meth:`band_ring` on given arc-length samples (shared samples make bands tile exactly)."""
        lr = l_right(s) if callable(l_right) else np.full(len(s), float(l_right))
        ll = l_left(s) if callable(l_left) else np.full(len(s), float(l_left))
        xr, yr = self.to_global(s, lr)
        xl, yl = self.to_global(s[::-1], ll[::-1])
        return np.stack([np.concatenate([xr, xl]), np.concatenate([yr, yl])], axis=1)

    def sample_s(self, s0: float, s1: float, step_m: float, max_turn_rad: float = 0.06) -> np.ndarray:
        """Arc-length samples from s0 to s1 (both included), denser where the curve bends."""
        lo, hi = np.searchsorted(self.s, [s0, s1])
        kmax = float(np.abs(self.curvature[max(0, lo - 1):hi + 1]).max())
        step = min(step_m, max_turn_rad / kmax) if kmax > 1e-9 else step_m
        n = max(2, int(np.ceil((s1 - s0) / step)) + 1)
        return np.linspace(s0, s1, n)
