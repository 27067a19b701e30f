"""The corridor: the reference curve of the ego's route, and Frenet (s, l) <-> map-frame conversion.

Every road the ego drives along (and everything on it: lanes, junction lane connectors, traffic) is laid
out in Frenet coordinates of one reference curve: ``s`` = arc length along the curve [m], ``l`` = signed
lateral offset, positive to the left [m]. The curve is the road's center divider: the ego's direction
lanes lie at ``l < 0``, oncoming lanes at ``l > 0``. It is built from pieces of constant curvature
(straights, arcs), sampled densely (0.25 m) and interpolated linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SAMPLE_M = 0.25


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
    def from_pieces(origin: tuple[float, float, float], pieces: list[tuple[float, float]]) -> Corridor:
        """Integrate (length, curvature) pieces from ``origin`` = (x, y, heading), exactly per piece."""
        s_parts, x_parts, y_parts, h_parts, k_parts = [], [], [], [], []
        x0, y0, h0 = origin
        s0 = 0.0
        for i, (length, kappa) in enumerate(pieces):
            n = max(2, int(np.ceil(length / SAMPLE_M)) + 1)
            u = np.linspace(0.0, length, n)
            if i:
                u = u[1:]
            h = h0 + kappa * u
            if abs(kappa) < 1e-9:
                x = x0 + u * np.cos(h0)
                y = y0 + u * np.sin(h0)
            else:
                x = x0 + (np.sin(h) - np.sin(h0)) / kappa
                y = y0 - (np.cos(h) - np.cos(h0)) / kappa
            s_parts.append(s0 + u)
            x_parts.append(x)
            y_parts.append(y)
            h_parts.append(h)
            k_parts.append(np.full(len(u), kappa))
            x0, y0, h0, s0 = float(x[-1]), float(y[-1]), float(h[-1]), s0 + length
        return Corridor(*(np.concatenate(p) for p in (s_parts, x_parts, y_parts, h_parts, k_parts)))

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.heading)

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1)
        return self.curvature[idx]

    def to_global(self, s: np.ndarray, l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame (x, y) of Frenet points (broadcast shapes)."""
        s = np.asarray(s, dtype=np.float64)
        h = np.interp(s, self.s, self.heading)
        x = np.interp(s, self.s, self.x) - np.asarray(l) * np.sin(h)
        y = np.interp(s, self.s, self.y) + np.asarray(l) * np.cos(h)
        return x, y

    def band_ring(self, s0: float, s1: float, l_right, l_left, step_m: float = 5.0,
                  max_turn_rad: float = 0.06) -> np.ndarray:
        """Closed ring (N, 2) of the band s0..s1 between lateral offsets l_right(s) < l_left(s).

        ``l_right`` / ``l_left`` are floats or callables of an s array. Samples are spaced at most
        ``step_m`` apart and close enough that the heading turns by at most ``max_turn_rad`` between them.
        """
        s = self.sample_s(s0, s1, step_m, max_turn_rad)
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
