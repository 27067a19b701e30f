"""NC and TTC: the box contacts of the ego with the other tracks, in one pass shared by both.

NC and TTC both ask "does the ego box at step t, translated by speed * offset * 0.1 s along its heading,
touch track a's box at step t + offset?" (offset 0 for NC; 0, 3, 6, 9 for TTC). :func:`box_contacts`
answers it for every (proposal, track, step, offset) that can possibly touch:

1. a dense bounding-box test per (proposal, track, 4-step window) over all offsets;
2. the same per offset on the surviving windows;
3. the exact separating-axis test (:func:`~navscore_ros.core.geometry.boxes_apart`) on every (step,
   offset) tuple of the surviving (window, offset)s.

Steps 1-2 only reject tuples whose boxes are provably apart (the bounds carry a 1e-6 m safety margin, far
above the rounding of the coordinates), so the result is that of step 3 on every tuple. The tracks' side
of the bounds is a scene constant (:class:`~navscore_ros.core.metric.maps.TrackTable`).

NC and TTC read only the first contact of each (proposal, track) pair (in (step, offset) order).
With ``backend="numba"`` (default) :func:`first_contacts` finds those directly (``kernels.first_contacts``:
the same tuples, bounds tests and separating-axis expression, a pair's scan stopping once its answers
are known) instead of listing every contact; ``"numpy"`` is the baseline :func:`box_contacts`. Both
feed the same at-fault / TTC rules (:func:`_nc_of_first`, :func:`_ttc_of_first`), so NC and TTC are the
same bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navscore_ros.core import geometry
from navscore_ros.core.backend import kernels
from navscore_ros.core.metric.areas import EgoAreas
from navscore_ros.core.metric.config import AHEAD, BEHIND, EPDMSConfig
from navscore_ros.core.metric.maps import WINDOW, SceneMaps, window_starts
from navscore_ros.core.sim import PACIFICA


@dataclass(frozen=True)
class Contacts:
    """Every touching (proposal, track, step, offset index) of the contact pass, in lexicographic
    (proposal, track, step, offset index) order. ``offsets`` are the pass's offsets
    (``EPDMSConfig.contact_offsets``); ``ttc_allowed`` (B, T) marks the steps TTC evaluates."""

    b: np.ndarray
    a: np.ndarray
    t: np.ndarray
    k: np.ndarray
    offsets: tuple[int, ...]
    ttc_allowed: np.ndarray


def _ego_window_bounds(ego: EgoAreas, offsets, window_allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (B, W, K, 2) of the ego box over the steps of each window, translated by each offset
    (+inf / -inf where ``window_allowed`` (B, W, K) is False).

    Over a window the box at step t translated by o >= 0 steps is c_t + o m_t +- e_t (centre, step
    motion, half extent), which lies within [min (c - e) + o min m, max (c + e) + o max m]: five
    window reductions on (B, T, 2) arrays instead of reductions over every (step, offset)."""
    extent = ego.extent  # (B, T, 2)
    starts = window_starts(ego.speed.shape[1])
    lo = np.minimum.reduceat(ego.centers - extent, starts, axis=1)[:, :, None]  # (B, W, 1, 2)
    hi = np.maximum.reduceat(ego.centers + extent, starts, axis=1)[:, :, None]
    motion_lo = np.minimum.reduceat(ego.step_motion, starts, axis=1)[:, :, None]
    motion_hi = np.maximum.reduceat(ego.step_motion, starts, axis=1)[:, :, None]
    o = np.asarray(offsets, float)[:, None]  # (K, 1)
    mask = window_allowed[..., None]
    return np.where(mask, lo + o * motion_lo, np.inf), np.where(mask, hi + o * motion_hi, -np.inf)


def _ttc_steps(config: EPDMSConfig, ego: EgoAreas) -> np.ndarray:
    """(B, T) the steps TTC evaluates: 0..ttc_last_step where the ego moves (speed >= ttc_stopped_speed)."""
    ttc_allowed = np.zeros(ego.speed.shape, bool)
    last = config.ttc_last_step + 1
    ttc_allowed[:, :last] = ego.speed[:, :last] >= config.ttc_stopped_speed
    return ttc_allowed


