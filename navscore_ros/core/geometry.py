"""Planar geometry shared by every room of the numeric core: the one place for each primitive.

All functions are pure and batched over leading axes. Frames follow NAVSIM: rear-axle poses, x forward,
y left, heading counter-clockwise from +x. What lives here:

- SE(2): :func:`wrap_angle`, :func:`local_to_global`, :func:`global_to_local`, :func:`rotate_vectors`,
  :func:`relative_angle` (nuPlan's angle between a heading and a target).
- Oriented boxes: :func:`box_corners` (ring order FL, RL, RR, FR: the front edge is corner 0 -> 3),
  :func:`box_extent` (axis-aligned half sizes), the separating axis test :func:`boxes_intersect`,
  :func:`segment_intersects_box` and the centre-offset form :func:`boxes_apart` that the metric's contact
  pass evaluates on millions of (proposal, track, step) tuples. Touching counts as intersecting, as for
  shapely ``intersects`` on closed boxes.
- Polygons: :class:`PolygonSet`, shapely polygons with rectangle certificates, for strict
  point-in-polygon tests (a point on a boundary is outside, like shapely ``contains``) decided in numpy
  wherever the answer is certain and by shapely elsewhere.
- Polylines: :class:`Polyline` (projection of points: arc length, distance, segment, foot; shapely's
  ``line_locate_point`` up to rounding) and :class:`SegmentGrid` ("within r of the polyline", shapely
  ``dwithin`` semantics).

The hot tests (``PolygonSet.contains`` / ``contains_any``, ``SegmentGrid.squared_distance`` / ``within``,
``Polyline.locate``) take ``backend=``: ``"numba"`` (default) runs a loop kernel of ``core.kernels``,
``"numpy"`` the batched baseline; both return the same bits (``core.backend``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend, check_backend, kernels

# ---------------------------------------------------------------------------------------------------- SE(2)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi) (nuPlan's ``principal_value``)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def local_to_global(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Compose local poses (..., 3) with an origin pose (3,): the frame the poses are expressed in."""
    poses = np.asarray(poses, dtype=np.float64)
    x0, y0, h0 = (float(v) for v in origin)
    c, s = np.cos(h0), np.sin(h0)
    out = np.empty_like(poses)
    out[..., 0] = x0 + c * poses[..., 0] - s * poses[..., 1]
    out[..., 1] = y0 + s * poses[..., 0] + c * poses[..., 1]
    if poses.shape[-1] > 2:
        out[..., 2] = poses[..., 2] + h0
        out[..., 3:] = poses[..., 3:]
    return out


def global_to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global poses (..., 2|3) in the frame of ``origin`` (3,). Headings are wrapped."""
    poses = np.asarray(poses, dtype=np.float64)
    x0, y0, h0 = (float(v) for v in origin)
    c, s = np.cos(h0), np.sin(h0)
    dx, dy = poses[..., 0] - x0, poses[..., 1] - y0
    out = np.empty_like(poses)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    if poses.shape[-1] > 2:
        out[..., 2] = wrap_angle(poses[..., 2] - h0)
        out[..., 3:] = poses[..., 3:]
    return out


def rotate_vectors(vectors: np.ndarray, angle: float) -> np.ndarray:
    """Rotate 2-D vectors (..., 2) by ``angle`` (rad), e.g. velocities between frames."""
    vectors = np.asarray(vectors, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    out = np.empty_like(vectors)
    out[..., 0] = c * vectors[..., 0] - s * vectors[..., 1]
    out[..., 1] = s * vectors[..., 0] + c * vectors[..., 1]
    return out


def relative_angle(origin_xy: np.ndarray, heading: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """nuPlan's angle [0, pi] between the heading and the vector origin -> target (NaN where they coincide)."""
    v = target_xy - origin_xy
    return relative_angle_of(v[..., 0], v[..., 1], heading)


