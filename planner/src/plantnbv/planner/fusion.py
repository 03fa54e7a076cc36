"""The fused plant model across views, in the world frame (docs/planner.md, "Fused model").

Each segmented leaf of a view is matched to a *tracked leaf* by its plane and its position: the
normals agree within ``match_angle_deg``, the segment's centroid lies within ``match_dist_m`` of
the track's plane, and a share ``match_overlap`` of the segment's surface cells falls on cells
the track has already observed. The observed surface of a track is the union, over views, of
the cells its points fall in on a 2-D grid of side ``cell_m`` laid in the track's plane (its area
is the cell count × cell²), so a leaf seen from two views is one track whose observed area is the
union, not the sum. The track's plane is refitted from the accumulated moments of all its points.

Decisions taken on the fused model, not on the last frame:

- **split** (an ambiguity resolved): a track of which two different segments of the new view
  each cover at least ``split_overlap`` of its cells was two leaves merged into one plane; it
  is replaced by one track per segment, both marked ``split_from``.
- **seen enough**: a track's observed area grew by less than ``seen_enough_gain`` (relative) in
  its last update after it was the target of a goal.
- the fused **leaf count** is the number of live tracks of at least ``min_track_area_m2``.

The model is bounded: at most ``max_tracks`` tracks are kept; beyond that the weakest are
evicted (replaced ones first, then the least observed area, fewest views, oldest), so that a
stream of garbage frames cannot grow it (and the per-frame matching cost) without limit.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree

from plantnbv.common.geometry import cross3
from plantnbv.planner.config import FusionParams

_OFF = 1 << 20


def _keys(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    return (i.astype(np.int64) + _OFF) * (1 << 21) + (j.astype(np.int64) + _OFF)


def _unique_sorted(keys: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D integer array by one sort (same values, far less overhead)."""
    s = np.sort(keys)
    if len(s) < 2:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def _found_in(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Mask of ``keys`` present in the sorted unique array ``sorted_keys``."""
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    pos = np.searchsorted(sorted_keys, keys)
    np.minimum(pos, len(sorted_keys) - 1, out=pos)
    return sorted_keys[pos] == keys


def _union_sorted(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """``np.union1d`` of two sorted unique arrays: the keys not yet present, merged in."""
    new = keys[~_found_in(sorted_keys, keys)]
    if len(new) == 0:
        return sorted_keys
    return np.sort(np.concatenate([sorted_keys, new]))


def _row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (P, 3) arrays, each as ``a[k] @ b[k]`` (the same BLAS dot)."""
    return (a[:, None, :] @ b[:, :, None])[:, 0, 0]


def _outer_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(O, T) dot products of the rows of ``a`` (T, 3) and ``b`` (O, 3), each as ``a[t] @ b[o]``."""
    return (a[None, :, None, :] @ b[:, None, :, None])[..., 0, 0]


@dataclass(eq=False)
class TrackedLeaf:
    """A leaf tracked across views (world frame).

    Attributes:
        track_id: stable id (1..).
        origin_m, u, v: the track's in-plane grid (fixed at creation).
        moments: accumulated [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] of its points.
        cells: sorted unique int64 keys of the observed cells.
        views: indices of the views that saw it.
        last_gain: relative area gain at its last update (inf when new).
        targeted: number of goals that aimed at this leaf.
        ambiguous: an ambiguity region lay inside it in its last view.
        split_from: id of the track it was split from (-1: none).
        alive: False once replaced by a split.
    """

    track_id: int
    origin_m: np.ndarray
    u: np.ndarray
    v: np.ndarray
    moments: np.ndarray
    cells: np.ndarray
    cell_m: float
    views: list[int] = field(default_factory=list)
    last_gain: float = float("inf")
    targeted: int = 0
    ambiguous: bool = False
    split_from: int = -1
    alive: bool = True
    _plane: tuple | None = field(default=None, repr=False)
    _grid_normal: np.ndarray | None = field(default=None, repr=False)

    @property
    def area_m2(self) -> float:
        """Observed area: the union of the cells seen over all views [m²]."""
        return float(len(self.cells)) * self.cell_m**2

    def plane(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(unit normal, offset d in n·x + d = 0, centroid) from the accumulated moments."""
        # Points are only ever added, so the count identifies the moments (cached fit).
        if self._plane is not None and self._plane[0] == self.moments[0]:
            return self._plane[1]
        from plantnbv.planner.segmentation import planes_from_moments

        n, _, c, _ = planes_from_moments(self.moments[None])
        self._set_plane(n[0], c[0])
        assert self._plane is not None
        return self._plane[1]

    def _set_plane(self, n: np.ndarray, c: np.ndarray) -> None:
        """Cache the plane fitted to the current moments (normal ``n``, centroid ``c``)."""
        # Keep the orientation of the grid's normal (towards the first camera).
        if self._grid_normal is None:
            self._grid_normal = cross3(self.u, self.v)
        if n @ self._grid_normal < 0:
            n = -n
        self._plane = (float(self.moments[0]), (n, float(-n @ c), c))

    def cells_of(self, points_world: np.ndarray) -> np.ndarray:
        """Cell keys of ``points_world`` on this track's grid (unique, sorted)."""
        rel = points_world - self.origin_m
        i = rel @ self.u
        i /= self.cell_m
        np.floor(i, out=i)
        j = rel @ self.v
        j /= self.cell_m
        np.floor(j, out=j)
        # _keys(i, j) in place (equal in int64 arithmetic).
        keys = i.astype(np.int64)
        keys *= 1 << 21
        keys += j.astype(np.int64)
        keys += _OFF * (1 << 21) + _OFF
        return _unique_sorted(keys)


def _refresh_planes(tracks: list[TrackedLeaf]) -> None:
    """Refit, in one batch, the planes of the tracks whose moments changed since their last fit."""
    from plantnbv.planner.segmentation import planes_from_moments

    stale = [t for t in tracks if t._plane is None or t._plane[0] != t.moments[0]]
    if not stale:
        return
    n, _, c, _ = planes_from_moments(np.array([t.moments for t in stale]))
    for k, t in enumerate(stale):
        t._set_plane(n[k], c[k])


def _moments(p: np.ndarray) -> np.ndarray:
    """[count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] of the points ``p`` (N, 3)."""
    if p.dtype != np.float64:
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        sums = [x, y, z, x * x, x * y, x * z, y * y, y * z, z * z]
        return np.array([len(p)] + [v.sum() for v in sums])
    # One (9, N) array reduced along its rows: each row is summed as its own 1-D array would be.
    q = np.empty((9, len(p)))
    q[0:3] = p.T
    x, y, z = q[0], q[1], q[2]
    np.multiply(x, x, out=q[3])
    np.multiply(x, y, out=q[4])
    np.multiply(x, z, out=q[5])
    np.multiply(y, y, out=q[6])
    np.multiply(y, z, out=q[7])
    np.multiply(z, z, out=q[8])
    out = np.empty(10)
    out[0] = len(p)
    q.sum(axis=1, out=out[1:])
    return out


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = cross3(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.sqrt(u.dot(u))  # as np.linalg.norm
    return u, cross3(n, u)


def _quadric_ss(p: np.ndarray, origin_m: np.ndarray, frame: np.ndarray) -> float:
    """Sum of squared residuals of the best second-order surface through ``p``.

    The height along ``frame[:, 0]`` is fitted as ``a x² + b xy + c y² + d x + e y + f`` in the
    coordinates ``x, y`` along ``frame[:, 2], frame[:, 1]`` about ``origin_m`` (least squares):
    a smoothly curved surface fits it down to the noise.
    """
    q = p - origin_m
    x, y, h = q @ frame[:, 2], q @ frame[:, 1], q @ frame[:, 0]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, h, rcond=None)
    return float(np.sum((h - A @ coef) ** 2))


def point_spacing_m(points_m: np.ndarray, sample: int = 200, tree: cKDTree | None = None) -> float:
    """Median distance of a point to its nearest neighbour in ``points_m`` (a subsample) [m]."""
    if len(points_m) < 2:
        return 0.0
    step = max(1, len(points_m) // sample)
    d, _ = (tree or cKDTree(points_m)).query(points_m[::step], k=2)
    return _median(d[:, 1])


def _median(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array (the same value, far less overhead)."""
    s = np.sort(x)
    if np.isnan(s[-1]):
        return float("nan")
    h = len(s) // 2
    return float(s[h] if len(s) % 2 else (s[h - 1] + s[h]) / 2.0)


def _boxes_and_spacing_bounds(
    pts: list[np.ndarray], sample: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounding boxes (lo, hi: (K, 3), zeros when empty) of the point sets ``pts`` [m], and an
    upper bound (K,) of each set's :func:`point_spacing_m` (same ``sample``), without KD-trees.

    A sampled point's nearest neighbour is no farther than the point next to it in the array,
    so the upper median of those distances bounds the median of the nearest-neighbour ones
    (with a margin for the rounding of either distance).
    """
    sizes = np.array([len(q) for q in pts])
    if sizes.min() == 0:
        empty = np.zeros(3)
        lo = np.array([q.min(axis=0) if len(q) else empty for q in pts])
        hi = np.array([q.max(axis=0) if len(q) else empty for q in pts])
        bound = np.array([_spacing_bound_m(q, sample) for q in pts])
        return lo, hi, bound
    allp = np.concatenate(pts)
    starts = np.cumsum(sizes) - sizes
    lo = np.minimum.reduceat(allp, starts, axis=0)
    hi = np.maximum.reduceat(allp, starts, axis=0)
    # The samples of point_spacing_m: every step-th point of each set.
    step = np.maximum(1, sizes // sample)
    count = -(-sizes // step)
    seg = np.repeat(np.arange(len(pts)), count)
    first = np.cumsum(count) - count
    pos = np.arange(int(count.sum())) - first[seg]
    local = pos * step[seg]
    nxt = np.where(local + 1 < sizes[seg], local + 1, local - 1)
    p64 = allp.astype(np.float64, copy=False)
    diff = np.take(p64, starts[seg] + local, axis=0) - np.take(p64, starts[seg] + nxt, axis=0)
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    # Upper median per set: the distances of each set in one row (inf-padded), rows sorted.
    rows = np.full((len(pts), int(count.max())), np.inf)
    rows[seg, pos] = d
    rows.sort(axis=1)
    bound = rows[np.arange(len(pts)), count // 2] * (1.0 + 1e-6)
    bound[sizes < 2] = 0.0
    return lo, hi, bound


def _spacing_bound_m(points_m: np.ndarray, sample: int) -> float:
    """Upper bound of :func:`point_spacing_m` of one point set (see
    :func:`_boxes_and_spacing_bounds`) [m]."""
    n = len(points_m)
    if n < 2:
        return 0.0
    idx = np.arange(0, n, max(1, n // sample))
    nxt = np.where(idx + 1 < n, idx + 1, idx - 1)
    diff = points_m[idx] - points_m[nxt]
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    return float(np.partition(d, len(d) // 2)[len(d) // 2]) * (1.0 + 1e-6)


def _distances_near(
    a_m: np.ndarray,
    b_m: np.ndarray,
    tree_b: cKDTree,
    bound_m: float,
    box_b_m: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Distance of each point of ``a_m`` to ``b_m`` up to ``bound_m`` (inf beyond).

    ``box_b_m``: ``(min, max)`` of ``b_m`` over its points when the caller has them.
    """
    lo, hi = box_b_m if box_b_m is not None else (b_m.min(axis=0), b_m.max(axis=0))
    inside = (a_m >= lo - bound_m) & (a_m <= hi + bound_m)
    box = inside[:, 0] & inside[:, 1] & inside[:, 2]
    out = np.full(len(a_m), np.inf)
    if box.any():
        out[box] = tree_b.query(a_m[box], distance_upper_bound=bound_m)[0]
    return out


@lru_cache(maxsize=4096)
def _f_quantile(q: float, dfn: int, dfd: int) -> float:
    return float(stats.f.ppf(q, dfn, dfd))


def surfaces_continue(
    a_m: np.ndarray,
    b_m: np.ndarray,
    params: FusionParams,
    spacing_m: float | None = None,
    trees: tuple[cKDTree, cKDTree] | None = None,
    boxes: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> bool:
    """Two point patches are one smooth surface across their shared boundary (world frame).

    The patches must touch: at least ``continuity_min_contact`` points of each lie within
    ``continuity_contact_spacings`` point spacings of the other (a depth step or a gap between
    two leaves fails here). The bands of each side within ``continuity_band_spacings`` spacings
    of the other are then tested for a break across the boundary (Chow, "Tests of equality
    between sets of coefficients in two linear regressions", Econometrica 1960): one
    second-order surface through both bands against one per band, by the F statistic of the
    extra residual ``((SS_union − SS_sides) / 6) / (SS_sides / (N − 12))``. The sides' own
    residual is the patches' measured noise; a curved blade needs no extra term, a crease or a
    step between two leaves does. The surfaces continue when F stays below its
    ``1 − continuity_alpha`` quantile.

    Args:
        a_m, b_m: (N, 3) points of the two patches [m].
        params: fusion parameters.
        spacing_m: point spacing [m] (default: measured on the patches).
        trees: KD-trees of ``a_m`` and ``b_m`` when the caller has them.
        boxes: the patches' bounding boxes ((min, max) of each) when the caller has them.

    Returns:
        True when the surfaces continue into each other within the noise.
    """
    p = params
    if len(a_m) < 3 or len(b_m) < 3:
        return False
    s = spacing_m if spacing_m is not None else max(point_spacing_m(a_m), point_spacing_m(b_m))
    if s <= 0:
        return False
    band = p.continuity_band_spacings * s
    contact = p.continuity_contact_spacings * s
    tree_a, tree_b = trees or (cKDTree(a_m), cKDTree(b_m))
    box_a, box_b = boxes or (None, None)
    d_ab = _distances_near(a_m, b_m, tree_b, band, box_b)
    if int((d_ab <= contact).sum()) < p.continuity_min_contact:
        return False
    d_ba = _distances_near(b_m, a_m, tree_a, band, box_a)
    if int((d_ba <= contact).sum()) < p.continuity_min_contact:
        return False
    ba, bb = a_m[np.isfinite(d_ab)], b_m[np.isfinite(d_ba)]
    union = np.concatenate([ba, bb])
    dof = len(union) - 12
    if dof < 6:
        return False
    origin = union.mean(axis=0)
    q = union - origin
    frame = np.linalg.eigh(q.T @ q)[1]
    ss_sides = _quadric_ss(ba, origin, frame) + _quadric_ss(bb, origin, frame)
    ss_union = _quadric_ss(union, origin, frame)
    if ss_sides <= 0:
        return ss_union <= 0
    f = ((ss_union - ss_sides) / 6.0) / (ss_sides / dof)
    return f <= _f_quantile(1.0 - p.continuity_alpha, 6, dof)


def group_continuous(
    observations: list[SegmentObservation],
    params: FusionParams,
    separated: Collection[tuple[int, int]] = (),
) -> list[list[int]]:
    """Indices of one view's segments grouped into leaves: segments whose surfaces continue
    into each other (:func:`surfaces_continue`) are one leaf (a curved blade cut into planes).

    A jump-edge curtain between two segments (an occlusion region naming both) is a depth
    discontinuity measured in the image, the paper's own evidence of two surfaces: such a pair
    never ends up in one group, directly or through a third segment.

    Args:
        observations: the view's segments (world frame).
        params: fusion parameters.
        separated: pairs of leaf ids (``SegmentObservation.leaf_id``) that a curtain separates.

    Returns:
        groups of indices into ``observations`` (each index in exactly one group).
    """
    n = len(observations)
    parent = list(range(n))
    index = {o.leaf_id: i for i, o in enumerate(observations)}
    apart_pairs = [
        (index[a], index[b]) for a, b in separated if a in index and b in index and a != b
    ]

    def splits_a_pair(ri: int, rj: int) -> bool:
        return any({root(a), root(b)} == {ri, rj} for a, b in apart_pairs)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if n > 1 and params.continuity_alpha > 0:
        pts = [o.points_m for o in observations]
        lo, hi, bound = _boxes_and_spacing_bounds(pts, 50)
        contact = params.continuity_contact_spacings

        # Pairs near under an upper bound of the spacing: a superset of the near pairs, so that
        # the trees and the spacings are only built for the segments of pairs tested below.
        reach_ub = contact * np.maximum(bound[:, None], bound[None])
        apart_ub = np.any(lo[:, None] > hi[None] + reach_ub[..., None], axis=2)
        trees: dict[int, cKDTree] = {}
        spacing: dict[int, float] = {}

        def spacing_of(i: int) -> float:
            if i not in spacing:
                trees[i] = cKDTree(pts[i])
                spacing[i] = point_spacing_m(pts[i], 50, trees[i])
            return spacing[i]

        for i, j in zip(*np.nonzero(np.triu(~(apart_ub | apart_ub.T), 1)), strict=True):
            if root(i) == root(j) or splits_a_pair(root(i), root(j)):
                continue
            s = float(max(spacing_of(i), spacing_of(j)))
            reach = contact * s
            if np.any(lo[i] > hi[j] + reach) or np.any(lo[j] > hi[i] + reach):
                continue  # apart by the measured spacings
            boxes = ((lo[i], hi[i]), (lo[j], hi[j]))
            if surfaces_continue(pts[i], pts[j], params, s, (trees[i], trees[j]), boxes):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


@dataclass(frozen=True, eq=False)
class SegmentObservation:
    """One segmented leaf of a view, in the world frame (input of :meth:`FusedModel.integrate`)."""

    leaf_id: int
    normal: np.ndarray
    offset_m: float
    centroid_m: np.ndarray
    points_m: np.ndarray


def _join(observations: list[SegmentObservation], idx: list[int]) -> SegmentObservation:
    """One observation of the segments ``idx`` (one leaf): their points, their union's plane
    (oriented as the first segment's normal) and the first segment's id."""
    from plantnbv.planner.segmentation import planes_from_moments

    first = observations[idx[0]]
    if len(idx) == 1:
        return first
    pts = np.concatenate([observations[i].points_m for i in idx])
    n, _, c, _ = planes_from_moments(_moments(pts)[None])
    nn = n[0] if n[0] @ first.normal >= 0 else -n[0]
    return SegmentObservation(first.leaf_id, nn, float(-nn @ c[0]), c[0], pts)


def _plane_arrays(tracks: list[TrackedLeaf]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normals (T, 3), offsets (T,) and centroids (T, 3) of the tracks' current planes."""
    _refresh_planes(tracks)
    planes = [t.plane() for t in tracks]
    return (
        np.array([pl[0] for pl in planes]),
        np.array([pl[1] for pl in planes]),
        np.array([pl[2] for pl in planes]),
    )


def _compatible_pairs(
    tracks: list[TrackedLeaf], observations: list[SegmentObservation], params: FusionParams
) -> np.ndarray:
    """(O, T) mask: segment ``o`` may be track ``t`` (normals within ``match_angle_deg``, the
    segment's centroid within ``match_dist_m`` of the track's plane)."""
    n_t, d_t, _ = _plane_arrays(tracks)
    n_o = np.array([o.normal for o in observations], dtype=float)
    c_o = np.array([o.centroid_m for o in observations], dtype=float)
    cos = np.abs(_outer_dots(n_t, n_o))
    dist = np.abs(_outer_dots(n_t, c_o) + d_t)
    return (cos >= np.cos(np.radians(params.match_angle_deg))) & (dist <= params.match_dist_m)


def _coplanar_pairs(
    tracks: list[TrackedLeaf], big_of: np.ndarray, small_of: np.ndarray, params: FusionParams
) -> np.ndarray:
    """:func:`_coplanar` of the pairs ``(tracks[big_of[k]], tracks[small_of[k]])`` (a mask)."""
    used = np.unique(np.concatenate([big_of, small_of]))
    n_u, d_u, c_u = _plane_arrays([tracks[k] for k in used])
    n, d, c = (np.zeros((len(tracks),) + x.shape[1:]) for x in (n_u, d_u, c_u))
    n[used], d[used], c[used] = n_u, d_u, c_u
    a, b = big_of, small_of
    cos = np.abs(_row_dots(n[a], n[b]))
    far_ab = np.abs(_row_dots(n[a], c[b]) + d[a]) > params.match_dist_m
    far_ba = np.abs(_row_dots(n[b], c[a]) + d[b]) > params.match_dist_m
    return ~(cos < np.cos(np.radians(params.match_angle_deg))) & ~far_ab & ~far_ba


def _coplanar(big: TrackedLeaf, small: TrackedLeaf, params: FusionParams) -> bool:
    """The two tracks' normals agree within ``match_angle_deg`` and each centroid lies within
    ``match_dist_m`` of the other's plane."""
    n, d, c = big.plane()
    ns, ds, cs = small.plane()
    if abs(float(n @ ns)) < np.cos(np.radians(params.match_angle_deg)):
        return False
    return not (
        abs(float(n @ cs + d)) > params.match_dist_m
        or abs(float(ns @ c + ds)) > params.match_dist_m
    )


@dataclass
class FusedModel:
    """Tracked leaves and the served regions of one plant across views."""

    params: FusionParams = field(default_factory=FusionParams)
    tracks: dict[int, TrackedLeaf] = field(default_factory=dict)
    n_views: int = 0
    splits: list[tuple[int, tuple[int, ...]]] = field(default_factory=list)
    evicted: int = 0
    _next_id: int = 1

    def live_tracks(self) -> list[TrackedLeaf]:
        """Tracks not replaced by a split."""
        return [t for t in self.tracks.values() if t.alive]

    @property
    def leaf_count(self) -> int:
        """Fused leaf count: live tracks of at least ``min_track_area_m2``."""
        return sum(1 for t in self.live_tracks() if t.area_m2 >= self.params.min_track_area_m2)

    def seen_enough(self, track_id: int) -> bool:
        """The track was targeted and its last view added less than ``seen_enough_gain``."""
        t = self.tracks.get(track_id)
        return bool(t and t.targeted > 0 and t.last_gain < self.params.seen_enough_gain)

    def _new_track(self, obs: SegmentObservation, view: int, split_from: int = -1) -> TrackedLeaf:
        u, v = _basis(obs.normal)
        t = TrackedLeaf(
            track_id=self._next_id,
            origin_m=obs.centroid_m.copy(),
            u=u,
            v=v,
            moments=_moments(obs.points_m),
            cells=np.zeros(0, np.int64),
            cell_m=self.params.cell_m,
            views=[view],
            split_from=split_from,
        )
        t.cells = t.cells_of(obs.points_m)
        self.tracks[t.track_id] = t
        self._next_id += 1
        return t

    def integrate(
        self,
        observations: list[SegmentObservation],
        separated: Collection[tuple[int, int]] = (),
    ) -> dict[int, int]:
        """Add one view's segments; returns ``{leaf_id: track_id}``.

        Args:
            observations: the view's segments (world frame).
            separated: pairs of leaf ids that a jump-edge curtain separates in this view (the
                occlusion regions' ``leaf_ids``); they are never joined as one leaf.
        """
        groups = group_continuous(observations, self.params, separated)
        joined = [_join(observations, g) for g in groups]
        out = self._integrate_leaves(joined)
        for g, o in zip(groups, joined, strict=True):
            for i in g:
                out[observations[i].leaf_id] = out[o.leaf_id]
        return out

    def _integrate_leaves(self, observations: list[SegmentObservation]) -> dict[int, int]:
        p = self.params
        view = self.n_views
        self.n_views += 1
        live = self.live_tracks()
        # Overlap of each segment with each compatible track: |cells(seg) ∩ cells(track)|.
        cov: dict[tuple[int, int], tuple[int, np.ndarray]] = {}
        by_track: dict[int, list[tuple[int, int]]] = {}
        if live and observations:
            compatible = _compatible_pairs(live, observations, p)
            for o, row in zip(observations, compatible, strict=True):
                for k in np.flatnonzero(row).tolist():
                    t = live[k]
                    c = t.cells_of(o.points_m)
                    n = int(np.count_nonzero(_found_in(t.cells, c)))
                    cov[(o.leaf_id, t.track_id)] = (n, c)
        for (lid, tid), (n, _) in cov.items():
            by_track.setdefault(tid, []).append((lid, n))
        first = {}
        for o in observations:
            first.setdefault(o.leaf_id, o)
        assignment: dict[int, int] = {}
        # Splits: a track covered substantially by two or more segments.
        for t in live:
            parts = [
                (lid, n)
                for lid, n in by_track.get(t.track_id, [])
                if n >= p.split_overlap * max(len(t.cells), 1)
            ]
            if len(parts) >= 2:
                t.alive = False
                new_ids = []
                for lid, _ in sorted(parts):
                    nt = self._new_track(first[lid], view, split_from=t.track_id)
                    nt.targeted = t.targeted
                    nt.last_gain = float("inf")
                    assignment[lid] = nt.track_id
                    new_ids.append(nt.track_id)
                self.splits.append((t.track_id, tuple(new_ids)))
        # Matches: best overlapping live track per remaining segment (in the tracks' order).
        order = {t.track_id: k for k, t in enumerate(live)}
        candidates: dict[int, list[int]] = {}
        for lid, tid in cov:
            candidates.setdefault(lid, []).append(tid)
        for o in observations:
            if o.leaf_id in assignment:
                continue
            best, best_share, best_cells = None, 0.0, None
            for tid in sorted(candidates.get(o.leaf_id, []), key=order.__getitem__):
                t = self.tracks[tid]
                if not t.alive:
                    continue
                n, c = cov[(o.leaf_id, tid)]
                # Overlap of the smaller support: a leaf first seen in part, then whole, is
                # one leaf (the part lies inside the whole, on the same plane).
                share = n / max(min(len(c), len(t.cells)), 1)
                if share > best_share:
                    best, best_share, best_cells = t, share, c
            if best is not None and best_share >= p.match_overlap:
                assert best_cells is not None
                old = best.area_m2
                best.cells = _union_sorted(best.cells, best_cells)
                best.moments = best.moments + _moments(o.points_m)
                best.views.append(view)
                best.last_gain = (best.area_m2 - old) / old if old > 0 else float("inf")
                assignment[o.leaf_id] = best.track_id
            else:
                assignment[o.leaf_id] = self._new_track(o, view).track_id
        merged = self._merge_duplicates(view)
        for lid, tid in assignment.items():
            assignment[lid] = merged.get(tid, tid)
        self._evict()
        return assignment

    def cell_centres(self, t: TrackedLeaf) -> np.ndarray:
        """World coordinates of the centres of a track's observed cells (N, 3) [m]."""
        i = t.cells // (1 << 21) - _OFF
        j = t.cells % (1 << 21) - _OFF
        return (
            t.origin_m
            + ((i + 0.5) * t.cell_m)[:, None] * t.u
            + ((j + 0.5) * t.cell_m)[:, None] * t.v
        )

    def _merge_duplicates(self, view: int) -> dict[int, int]:
        """Join live tracks that are one leaf: coplanar, and the smaller's observed surface lies
        on the larger's (a share ``match_overlap`` of its cells), never seen apart in one view
        (two segments of one view are two leaves by the segmentation's evidence).

        Returns ``{removed track id: surviving track id}``.
        """
        p = self.params
        out: dict[int, int] = {}
        live = sorted(self.live_tracks(), key=lambda t: -len(t.cells))
        m = len(live)
        if m < 2:
            return out
        # Coplanarity and shared views of every pair as they stand now; a track that absorbs
        # another ("changed") is tested again pair by pair.
        member = np.zeros((m, 1 + max(max(t.views, default=0) for t in live)), dtype=np.int64)
        for k, t in enumerate(live):
            member[k, t.views] = 1
        big_of, small_of = np.nonzero(np.triu((member @ member.T) == 0, 1))
        candidate = np.zeros((m, m), dtype=bool)
        if len(big_of):
            candidate[big_of, small_of] = _coplanar_pairs(live, big_of, small_of, p)
        view_sets = [set(t.views) for t in live]
        bigs_of: dict[int, list[int]] = {}
        for s, k in zip(*np.nonzero(candidate.T), strict=True):
            bigs_of.setdefault(int(s), []).append(int(k))
        changed: set[int] = set()
        for s in range(m - 1, 0, -1):
            small = live[s]
            if s in changed:
                bigs = list(range(s))
            elif changed:
                bigs = sorted(set(bigs_of.get(s, [])) | {k for k in changed if k < s})
            elif s in bigs_of:
                bigs = bigs_of[s]
            else:
                continue
            for k in bigs:
                big = live[k]
                if not big.alive or big is small or view_sets[k] & view_sets[s]:
                    continue
                if (k in changed or s in changed) and not _coplanar(big, small, p):
                    continue
                on_big = big.cells_of(self.cell_centres(small))
                n_on = int(np.count_nonzero(_found_in(big.cells, on_big)))
                if n_on < p.match_overlap * max(len(small.cells), 1):
                    continue
                big.cells = _union_sorted(big.cells, on_big)
                big.moments = big.moments + small.moments
                view_sets[k] = view_sets[k] | view_sets[s]
                big.views = sorted(view_sets[k])
                big.targeted += small.targeted
                big.ambiguous = big.ambiguous or small.ambiguous
                del self.tracks[small.track_id]
                small.alive = False
                out[small.track_id] = big.track_id
                changed.add(k)
                break
        return out

    def _evict(self) -> None:
        """Keep at most ``max_tracks`` tracks: replaced (split) ones go first, then the weakest.

        The weakest track has the least observed area, then the fewest views, then the oldest
        last view: the least evidence of being a leaf. A targeted track is evicted last.
        """
        excess = len(self.tracks) - self.params.max_tracks
        if excess <= 0:
            return
        order = sorted(
            self.tracks.values(),
            key=lambda t: (t.alive, t.targeted > 0, len(t.cells), len(t.views), t.views[-1]),
        )
        for t in order[:excess]:
            del self.tracks[t.track_id]
        self.evicted += excess

    def summary(self) -> list[dict]:
        """Per live track: id, area, normal, centroid, views (JSON-friendly)."""
        out = []
        for t in self.live_tracks():
            n, d, c = t.plane()
            out.append(
                {
                    "track_id": t.track_id,
                    "area_m2": t.area_m2,
                    "normal": n.tolist(),
                    "offset_m": d,
                    "centroid_m": c.tolist(),
                    "views": list(t.views),
                    "split_from": t.split_from,
                }
            )
        return out