def _allowed(maps: SceneMaps, ego: EgoAreas) -> tuple[np.ndarray, np.ndarray]:
    """TTC's steps (B, T) and the pass's (step, offset)s (B, 4W, K): NC's offset at every step, TTC's
    offsets at TTC's steps, False on the padding steps of the last window."""
    config = maps.config
    b, t_steps = ego.speed.shape
    offsets = config.contact_offsets
    ttc_allowed = _ttc_steps(config, ego)
    n_windows = len(window_starts(t_steps))
    allowed = np.zeros((b, n_windows * WINDOW, len(offsets)), bool)  # (B, 4W, K), False on the padding steps
    allowed[:, :t_steps] = ttc_allowed[:, :, None]
    allowed[:, :t_steps, offsets.index(0)] = True  # NC: every step
    return ttc_allowed, allowed


def box_contacts(maps: SceneMaps, ego: EgoAreas) -> Contacts:
    """The contact pass (see the module doc): NC uses offset 0 at every step; TTC uses its offsets at the
    steps 0..ttc_last_step where the ego moves (speed >= ttc_stopped_speed)."""
    config = maps.config
    b, t_steps = ego.speed.shape
    offsets = config.contact_offsets
    n_off = len(offsets)
    n_windows = len(window_starts(t_steps))
    ttc_allowed, allowed = _allowed(maps, ego)
    empty = np.zeros(0, np.int64)
    none = Contacts(empty, empty, empty, empty, offsets, ttc_allowed)
    tracks = maps.tracks
    if len(tracks) == 0:
        return none
    window_allowed = allowed.reshape(b, n_windows, WINDOW, n_off).any(2)  # (B, W, K)
    elo, ehi = _ego_window_bounds(ego, offsets, window_allowed)  # (B, W, K, 2)
    # 1. dense (proposal, track, window) test on the bounds over all offsets
    ulo, uhi = elo.min(2), ehi.max(2)
    alo, ahi = tracks.union_lo, tracks.union_hi
    coarse = ((uhi[:, None, :, 0] >= alo[None, :, :, 0]) & (ulo[:, None, :, 0] <= ahi[None, :, :, 0])
              & (uhi[:, None, :, 1] >= alo[None, :, :, 1]) & (ulo[:, None, :, 1] <= ahi[None, :, :, 1]))
    pb, pa, pw = np.nonzero(coarse)
    if not len(pb):
        return none
    # 2. the same per offset, on the surviving windows: (P, K)
    ew, aw = pb * n_windows + pw, pa * n_windows + pw
    e_lo, e_hi = elo.reshape(-1, n_off, 2)[ew], ehi.reshape(-1, n_off, 2)[ew]
    a_lo, a_hi = tracks.window_lo[aw], tracks.window_hi[aw]
    fine = (e_hi >= a_lo) & (e_lo <= a_hi)
    fine = fine[..., 0] & fine[..., 1]
    # 3. expand each window to its (step, offset) tuples, in (step, offset) order
    keep = fine[:, None, :] & allowed.reshape(-1, WINDOW, n_off)[ew]  # (P, 4, K)
    idx = np.flatnonzero(keep)
    p, rest = np.divmod(idx, WINDOW * n_off)
    c, k = np.divmod(rest, n_off)
    bi, ai, ti = pb[p], pa[p], pw[p] * WINDOW + c
    offs = np.asarray(offsets)[k]
    # 4. the exact test
    ex, ey, mx, my, ec, es = np.take(ego.table, bi * t_steps + ti, axis=1)  # (N,) each
    gx, gy, gc, gs, ghl, ghw, gvalid = np.take(tracks.rows, ai * t_steps + ti + offs, axis=1)
    dx, dy = gx - ex - offs * mx, gy - ey - offs * my  # centre offset track - translated ego
    apart = geometry.boxes_apart(dx, dy, ec, es, PACIFICA.half_length, PACIFICA.half_width, gc, gs, ghl, ghw)
    touch = (gvalid > 0) & ~apart
    return Contacts(bi[touch], ai[touch], ti[touch], k[touch], offsets, ttc_allowed)