def relative_angle_of(vx: np.ndarray, vy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """:func:`relative_angle` of the vectors (vx, vy) = target - origin."""
    with np.errstate(invalid="ignore", divide="ignore"):
        dot = (np.cos(heading) * vx + np.sin(heading) * vy) / np.hypot(vx, vy)
        return np.arccos(dot)


# ---------------------------------------------------------------------------------------------------- boxes


def box_corners(cx, cy, cos, sin, half_length, half_width) -> np.ndarray:
    """Corners (..., 4, 2), ring order FL, RL, RR, FR, of boxes centred at (cx, cy) with heading
    (cos, sin) and half sizes (all broadcast together)."""
    fx, fy = half_length * cos, half_length * sin  # forward half-extent
    lx, ly = -half_width * sin, half_width * cos  # left half-extent
    xs = np.stack([cx + fx + lx, cx - fx + lx, cx - fx - lx, cx + fx - lx], -1)
    ys = np.stack([cy + fy + ly, cy - fy + ly, cy - fy - ly, cy + fy - ly], -1)
    return np.stack([xs, ys], -1)


def oriented_box_corners(center: np.ndarray, heading: np.ndarray, half_length, half_width) -> np.ndarray:
    """:func:`box_corners` of centres (..., 2) and headings (...)."""
    center = np.asarray(center, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    return box_corners(center[..., 0], center[..., 1], np.cos(heading), np.sin(heading),
                       np.asarray(half_length, dtype=np.float64), np.asarray(half_width, dtype=np.float64))


def box_extent(cos, sin, half_length, half_width) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes (x, y) of the axis-aligned bounds of oriented boxes (exact up to rounding)."""
    ac, as_ = np.abs(cos), np.abs(sin)
    return half_length * ac + half_width * as_, half_length * as_ + half_width * ac


def _box_axes(corners: np.ndarray) -> np.ndarray:
    """The two edge directions (..., 2, 2) of rectangles given as corners FL, RL, RR, FR."""
    return np.stack([corners[..., 0, :] - corners[..., 1, :], corners[..., 0, :] - corners[..., 3, :]], -2)


def _project(axes: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max (K, M) of the projections of points (K, P, 2) on axes (K, M, 2)."""
    proj = [axes[..., 0] * pts[:, None, p, 0] + axes[..., 1] * pts[:, None, p, 1] for p in range(pts.shape[1])]
    lo, hi = proj[0], proj[0]
    for v in proj[1:]:
        lo, hi = np.minimum(lo, v), np.maximum(hi, v)
    return lo, hi


def _separated(axes: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether point sets a (K, Pa, 2) and b (K, Pb, 2) are strictly separated along any axis (K, M, 2)."""
    alo, ahi = _project(axes, a)
    blo, bhi = _project(axes, b)
    return np.any((ahi < blo) | (bhi < alo), axis=-1)


def boxes_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closed oriented rectangles a, b (K, 4, 2) intersect (touching counts), by the separating axis test."""
    if len(a) == 0:
        return np.zeros(0, bool)
    axes = np.concatenate([_box_axes(a), _box_axes(b)], axis=1)
    return ~_separated(axes, a, b)


def segment_intersects_box(p: np.ndarray, q: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Closed segments p-q (K, 2) intersect closed rectangles (K, 4, 2) (separating axis test)."""
    if len(p) == 0:
        return np.zeros(0, bool)
    d = q - p
    normal = np.stack([-d[:, 1], d[:, 0]], -1)[:, None, :]
    axes = np.concatenate([_box_axes(box), normal], axis=1)
    return ~_separated(axes, np.stack([p, q], 1), box)


def boxes_apart(dx, dy, a_cos, a_sin, a_half_length, a_half_width, b_cos, b_sin, b_half_length, b_half_width):
    """Whether boxes a and b (centre offset (dx, dy) = c_b - c_a, headings as cos/sin, half sizes) are
    strictly separated along one of their four axes: the separating axis theorem for two rectangles.

    Along an axis u the boxes are apart when |d.u| exceeds the sum of their half projections (half
    length |dir.u| + half width |normal.u| each); equality (touching) is not apart, as for shapely
    ``intersects`` on the closed boxes. cos/sin of the heading difference give every |dir.u| at once."""
    c = np.abs(b_cos * a_cos + b_sin * a_sin)  # |cos(heading difference)|
    s = np.abs(b_sin * a_cos - b_cos * a_sin)  # |sin(heading difference)|
    apart = np.abs(dx * a_cos + dy * a_sin) > a_half_length + b_half_length * c + b_half_width * s  # a forward
    apart |= np.abs(dy * a_cos - dx * a_sin) > a_half_width + b_half_length * s + b_half_width * c  # a left
    apart |= np.abs(dx * b_cos + dy * b_sin) > b_half_length + a_half_length * c + a_half_width * s  # b forward
    apart |= np.abs(dy * b_cos - dx * b_sin) > b_half_width + a_half_length * s + a_half_width * c  # b left
    return apart


# ---------------------------------------------------------------------------------------------------- polygons

CERTIFICATE_MARGIN = 1e-6  # [m] slack of PolygonSet's rectangle certificates (>> coordinate rounding)
CERTIFICATE_MAX_COORD = 1e5  # [m] the certificates (and Polyline / SegmentGrid) are used within this range only


def _frame_rectangles(frames: np.ndarray, hu: np.ndarray, hv: np.ndarray) -> np.ndarray:
    """The rectangles {p : |p.a - ku| <= hu, |p.b - kv| <= hv} of frames (P, 4) = (ax, ay, ku, kv),
    b = (-ay, ax), as shapely polygons (P,)."""
    ax, ay, ku, kv = (frames[:, k, None] for k in range(4))
    su, sv = np.array([1.0, -1.0, -1.0, 1.0]), np.array([1.0, 1.0, -1.0, -1.0])
    u, v = ku + su * hu[:, None], kv + sv * hv[:, None]  # (P, 4) corners in the frame
    n2 = ax * ax + ay * ay
    return shapely.polygons(np.stack([(u * ax - v * ay) / n2, (u * ay + v * ax) / n2], -1))


def _rectangle_certificates(geoms: np.ndarray) -> tuple[np.ndarray, ...]:
    """Frames (P, 4) = (ax, ay, ku, kv), half sizes hu, hv (P,) and the certified thresholds sure_below,
    unsure_below (P,) of polygons (P,) (see PolygonSet): the minimum rotated rectangle's frame where it
    certifies, else the bounds' frame, else none (shapely decides every point)."""
    m = CERTIFICATE_MARGIN
    n = len(geoms)
    bounds = shapely.bounds(geoms).reshape(n, 4)
    x0, y0, x1, y1 = bounds.T
    box = np.stack([np.ones(n), np.zeros(n), (x0 + x1) / 2, (y0 + y1) / 2], 1), (x1 - x0) / 2, (y1 - y0) / 2
    env = shapely.oriented_envelope(geoms)  # the minimum rotated rectangle (a line or point when degenerate)
    rotated = shapely.get_type_id(env) == shapely.GeometryType.POLYGON
    q = np.zeros((n, 4, 2))
    if rotated.any():
        q[rotated] = shapely.get_coordinates(shapely.get_exterior_ring(env[rotated])).reshape(-1, 5, 2)[:, :4]
    edge = q[:, 1] - q[:, 0]
    length = np.hypot(edge[:, 0], edge[:, 1])
    rotated &= length > 0
    a = edge / np.where(length > 0, length, 1.0)[:, None]
    u = q[..., 0] * a[:, None, 0] + q[..., 1] * a[:, None, 1]
    v = q[..., 1] * a[:, None, 0] - q[..., 0] * a[:, None, 1]
    ku, kv = u.mean(1), v.mean(1)
    env_frame = np.stack([a[:, 0], a[:, 1], ku, kv], 1), np.abs(u - ku[:, None]).max(1), np.abs(v - kv[:, None]).max(1)
    frames, hu, hv = (np.where(rotated[:, None] if x.ndim == 2 else rotated, x, y) for x, y in zip(env_frame, box, strict=True))
    covered = shapely.covers(_frame_rectangles(frames, hu + m / 4, hv + m / 4), geoms)
    # where the rotated rectangle does not certify, try the bounds
    retry = ~covered & rotated
    if retry.any():
        frames[retry], hu[retry], hv[retry] = box[0][retry], box[1][retry], box[2][retry]
        covered[retry] = shapely.covers(_frame_rectangles(frames[retry], hu[retry] + m / 4, hv[retry] + m / 4),
                                        geoms[retry])
    inner = covered & (np.minimum(hu, hv) > m)
    if inner.any():
        inner[inner] = shapely.contains_properly(geoms[inner],
                                                 _frame_rectangles(frames[inner], hu[inner] - m / 4, hv[inner] - m / 4))
    frames[~covered] = [1.0, 0.0, 0.0, 0.0]
    hu, hv = np.where(covered, hu, 0.0), np.where(covered, hv, 0.0)
    return frames, hu, hv, np.where(inner, -m, -np.inf), np.where(covered, m, np.inf)


@dataclass
class PolygonSet:
    """Prepared shapely polygons, with rectangle certificates for a fast exact numpy containment test.

    Each polygon has a frame (unit axis a, offsets ku, kv; b = a rotated by 90 deg) in which a point has
    coordinates u = p.a - ku, v = p.b - kv, half sizes (hu, hv) and the rectangle "distance"
    s = max(|u| - hu, |v| - hv) (negative inside the rectangle R(hu, hv) = {|u| <= hu, |v| <= hv}).
    When the set is built shapely checks that the polygon lies within R(hu + m/4, hv + m/4) (so a point
    with s >= m, i.e. outside R(hu + m/2, hv + m/2), is certainly not strictly inside) and, where it
    holds, that R(hu - m/4, hv - m/4) lies strictly inside the polygon (so a point with s < -m certainly
    is; ``sure_below`` = -m, else -inf). The frame is the minimum rotated rectangle (lanes and
    roadblocks are long rotated strips, whose axis-aligned bounds would hold most of the scene), else
    the bounds. With m = 1e-6 m far above the rounding of s (< 1e-9 m for coordinates below 1e5 m)
    both conclusions are exact; only the points in between (within ~1e-6 m of a rectangular polygon's
    boundary, or anywhere inside the outer rectangle of a polygon without an inner one) go to shapely's
    ``contains_xy``. The answer is therefore shapely's strict containment everywhere (a point on a
    boundary is outside).

    Built from (id, exterior (N, 2), holes) triples; the shapely polygons are ``geoms``.
    """

    ids: tuple[str, ...]
    geoms: np.ndarray
    bounds: np.ndarray  # (P, 4) xmin, ymin, xmax, ymax
    axes: np.ndarray  # (2P, 2): rows a_p (u) then b_p (v)
    shift: np.ndarray  # (2P, 1): ku_p then kv_p
    half: np.ndarray  # (2P, 1): hu_p then hv_p
    sure_below: np.ndarray  # (P, 1): s below this -> inside
    unsure_below: np.ndarray  # (P, 1): s at or above this -> outside; in between -> shapely

    @staticmethod
    def build(polygons) -> PolygonSet:
        """From objects with ``id``, ``exterior`` (N, 2) and ``holes`` (``scene.MapPolygon``)."""
        geoms = np.array([shapely.Polygon(p.exterior, list(p.holes)) for p in polygons], dtype=object)
        return PolygonSet.from_geoms(tuple(p.id for p in polygons), geoms)

    @staticmethod
    def from_geoms(ids: tuple[str, ...], geoms: np.ndarray) -> PolygonSet:
        """From shapely polygons (P,) (object array) and their ids; the polygons are prepared."""
        if not len(geoms):
            empty = np.zeros((0, 1))
            return PolygonSet((), geoms, np.zeros((0, 4)), np.zeros((0, 2)), empty, empty, empty, empty)
        shapely.prepare(geoms)
        frames, hu, hv, sure_below, unsure_below = _rectangle_certificates(geoms)
        axes = np.concatenate([frames[:, :2], np.stack([-frames[:, 1], frames[:, 0]], 1)])
        return PolygonSet(tuple(ids), geoms, np.asarray(shapely.bounds(geoms), dtype=np.float64),
                          axes, np.concatenate([frames[:, 2], frames[:, 3]])[:, None],
                          np.concatenate([hu, hv])[:, None], sure_below[:, None], unsure_below[:, None])

    def box_touch_codes(self, corners: np.ndarray, bi: np.ndarray, ti: np.ndarray, index: int = 0) -> np.ndarray:
        """(K,) uint8 for the closed boxes ``corners[bi, ti]`` (corners (B, T, 4, 2)) against polygon
        ``index``: 1 = certainly intersecting (a corner certainly strictly inside), 0 = certainly not
        (every corner beyond one side of the rectangle that covers the polygon), 2 = undecided (shapely
        ``intersects`` decides). Exact where decided (``kernels.box_touch_codes``); all undecided
        beyond 1e5 m."""
        codes = np.empty(len(bi), np.uint8)
        kernels().box_touch_codes(self.axes, self.shift, self.half, self.sure_below, self.unsure_below, index,
                                  np.ascontiguousarray(corners), bi, ti, CERTIFICATE_MAX_COORD, codes)
        return codes

    def __len__(self) -> int:
        return len(self.ids)

    def __setstate__(self, state: dict) -> None:  # unpickled geometries lose their prepared index
        self.__dict__.update(state)
        if len(self.geoms):
            shapely.prepare(self.geoms)

    def _rectangle_distance(self, xy: np.ndarray) -> np.ndarray:
        """(P, M) s = max(|u| - hu, |v| - hv) of every point in every polygon's frame (see the class doc)."""
        uv = np.abs(self.axes @ xy.T - self.shift) - self.half  # (2P, M): |u| - hu, then |v| - hv
        p = len(self)
        return np.maximum(uv[:p], uv[p:])

    def _codes(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's certificate classes (P, M) uint8 (1 inside, 0 outside, 2 undecided) of points
        (x, y) and the number of undecided points per polygon (``kernels.rectangle_codes``)."""
        codes = np.empty((len(self), len(x)), np.uint8)
        undecided = kernels().rectangle_codes(self.axes, self.shift, self.half, self.sure_below, self.unsure_below,
                                              self.bounds, np.ascontiguousarray(x), np.ascontiguousarray(y), codes)
        return codes, undecided

    def contains(self, xy: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
        """(P, M) strict containment of points xy (M, 2) in each polygon (boundary points are outside)."""
        x, y = xy[:, 0], xy[:, 1]
        if len(x) == 0 or len(self) == 0:
            return np.zeros((len(self), len(x)), bool)
        if np.abs(xy).max() >= CERTIFICATE_MAX_COORD:  # beyond the certificates' rounding analysis
            return np.stack([shapely.contains_xy(g, x, y) for g in self.geoms])
        if check_backend(backend) == "numba":
            codes, undecided = self._codes(x, y)
            inside = codes == 1
            for i in np.flatnonzero(undecided):
                idx = np.flatnonzero(codes[i] == 2)
                inside[i, idx] = shapely.contains_xy(self.geoms[i], x[idx], y[idx])
            return inside
        s = self._rectangle_distance(xy)
        sure = s < self.sure_below
        unsure = (s < self.unsure_below) & ~sure
        for i in np.flatnonzero(unsure.any(1)):
            idx = np.flatnonzero(unsure[i])
            sure[i, idx] = shapely.contains_xy(self.geoms[i], x[idx], y[idx])
        return sure

    def corner_codes(self, corners: np.ndarray, centers: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                     half_length: float, half_width: float, *, any_polygon: bool = False) -> np.ndarray:
        """(K, P) uint8: bit j of entry [k, p] = corner j of box k is strictly inside polygon p (the
        answers of :meth:`contains` on the 4K corners, one byte per box; kernel ``box_corner_codes``).

        corners (K, 4, 2) of the oriented boxes with centres (K, 2), headings cos / sin (K,) and half
        sizes. any_polygon: only the union over the polygons of each box's bits is needed (a corner
        already known inside one polygon is not asked about the others, as in :meth:`contains_any`);
        the per-polygon bits are then those of a subset of the polygons holding each corner, their
        union exact."""
        k, p = len(corners), len(self)
        if k == 0 or p == 0:
            return np.zeros((k, p), np.uint8)
        flat = corners.reshape(-1, 2)
        if max(flat.max(), -flat.min()) >= CERTIFICATE_MAX_COORD:
            inside = self.contains(flat, "numpy").reshape(p, k, 4)
            return (inside * (1 << np.arange(4, dtype=np.uint8))).sum(-1, dtype=np.uint8).T.copy()
        codes = np.empty((k, p), np.uint8)
        undecided = kernels().box_corner_codes(self.axes, self.shift, self.half, self.sure_below, self.unsure_below,
                                               self.bounds, np.ascontiguousarray(corners), np.ascontiguousarray(centers),
                                               np.ascontiguousarray(cos), np.ascontiguousarray(sin), float(half_length),
                                               float(half_width), 1e-9, codes)
        if undecided.any():
            kern = kernels()
            known = np.bitwise_or.reduce(codes & 15, axis=1) if any_polygon else np.zeros(k, np.uint8)
            for i in np.flatnonzero(undecided):
                box, corner = np.empty(undecided[i], np.int64), np.empty(undecided[i], np.int64)
                n = kern.undecided_corners(codes, i, known, any_polygon, box, corner)
                if n:
                    box, corner = box[:n], corner[:n]
                    inside = shapely.contains_xy(self.geoms[i], corners[box, corner, 0], corners[box, corner, 1])
                    kern.set_corner_bits(codes, i, box, corner, inside, known)
            codes &= 15
        return codes

    def contains_any(self, xy: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
        """(M,) whether each point is strictly inside at least one polygon (= ``contains(xy).any(0)``; a
        point found inside one polygon is not asked about the others)."""
        x, y = xy[:, 0], xy[:, 1]
        if len(x) == 0 or len(self) == 0:
            return np.zeros(len(x), bool)
        if np.abs(xy).max() >= CERTIFICATE_MAX_COORD:
            return self.contains(xy, backend).any(0)
        if check_backend(backend) == "numba":
            codes, undecided = self._codes(x, y)
            inside = (codes == 1).any(0)
            for i in np.flatnonzero(undecided):
                idx = np.flatnonzero((codes[i] == 2) & ~inside)
                if len(idx):
                    inside[idx] = shapely.contains_xy(self.geoms[i], x[idx], y[idx])
            return inside
        s = self._rectangle_distance(xy)
        sure = s < self.sure_below
        inside = sure.any(0)
        unsure = (s < self.unsure_below) & ~sure
        for i in np.flatnonzero(unsure.any(1)):
            idx = np.flatnonzero(unsure[i] & ~inside)
            if len(idx):
                inside[idx] = shapely.contains_xy(self.geoms[i], x[idx], y[idx])
        return inside


# ---------------------------------------------------------------------------------------------------- polylines


@dataclass(frozen=True)
class Projection:
    """Nearest points of a polyline to query points (M,): arc length, distance, segment index, segment
    parameter in [0, 1] and the foot point (M, 2)."""

    arc_length: np.ndarray
    distance: np.ndarray
    segment: np.ndarray
    t: np.ndarray
    foot: np.ndarray


@dataclass(frozen=True)
class Polyline:
    """A polyline's segments for projections: starts (S, 2), directions (S, 2), squared lengths, lengths
    and the arc length at each segment start (summed in order)."""

    start: np.ndarray
    direction: np.ndarray
    length2: np.ndarray
    length: np.ndarray
    start_measure: np.ndarray

    @staticmethod
    def build(points: np.ndarray) -> Polyline:
        """From the vertices (L, 2), L >= 2 (a zero-length segment acts as its start point)."""
        line = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        e = np.diff(line, axis=0)
        length2 = (e**2).sum(-1)
        length = np.sqrt(length2)
        return Polyline(line[:-1], e, length2, length, np.concatenate([[0.0], np.cumsum(length)[:-1]]))

    @property
    def total_length(self) -> float:
        return float(self.start_measure[-1] + self.length[-1]) if len(self.length) else 0.0

    def vertex_measures(self) -> np.ndarray:
        """(S + 1,) arc length at every vertex."""
        return np.append(self.start_measure, self.total_length)

    def project(self, xy: np.ndarray) -> Projection:
        """Nearest point of the line to each point xy (M, 2): per segment the clipped projection factor t
        and the foot start + t direction; the first segment of least squared distance wins; its arc length
        is the segment's start measure + t x its length (shapely ``line_locate_point`` up to rounding)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        x, y = xy[:, 0, None], xy[:, 1, None]
        sx, sy = self.start[:, 0], self.start[:, 1]
        dx, dy = self.direction[:, 0], self.direction[:, 1]
        t = (x - sx) * dx
        t += (y - sy) * dy
        t /= np.where(self.length2 > 0, self.length2, 1.0)
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)  # (M, S)
        fx, fy = sx + t * dx, sy + t * dy  # feet
        ex, ey = x - fx, y - fy
        d2 = ex * ex
        d2 += ey * ey
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(xy))
        tj = t[rows, j]
        return Projection(self.start_measure[j] + tj * self.length[j], np.sqrt(d2[rows, j]), j, tj,
                          np.stack([fx[rows, j], fy[rows, j]], -1))

    def locate(self, xy: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
        """(M,) arc length of the nearest point of the line to each point (shapely ``line_locate_point``):
        :meth:`project`'s, also with ``backend="numba"`` (``kernels.polyline_locate``, one pass over the
        segments per point instead of (M, S) arrays)."""
        if check_backend(backend) == "numpy" or not len(self.length):
            return self.project(xy).arc_length
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.empty(len(xy))
        kernels().polyline_locate(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), self.start,
                                  self.direction, self.length2, self.length, self.start_measure, out)
        return out


NEAR_MARGIN = 1e-7  # [m] SegmentGrid distances this close to the radius are left to shapely (>> rounding)
_GRID_CELL = 2.0  # [m] cell of SegmentGrid
_GRID_MAX_CELLS = 4_000_000


@dataclass(frozen=True)
class SegmentGrid:
    """A polyline's segments bucketed in a uniform grid, for "within r of the polyline" tests.

    A segment is listed in every cell that meets its bounds grown by r + 2 margins, so every segment
    within r + margin of a point is listed in the point's cell, even when rounding puts a point lying
    on a cell edge in the neighbouring cell. ``segments`` holds the listed segment indices cell by cell
    (cell c: ``segments[first[c]:first[c] + count[c]]``); ``table`` (5, S) each segment's start,
    direction and 1 / squared length. :meth:`within` answers exactly as shapely ``dwithin``: points whose
    numpy distance is within ``NEAR_MARGIN`` of the radius (rounding could decide them) go to shapely.
    """

    radius: float
    line: np.ndarray
    segments_tree: shapely.STRtree
    origin: np.ndarray
    shape: tuple[int, int]
    first: np.ndarray
    count: np.ndarray
    segments: np.ndarray
    table: np.ndarray

    @staticmethod
    def build(line: np.ndarray, radius: float) -> SegmentGrid:
        """The grid of ``line`` (L, 2), L >= 2; an empty grid (every query asks shapely) when the line
        lies beyond ``CERTIFICATE_MAX_COORD`` or would need more than 4M cells."""
        line = np.asarray(line, dtype=np.float64).reshape(-1, 2)
        a, b = line[:-1], line[1:]
        tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], 1)))
        grow = radius + 2 * NEAR_MARGIN
        lo, hi = np.minimum(a, b) - grow, np.maximum(a, b) + grow
        origin = lo.min(0) - _GRID_CELL
        i0 = np.floor((lo - origin) / _GRID_CELL).astype(np.int64)
        i1 = np.floor((hi - origin) / _GRID_CELL).astype(np.int64)
        shape = (int(i1[:, 0].max()) + 2, int(i1[:, 1].max()) + 2)
        if np.abs(line).max() >= CERTIFICATE_MAX_COORD or shape[0] * shape[1] > _GRID_MAX_CELLS:
            empty = np.zeros(0, np.int64)
            return SegmentGrid(radius, line, tree, origin, (0, 0), empty, empty, empty, np.zeros((5, 0)))
        nx, ny = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        n_cells = nx * ny
        seg = np.repeat(np.arange(len(a)), n_cells)
        local = np.arange(n_cells.sum()) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
        cell = (i0[seg, 0] + local // ny[seg]) * shape[1] + i0[seg, 1] + local % ny[seg]
        order = np.argsort(cell, kind="stable")
        count = np.bincount(cell, minlength=shape[0] * shape[1])
        first = np.cumsum(count) - count
        e = b - a
        ee = (e * e).sum(1)
        inv_ee = np.where(ee > 0, 1.0 / np.where(ee > 0, ee, 1.0), 0.0)  # a zero-length segment is its start point
        return SegmentGrid(radius, line, tree, origin, shape, first, count, seg[order],
                           np.stack([a[:, 0], a[:, 1], e[:, 0], e[:, 1], inv_ee]))

    def squared_distance(self, xy: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
        """(M,) squared distance of each point to its cell's segments (inf where the cell lists none)."""
        if check_backend(backend) == "numba":
            out = np.empty(len(xy))
            kernels().grid_squared_distance(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]),
                                            float(self.origin[0]), float(self.origin[1]), _GRID_CELL, self.shape[0],
                                            self.shape[1], self.first, self.count, self.segments, self.table, out)
            return out
        ij = np.floor((xy - self.origin) / _GRID_CELL).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < self.shape[0]) & (ij[:, 1] < self.shape[1])
        cell = np.where(inside, ij[:, 0] * self.shape[1] + ij[:, 1], 0)
        first, count = self.first[cell], np.where(inside, self.count[cell], 0)
        k = int(count.max()) if len(cell) else 0
        if k == 0:
            return np.full(len(xy), np.inf)
        idx = first[:, None] + np.arange(k)
        listed = np.arange(k) < count[:, None]
        seg = self.segments[np.minimum(idx, len(self.segments) - 1)]  # (M, K)
        ax, ay, ex, ey, inv_ee = np.take(self.table, seg, axis=1)
        dx, dy = xy[:, 0, None] - ax, xy[:, 1, None] - ay
        t = np.minimum(np.maximum((dx * ex + dy * ey) * inv_ee, 0.0), 1.0)  # closest point's parameter
        rx, ry = dx - t * ex, dy - t * ey
        return np.where(listed, rx * rx + ry * ry, np.inf).min(1)

    def within(self, xy: np.ndarray, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
        """(M,) whether each point (M, 2) is within ``radius`` of the polyline (shapely ``dwithin``)."""
        if self.shape == (0, 0) or not len(xy) or np.abs(xy).max() >= CERTIFICATE_MAX_COORD:
            unsure = np.arange(len(xy))
            near = np.zeros(len(xy), bool)
        else:
            d2 = self.squared_distance(xy, backend)
            near = d2 <= (self.radius - NEAR_MARGIN) ** 2
            unsure = np.flatnonzero(~near & (d2 <= (self.radius + NEAR_MARGIN) ** 2))
        if len(unsure):
            hits = self.segments_tree.query(shapely.points(xy[unsure]), predicate="dwithin", distance=self.radius)[0]
            near[unsure[np.unique(hits)]] = True
        return near