@dataclass(frozen=True)
class FirstContacts:
    """The first contact of each touching (proposal, track) pair, pairs in (proposal, track) order: NC's
    (offset 0, any step; ``nc_b``, ``nc_a``, ``nc_t``) and TTC's (first in (step, offset) order among
    TTC's offsets at TTC's steps; ``ttc_b``, ``ttc_a``, ``ttc_t`` and the observation step ``ttc_obs``
    = step + offset)."""

    nc_b: np.ndarray
    nc_a: np.ndarray
    nc_t: np.ndarray
    ttc_b: np.ndarray
    ttc_a: np.ndarray
    ttc_t: np.ndarray
    ttc_obs: np.ndarray


def _first_of_each_pair(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Mask of the first entry of each (proposal, track) run in arrays sorted by (proposal, track)."""
    first = np.ones(len(b), bool)
    first[1:] = (b[1:] != b[:-1]) | (a[1:] != a[:-1])
    return first


def first_of(contacts: Contacts, config: EPDMSConfig) -> FirstContacts:
    """The :class:`FirstContacts` of a full contact list (the baseline's selection)."""
    sel = contacts.k == contacts.offsets.index(0)
    bi, ai, ti = contacts.b[sel], contacts.a[sel], contacts.t[sel]
    first = _first_of_each_pair(bi, ai)  # contacts are ordered by step within a pair
    nc = bi[first], ai[first], ti[first]
    sel = (contacts.k < len(config.ttc_offsets)) & contacts.ttc_allowed[contacts.b, contacts.t]
    bi, ai, ti, k = contacts.b[sel], contacts.a[sel], contacts.t[sel], contacts.k[sel]
    first = _first_of_each_pair(bi, ai)  # contacts are ordered by (step, offset) within a pair
    obs = ti[first] + np.asarray(contacts.offsets, np.int64)[k[first]]
    return FirstContacts(*nc, bi[first], ai[first], ti[first], obs)


def first_contacts(maps: SceneMaps, ego: EgoAreas) -> FirstContacts:
    """:class:`FirstContacts` straight from the kernel (``kernels.first_contacts``): the baseline's
    bounds tests and exact test on the same tuples, without listing the contacts after a pair's first."""
    config = maps.config
    b, t_steps = ego.speed.shape
    offsets = config.contact_offsets
    tracks = maps.tracks
    ttc_allowed = _ttc_steps(config, ego)
    n_tracks = len(tracks)
    nc_t, ttc_t, ttc_k = (np.full((b, n_tracks), -1, np.int16) for _ in range(3))
    if n_tracks:
        union_bounds = np.ascontiguousarray(np.concatenate([tracks.union_lo, tracks.union_hi], -1).transpose(2, 1, 0))
        kernels().first_contacts(ego.centers, ego.extent, ego.step_motion, ego.cos, ego.sin, np.asarray(offsets, float),
                                 union_bounds, tracks.window_lo, tracks.window_hi, ttc_allowed,
                                 np.ascontiguousarray(tracks.rows.T), offsets.index(0), len(config.ttc_offsets),
                                 config.ttc_last_step, PACIFICA.half_length, PACIFICA.half_width, nc_t, ttc_t, ttc_k)
    nb, na = np.nonzero(nc_t >= 0)
    tb, ta = np.nonzero(ttc_t >= 0)
    tt = ttc_t[tb, ta].astype(np.int64)
    return FirstContacts(nb, na, nc_t[nb, na].astype(np.int64), tb, ta, tt,
                         tt + np.asarray(offsets, np.int64)[ttc_k[tb, ta]])


def no_collision(maps: SceneMaps, ego: EgoAreas, contacts: Contacts | FirstContacts) -> np.ndarray:
    """NC: the first contact with each track decides (at fault: 0, or 0.5 for static objects; not at
    fault: the track is ignored from then on). Typing per spec §4 NC, with the first-seen speed.
    Given :class:`FirstContacts` (the numba pass), the front-bumper test runs as ``kernels.front_hits``."""
    if isinstance(contacts, FirstContacts):
        return _nc_of_first(maps, ego, contacts.nc_b, contacts.nc_a, contacts.nc_t, kernel=True)
    first = first_of(contacts, maps.config)
    return _nc_of_first(maps, ego, first.nc_b, first.nc_a, first.nc_t, kernel=False)


def _nc_of_first(maps: SceneMaps, ego: EgoAreas, qb: np.ndarray, qa: np.ndarray, qt: np.ndarray,
                 kernel: bool) -> np.ndarray:
    nc = np.ones(ego.speed.shape[0])
    if not len(qb):
        return nc
    tracks = maps.tracks
    ego_stopped = ego.speed[qb, qt] <= maps.config.stopped_speed
    if kernel:
        behind = _relative_angle_numba(ego, tracks, qb, qt, qa, qt) > BEHIND
        front = np.empty(len(qb), bool)
        kernels().front_hits(ego.corners, qb, qt, tracks.corners, qa, front)
    else:
        behind = geometry.relative_angle(ego.rear[qb, qt], ego.heading[qb, qt], tracks.centers[qa, qt]) > BEHIND
        box = ego.corners[qb, qt]
        front = geometry.segment_intersects_box(box[:, 0], box[:, 3], tracks.corners[qa, qt])
    lateral = ego.multiple_lanes[qb, qt] | ego.non_drivable[qb, qt]
    at_fault = ~ego_stopped & (tracks.stopped[qa] | (~behind & (front | lateral)))
    np.minimum.at(nc, qb, np.where(at_fault, tracks.at_fault_score[qa], 1.0))
    return nc


def time_to_collision(maps: SceneMaps, ego: EgoAreas, contacts: Contacts | FirstContacts) -> np.ndarray:
    """TTC: the ego box at step t translated (not rotated) by speed * {0, .3, .6, .9} s along its
    heading, against the objects at t + offset, t = 0..ttc_last_step. The first hit of each track in
    loop order (t, offset) decides: ahead, or (multiple lanes / non-drivable / rear axle in an
    intersection) and not behind -> TTC 0; otherwise the track is ignored for this proposal."""
    if isinstance(contacts, FirstContacts):
        return _ttc_of_first(maps, ego, contacts.ttc_b, contacts.ttc_a, contacts.ttc_t, contacts.ttc_obs, kernel=True)
    first = first_of(contacts, maps.config)
    return _ttc_of_first(maps, ego, first.ttc_b, first.ttc_a, first.ttc_t, first.ttc_obs, kernel=False)


def _relative_angle_numba(ego: EgoAreas, tracks, qb: np.ndarray, qt: np.ndarray, qa: np.ndarray,
                          q_obs: np.ndarray) -> np.ndarray:
    """``geometry.relative_angle`` of the ego's rear axle and heading at (qb, qt) and the tracks' centres
    at (qa, q_obs), the operands gathered by ``kernels.pair_vectors`` (contiguous, as the baseline's
    fancy indexing returns them); cos, sin, hypot and arccos stay numpy's."""
    heading, vx, vy = (np.empty(len(qb)) for _ in range(3))
    kernels().pair_vectors(ego.states, tracks.centers, qb, qt, qa, q_obs, heading, vx, vy)
    return geometry.relative_angle_of(vx, vy, heading)


def _ttc_of_first(maps: SceneMaps, ego: EgoAreas, bi: np.ndarray, ai: np.ndarray, ti: np.ndarray,
                  obs_t: np.ndarray, kernel: bool) -> np.ndarray:
    ttc = np.ones(ego.speed.shape[0])
    if not len(bi):
        return ttc
    if kernel:
        ang = _relative_angle_numba(ego, maps.tracks, bi, ti, ai, obs_t)
    else:
        ang = geometry.relative_angle(ego.rear[bi, ti], ego.heading[bi, ti], maps.tracks.centers[ai, obs_t])
    risky = ego.multiple_lanes[bi, ti] | ego.non_drivable[bi, ti] | ego.rear_in_isec[bi, ti]
    fail = (ang < AHEAD) | (risky & ~(ang > BEHIND))
    ttc[np.unique(bi[fail])] = 0.0
    return ttc
