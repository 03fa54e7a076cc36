"""Leaves as planes on the organized ToF cloud (paper Sec. 2.1; docs/planner.md, "Algorithm").

Pipeline, over the 200×200 grid (the per-pixel loops compiled: :mod:`plantnbv.planner.kernels`):

1. **Usable pixels**: VALID, finite depth, and none of ``exclude_flags`` (jump edge, out of box,
   low amplitude, saturated). Jump-edge pixels are never part of a leaf; they are the NBV signal.
2. **Light smoothing** of the depth by normalized convolution (Knutsson & Westin, "Normalized and
   differential convolution", CVPR 1993): ``z_s = G*(w·z) / G*w`` with ``w`` the usable mask, so
   excluded pixels neither contribute nor get smeared into leaves.
3. **Normals from the grid**: the cross product of the central differences of the smoothed
   points along rows and columns (Holz et al., "Real-time plane segmentation using RGB-D
   cameras", RoboCup 2011, use the same neighbour cross products on organized clouds), oriented
   towards the camera (``n·p < 0``).
4. **Region growing** as connected components of the 4-neighbour graph whose edges join pixels
   with compatible normals (angle below ``normal_angle_deg``) and point-to-plane distances below
   ``point_plane_dist_m`` in both directions (the smoothness constraint of Rabbani et al.,
   "Segmentation of point clouds using smoothness constraint", ISPRS 2006).
5. **Plane refit** per region from its moments: the normal is the eigenvector of the smallest
   eigenvalue of the covariance (total least squares; Pearson 1901), RMS residual √λ_min.
6. **Merging of regions on one plane**: regions that are adjacent in the image (also across up
   to ``merge_gap_px`` excluded pixels) are merged greedily, best pair first, when their normals
   agree within ``merge_angle_deg`` and the plane fitted to their union has an RMS residual below
   ``merge_dist_m`` (a small region whose own normal is unreliable merges when its points lie
   within ``merge_dist_m/2`` of the larger region's plane). This is the paper's rule: prefer
   merging two leaves to splitting one — unless there is evidence of two: **split on
   evidence**, two regions that meet across a jump-edge curtain whose two sides' local planes
   differ there by more than ``split_noise_sigmas`` times the measured depth noise are never
   merged (:func:`curtain_step`, :func:`merge_regions`).
7. **Border filling**: unlabelled usable pixels next to a leaf join it when within
   ``fill_dist_m`` of its plane (they lacked a normal because a neighbour was excluded).
8. **Per leaf**: normal, offset, centroid, area (sum of pixel footprints), pixel count, RMS
   residual and the 3-D outline.

Pixel footprint on a plane with normal n: for rays ``r`` scaled to z = 1 (as
:func:`plantnbv.common.geometry.pixel_rays` returns them) the point is ``p = z·r`` and the area
element is ``dA = z² ‖r_u × r_v‖ / |n·r|`` (the solid-angle element ρ²dΩ = z²‖r‖³‖r̂_u×r̂_v‖
divided by the cosine of incidence |n·r̂|); without distortion ``‖r_u × r_v‖ = 1/(fx·fy)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from plantnbv.common.frames import inf_to_nan
from plantnbv.common.geometry import pixel_rays
from plantnbv.planner import kernels
from plantnbv.planner.config import SegmentationParams
from plantnbv.planner.errors import PlannerInputError

VALID = 1
JUMP_EDGE = 2
OUT_OF_BOX = 4


@dataclass(frozen=True, eq=False)
class LeafFit:
    """The plane fit of one leaf, the fields a leaf has in any frame (camera or world).

    Attributes:
        id: label in ``labels`` (1..).
        normal: unit plane normal, oriented towards the camera (``normal·centroid < 0``).
        offset_m: ``d`` of the plane ``normal·x + d = 0`` [m].
        centroid_m: mean of the leaf's points [m].
        area_m2: observed area, the sum of its pixel footprints [m²].
        n_pixels: pixels in the segment.
        rms_m: RMS point-to-plane residual [m].
    """

    id: int
    normal: np.ndarray
    offset_m: float
    centroid_m: np.ndarray
    area_m2: float
    n_pixels: int
    rms_m: float


@dataclass(frozen=True, eq=False)
class LeafPlane(LeafFit):
    """One segmented leaf, in the camera frame of its frame (the :class:`LeafFit` fields, and:).

    Attributes:
        outline_m: (N, 3) boundary points ordered by angle about the centroid in the plane [m].
    """

    outline_m: np.ndarray


@dataclass(eq=False)
class SegmentationResult:
    """Output of :func:`segment_leaves` (camera frame).

    Attributes:
        labels: (H, W) uint16 leaf id per pixel, 0 = none.
        leaves: the leaves, ``leaves[i].id == i + 1``, largest first.
        points_m: (H, W, 3) measured points (NaN where depth is invalid) [m].
        usable: (H, W) pixels that were candidates for leaves.
        normals: (H, W, 3) per-pixel normals (NaN where none).
    """

    labels: np.ndarray
    leaves: list[LeafPlane]
    points_m: np.ndarray
    usable: np.ndarray
    normals: np.ndarray = field(repr=False)


def check_frame_arrays(depth_m, flags, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate and convert the arrays every planner stage reads.

    Raises:
        PlannerInputError: wrong dimensions, mismatching shapes or a bad K.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.shape[0] < 8 or depth.shape[1] < 8:
        raise PlannerInputError(
            f"depth_m must be an (H, W) image with H, W >= 8, got {depth.shape}"
        )
    fl = np.asarray(flags)
    if fl.shape != depth.shape:
        raise PlannerInputError(f"flags shape {fl.shape} does not match depth_m {depth.shape}")
    if not np.issubdtype(fl.dtype, np.integer):
        raise PlannerInputError(f"flags must be an integer bitmask, got dtype {fl.dtype}")
    Km = np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3) or not np.all(np.isfinite(Km)) or Km[0, 0] <= 0 or Km[1, 1] <= 0:
        raise PlannerInputError(f"K must be a finite 3x3 pinhole matrix, got {Km.tolist()}")
    return inf_to_nan(depth.astype(np.float64)), fl.astype(np.uint8), Km


@functools.lru_cache(maxsize=8)
def _gauss_weights32(sigma_px: float) -> np.ndarray:
    """The normalized Gaussian taps truncated at 2σ, in float32 (read-only, cached)."""
    r = max(int(np.ceil(2.0 * sigma_px)), 1)
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    w = (w / w.sum()).astype(np.float32)
    w.setflags(write=False)
    return w


def smooth_depth(depth: np.ndarray, usable: np.ndarray, sigma_px: float) -> np.ndarray:
    """Normalized-convolution Gaussian smoothing of ``depth`` over ``usable`` pixels only.

    The Gaussian is truncated at 2σ; outside the image counts as not usable (which the
    normalization makes exact). Computed in float32 (depth resolution far below the noise) with
    OpenCV's separable filter.

    Returns the smoothed depth (float32), NaN outside ``usable``.
    """
    if sigma_px <= 0:
        return np.where(usable, depth, np.nan).astype(np.float32)
    w = _gauss_weights32(float(sigma_px))
    usable = np.ascontiguousarray(usable, dtype=bool)
    num, den = kernels.masked_depth32(np.ascontiguousarray(depth, dtype=np.float64), usable)
    num = cv2.sepFilter2D(num, -1, w, w, borderType=cv2.BORDER_CONSTANT)
    den = cv2.sepFilter2D(den, -1, w, w, borderType=cv2.BORDER_CONSTANT)
    return kernels.normalized_depth(num, den, usable)


def planes_from_moments(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares planes from moment rows (see :func:`_moments`).

    In closed form (:func:`plantnbv.planner.kernels.plane_fits`); rows whose smallest
    eigenvalue is (nearly) double, where the closed form's vector is ill-determined, go through
    LAPACK's symmetric eigen-decomposition.

    Returns:
        normals (R, 3) oriented towards the origin, offsets (R,), centroids (R, 3), rms (R,).
    """
    m = np.ascontiguousarray(m, dtype=np.float64)
    n, d, c, rms, ok = kernels.plane_fits(m)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        cov, cb = kernels.plane_covariances(m[bad])
        w, v = np.linalg.eigh(cov)
        n[bad], d[bad], rms[bad] = kernels.orient_planes(w, v, cb)
    return n, d, c, rms


def _plane_of(m: list[float]) -> tuple[list[float], float, list[float], float]:
    """:func:`planes_from_moments` for one moment row: (normal, offset, centroid, rms)."""
    n, d, c, rms = planes_from_moments(np.array([m], dtype=np.float64))
    return n[0].tolist(), float(d[0]), c[0].tolist(), float(rms[0])


def _rms_about(m: list[float], n: list[float], d: float) -> float:
    """RMS distance of a region's points (moment row ``m``) to the plane ``n·x + d = 0``."""
    c0, sx, sy, sz, xx, xy, xz, yy, yz, zz = m
    cnt = max(c0, 1.0)
    a, b, c = n
    quad = a * a * xx + b * b * yy + c * c * zz + 2.0 * (a * b * xy + a * c * xz + b * c * yz)
    msq = (quad + 2.0 * d * (a * sx + b * sy + c * sz)) / cnt + d * d
    return math.sqrt(max(msq, 0.0))


def _find(parent: list[int], a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        parent[a], a = root, parent[a]
    return root


def spread_labels(labels: np.ndarray, through: np.ndarray, steps: int) -> np.ndarray:
    """Grow every label ``steps`` times into unlabelled 8-neighbours inside ``through``.

    Fronts advance together, so each reached pixel takes (up to ties, which the larger label
    wins) the label nearest to it in chessboard steps through ``through``: a geodesic Voronoi
    partition of the gaps between regions, limited to ``steps``
    (:func:`plantnbv.planner.kernels.spread_labels`).

    Returns the grown labels (int32).
    """
    return kernels.spread_labels(
        np.ascontiguousarray(labels, dtype=np.int32), np.ascontiguousarray(through, dtype=bool),
        int(steps),
    )  # fmt: skip


def meeting_pixels(spread: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where two grown labels touch (8-neighbours): pair codes and the two pixels' flat indices.

    Returns:
        ``(code, idx_p, idx_q)``: one entry per touching pixel pair (in no particular order),
        ``code = lo·(L+1) + hi`` of the two labels (``lo < hi``, ``L`` the largest label),
        ``idx_p`` / ``idx_q`` the flat indices of the pixel of label ``lo`` / ``hi``
        (:func:`plantnbv.planner.kernels.meeting_pixels`).
    """
    return kernels.meeting_pixels(np.ascontiguousarray(spread, dtype=np.int32))


@dataclass(frozen=True)
class CurtainStep:
    """The depth step across a jump-edge curtain between two regions (camera frame).

    Attributes:
        step_m: median over the curtain pixels of the depth difference of the two sides' local
            planes, extrapolated along the curtain pixels' rays [m].
        noise_m: the depth noise there: robust σ of the sides' residuals (1.4826 × MAD) [m].
        z_score: median over the curtain pixels of the step divided by the noise combined with
            the two planes' own prediction errors (large errors when a side is a sliver, whose
            tilt is undetermined) [-].
        n_a, n_b: points in each side's local fit.
        angle_deg: angle between the two local planes [deg].
    """

    step_m: float
    noise_m: float
    z_score: float
    n_a: int
    n_b: int
    angle_deg: float = float("nan")


_MAX_SIDE_POINTS = 300


def curtain_step(
    pts_a: np.ndarray, pts_b: np.ndarray, curtain_rays: np.ndarray
) -> CurtainStep | None:
    """How far apart two surfaces are across a curtain, against the depth noise.

    Each side's points next to the curtain get their own plane (a local fit, so a curved leaf is
    approximated by its tangent planes on both sides, which meet at the curtain); both planes are
    extrapolated along the rays of the curtain pixels and their depths compared there. On one
    leaf (noise, a false jump-edge line, a bend) the two local planes agree at the curtain to
    within the noise; on two stacked leaves they differ by the gap between them. The noise is
    measured, not assumed: the robust spread of the sides' residuals (ToF noise grows with
    distance and falls with amplitude; the residuals carry both), combined with the planes'
    least-squares prediction errors at the curtain (``σ² rᵀ(AᵀA)⁻¹ r``).

    Args:
        pts_a, pts_b: (N, 3) camera-frame points of the two sides next to the curtain [m].
        curtain_rays: (M, 3) rays (any scale, z > 0) of the curtain pixels between them.

    Returns:
        The step and its z-score, or None when a side has fewer than 10 usable points.
    """
    found, step_m, noise_m, z_score, n_a, n_b, angle_deg = kernels.curtain_fit(
        np.ascontiguousarray(pts_a, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(pts_b, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(curtain_rays, dtype=np.float64).reshape(-1, 3),
        _MAX_SIDE_POINTS,
    )
    if not found:
        return None
    return CurtainStep(step_m, noise_m, z_score, n_a, n_b, angle_deg)


@dataclass
class _Curtains:
    """Meeting pixels of pairs of regions, for the split test (flat indices into the crop)."""

    code: np.ndarray  # pair code per meeting pixel pair (sorted)
    idx_p: np.ndarray
    idx_q: np.ndarray
    n_labels: int  # L in code = lo·L + hi
    jump: np.ndarray  # (H, W) jump-edge mask
    pts: np.ndarray  # (H, W, 3) points
    labels: np.ndarray  # (H, W) region labels before merging
    band_px: int
    min_curtain_px: int

    @functools.cached_property
    def _images(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contiguous jump mask and labels, and the points (the kernel's types), once per merge.

        The points stay a view when they are float64 (the crop of the frame's points): the
        kernel reads a few thousand of them, a copy would touch all.
        """
        return (
            np.ascontiguousarray(self.jump, dtype=bool),
            np.ascontiguousarray(self.labels, dtype=np.int32),
            np.asarray(self.pts, dtype=np.float64),
        )

    def step(self, a: int, b: int) -> CurtainStep | None:
        """The step across the jump-edge curtain between regions ``a < b`` (None: no curtain)."""
        return self._step_over(a, b, self._images[0])

    @functools.cached_property
    def _measured(self) -> np.ndarray:
        """Pixels with a finite point: where two regions touch without a curtain between."""
        return np.ascontiguousarray(np.isfinite(self.pts[..., 2]))

    def contact_step(self, a: int, b: int) -> CurtainStep | None:
        """The step where regions ``a < b`` meet, over all their measured meeting pixels
        (a curtain or direct contact; None: they do not meet on enough pixels)."""
        return self._step_over(a, b, self._measured)

    def _step_over(self, a: int, b: int, line: np.ndarray) -> CurtainStep | None:
        """The step between regions ``a < b`` measured at their meeting pixels in ``line``."""
        code = a * self.n_labels + b
        lo, hi = np.searchsorted(self.code, [code, code + 1])
        if hi <= lo:
            return None
        # A few dozen line pixels along it describe the step; the sides are the pixels of
        # each region within band_px of them.
        _, labels, pts = self._images
        found, side_a, side_b, curtain = kernels.curtain_sides(
            self.idx_p, self.idx_q, int(lo), int(hi), line, labels, pts, self.band_px, a, b,
            self.min_curtain_px, _MAX_CURTAIN_SAMPLES,
        )  # fmt: skip
        if not found:
            return None
        return curtain_step(side_a, side_b, curtain)


_MAX_CURTAIN_SAMPLES = 40


def merge_regions(
    labels: np.ndarray,
    mom: np.ndarray,
    params: SegmentationParams,
    passable: np.ndarray | None = None,
    split_hints: np.ndarray | None = None,
    jump: np.ndarray | None = None,
    points_m: np.ndarray | None = None,
) -> np.ndarray:
    """Greedy merge of adjacent coplanar regions, best pair first, unless evidence splits them.

    Two regions merge when they are adjacent (each grown ``merge_gap_px + normal_step_px``
    steps through the ``passable`` pixels, :func:`spread_labels`, and the grown areas touch: so
    regions on both sides of a jump-edge curtain are adjacent, regions with background between
    them are not, as after an NBV move that separates two merged leaves), their normals agree within ``merge_angle_deg`` and the plane through their union
    has an RMS residual of at most ``merge_dist_m`` (moments are additive, so the union's plane
    is exact and cheap). This is the paper's permissive rule (two leaves merged rather than one
    split), and it alone merges two nearly parallel stacked leaves.

    **Split on evidence** (with ``jump`` and ``points_m``, when ``split_on_evidence``): two
    regions that meet across a jump-edge curtain (at least ``split_min_curtain_px`` curtain
    pixels, and most of the pixels where they meet) are two leaves when their surfaces differ
    across the curtain by more than ``split_noise_sigmas`` times the depth noise
    (:func:`curtain_step`: local planes of both sides within ``split_band_px`` of the curtain,
    extrapolated to it; the noise estimated from the same fits). The pair is then never merged,
    not even through a third region (a cannot-link constraint). This holds in any view. One leaf
    split by noise or crossed by a false jump-edge line has no step at the curtain and merges.

    ``split_hints`` ((k, 3) camera-frame points) are the pivots of ambiguity regions that earlier
    views of this plant found. Near such a pivot (within ``split_hint_radius_m`` of both
    centroids) two large regions whose union plane is tilted away from *both* of their own
    planes by more than ``merge_angle_deg`` are not merged either.

    Returns:
        A map old label -> representative label (indexable by the label image).
    """
    n_labels = mom.shape[0]
    # Before filling, a band of normal_step_px pixels lacks normals on each side of a curtain.
    gap = params.merge_gap_px + params.normal_step_px
    through = np.ones(labels.shape, bool) if passable is None else passable
    jump_flat = np.zeros(labels.size, bool) if jump is None else np.ascontiguousarray(jump).ravel()
    code, idx_p, idx_q, L, pair_a, pair_b, n_jump, joint = kernels.region_pairs(
        np.ascontiguousarray(labels, dtype=np.int32), np.ascontiguousarray(through, dtype=bool),
        int(gap), jump_flat, np.ascontiguousarray(mom, dtype=np.float64),
    )  # fmt: skip
    if len(code) == 0:
        return np.arange(n_labels)
    curtains = None
    if params.split_on_evidence and jump is not None and points_m is not None:
        curtains = _Curtains(
            code, idx_p, idx_q, L, jump, points_m, labels, params.split_band_px,
            params.split_min_curtain_px,
        )  # fmt: skip
    cos_thr = float(np.cos(np.radians(params.merge_angle_deg)))
    parent = list(range(n_labels))
    # The greedy loop runs on plain Python floats (moment rows as lists): per pair it does a few
    # dozen scalar operations, which NumPy would make slower.
    acc = mom.tolist()
    n0, d0, c0, _ = planes_from_moments(mom)
    planes = dict(enumerate(zip(n0.tolist(), d0.tolist(), c0.tolist(), strict=True)))
    _, _, _, jrms = planes_from_moments(joint)
    merged_into = [False] * n_labels
    fragment = max(3, params.min_leaf_pixels // 2)
    # Split on evidence, evaluated lazily: a pair that the plane test could merge and that meets
    # across a jump-edge curtain is a candidate; its step is measured only when the two groups
    # it belongs to are about to merge. A pair with a step is a cannot-link between the groups,
    # so it is never joined later through a third region (a bridge of mixed pixels) either.
    # Lazy and eager evaluation give the same merges (the links depend on the pair only).
    suspects: dict[int, list[int]] = {}
    if curtains is not None:
        count = mom[:, 0].tolist()
        sel = (n_jump >= params.split_min_curtain_px) & (jrms <= params.merge_dist_m)
        for a, b in zip(pair_a[sel].tolist(), pair_b[sel].tolist(), strict=True):
            if min(count[a], count[b]) >= fragment:
                suspects.setdefault(a, []).append(b)
                suspects.setdefault(b, []).append(a)
    members = {k: [k] for k in suspects}
    cannot: dict[int, set[int]] = {}
    stepped: set[tuple[int, int]] = set()

    def split_evidence(ra: int, rb: int) -> bool:
        """A step across a curtain between a suspect of group ``ra`` and one of ``rb``."""
        ma, mb = members.get(ra, ()), members.get(rb, ())
        if len(ma) > len(mb):
            (ra, ma), (rb, mb) = (rb, mb), (ra, ma)
        for x in ma:
            for y in suspects[x]:
                key = (min(x, y), max(x, y))
                if key in stepped or _find(parent, y) != rb:
                    continue
                stepped.add(key)
                st = curtains.step(*key)
                if st is not None and st.z_score > params.split_noise_sigmas:
                    cannot.setdefault(ra, set()).add(rb)
                    cannot.setdefault(rb, set()).add(ra)
                    return True
        return False

    pair_list = list(zip(pair_a.tolist(), pair_b.tolist(), strict=True))
    jrms_list = jrms.tolist()
    for i in np.argsort(jrms).tolist():
        if jrms_list[i] > params.merge_dist_m:
            break
        a, b = pair_list[i]
        ra, rb = _find(parent, a), _find(parent, b)
        if ra == rb or rb in cannot.get(ra, ()):
            continue
        if max(acc[ra][0], acc[rb][0]) < fragment:
            continue  # two fragments do not make a leaf; each may still join a larger region
        both = None
        union = None
        if merged_into[ra] or merged_into[rb]:
            both = [x + y for x, y in zip(acc[ra], acc[rb], strict=True)]
            union = _plane_of(both)
            if union[3] > params.merge_dist_m:
                continue
        (na, da, ca), (nb, db, cb) = planes[ra], planes[rb]
        if split_hints is not None and len(split_hints):
            both = both or [x + y for x, y in zip(acc[ra], acc[rb], strict=True)]
            union = union or _plane_of(both)
            if _hinted_split(
                split_hints, np.array([na, nb, union[0]]), np.array([ca, cb]), acc[ra][0],
                acc[rb][0], params,
            ):  # fmt: skip
                continue
        if abs(na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]) < cos_thr:
            # A small noisy region has an unreliable normal: it still merges when its points
            # lie on the larger region's plane.
            big_a = acc[ra][0] >= acc[rb][0]
            small_m = acc[rb] if big_a else acc[ra]
            nn, dd = (na, da) if big_a else (nb, db)
            if _rms_about(small_m, nn, dd) > params.merge_dist_m / 2:
                continue
        if suspects and (ra in members or rb in members) and split_evidence(ra, rb):
            continue
        parent[rb] = ra
        acc[ra] = both or [x + y for x, y in zip(acc[ra], acc[rb], strict=True)]
        merged_into[ra] = True
        planes[ra] = (union or _plane_of(acc[ra]))[:3]
        if rb in members:
            members.setdefault(ra, []).extend(members.pop(rb))
        _move_cannot_links(cannot, rb, ra)
    if params.crease_max_deg > 0 and curtains is not None:
        _merge_creases(params, curtains, pair_list, n0, mom[:, 0].tolist(), fragment, parent,
                       cannot)  # fmt: skip
    return np.array([_find(parent, k) for k in range(n_labels)])


def _merge_creases(params, curtains, pair_list, normals, count, fragment, parent, cannot):
    """Join adjacent regions whose surfaces meet where they touch (a fold or bend of one leaf).

    A leaf bent or folded along its midrib is two planes that the plane test keeps apart (their
    normals differ by more than ``merge_angle_deg``). Two leaves that touch in the image lie at
    different depths where they meet (an occlusion) or meet at a crease only by chance. So two
    regions, each at least a fragment, whose normals are within ``crease_max_deg`` and whose
    local planes agree where they meet (:meth:`_Curtains.contact_step` z-score at most
    ``split_noise_sigmas``) are one leaf.
    """
    cos_max = float(np.cos(np.radians(params.crease_max_deg)))
    cands = []
    for a, b in pair_list:
        if min(count[a], count[b]) < fragment:
            continue
        c = abs(float(normals[a] @ normals[b]))
        if c >= cos_max:
            cands.append((-c, a, b))
    cands.sort()
    for _, a, b in cands:
        ra, rb = _find(parent, a), _find(parent, b)
        if ra == rb or rb in cannot.get(ra, ()):
            continue
        st = curtains.contact_step(min(a, b), max(a, b))
        if st is None or not st.z_score <= params.split_noise_sigmas:
            continue
        parent[rb] = ra
        _move_cannot_links(cannot, rb, ra)


def _move_cannot_links(cannot: dict[int, set[int]], rb: int, ra: int) -> None:
    """Group ``rb`` joined group ``ra``: its cannot-links are now ``ra``'s."""
    for other in cannot.pop(rb, ()):
        cannot[other].discard(rb)
        cannot[other].add(ra)
        cannot.setdefault(ra, set()).add(other)


def _hinted_split(
    hints: np.ndarray, n: np.ndarray, c: np.ndarray, count_a: float, count_b: float, params
) -> bool:
    """True when a pair near an earlier ambiguity pivot is two tilted-apart planes (see merge).

    ``n`` holds the normals of the two regions and of their union, ``c`` their centroids.
    """
    if min(count_a, count_b) < params.min_leaf_pixels:
        return False
    near = np.linalg.norm(hints - c[0], axis=1) <= params.split_hint_radius_m
    near &= np.linalg.norm(hints - c[1], axis=1) <= params.split_hint_radius_m
    if not near.any():
        return False
    cos_thr = np.cos(np.radians(params.merge_angle_deg))
    return abs(float(n[2] @ n[0])) < cos_thr and abs(float(n[2] @ n[1])) < cos_thr


def _relabel(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Renumber labels so that ``keep`` (old ids, in order) become 1..len(keep); others 0."""
    lut = np.zeros(int(labels.max()) + 1, dtype=np.uint16)
    lut[keep] = np.arange(1, len(keep) + 1, dtype=np.uint16)
    return lut[labels]


def outlines(labels: np.ndarray, pts: np.ndarray, leaves_n, leaves_c) -> list[np.ndarray]:
    """3-D boundary points of every leaf, ordered by angle about its centroid in its plane."""
    lab = labels
    inner = np.zeros_like(lab, dtype=bool)
    inner[1:-1, 1:-1] = (
        (lab[1:-1, 1:-1] == lab[:-2, 1:-1])
        & (lab[1:-1, 1:-1] == lab[2:, 1:-1])
        & (lab[1:-1, 1:-1] == lab[1:-1, :-2])
        & (lab[1:-1, 1:-1] == lab[1:-1, 2:])
    )
    border = (lab > 0) & ~inner
    idx = np.flatnonzero(border)
    bl = lab.ravel()[idx]
    order = np.argsort(bl, kind="stable")
    idx, bl = idx[order], bl[order]
    starts = np.searchsorted(bl, np.arange(1, len(leaves_n) + 2))
    flat = pts.reshape(-1, 3)
    out = []
    for k, (n, c) in enumerate(zip(leaves_n, leaves_c, strict=True)):
        b = flat[idx[starts[k] : starts[k + 1]]]
        if len(b) == 0:
            out.append(np.zeros((0, 3)))
            continue
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        rel = b - c
        out.append(b[np.argsort(np.arctan2(rel @ v, rel @ u))])
    return out


def segment_leaves(
    depth_m: np.ndarray,
    flags: np.ndarray,
    K: np.ndarray,
    distortion=None,
    params: SegmentationParams | None = None,
    with_outlines: bool = True,
    split_hints: np.ndarray | None = None,
) -> SegmentationResult:
    """Segment leaves as planes on an organized ToF frame.

    Args:
        depth_m: (H, W) z-depth [m], NaN = invalid.
        flags: (H, W) uint8 PixelFlag bitmask from the edge filter.
        K: 3×3 camera matrix.
        distortion: Brown–Conrady ``[k1, k2, p1, p2, k3]`` or None.
        params: segmentation parameters (defaults prefer merging).
        with_outlines: compute each leaf's 3-D outline (skip for speed when unused).
        split_hints: (k, 3) camera-frame pivots of ambiguity regions found in earlier views
            (see :func:`merge_regions`), or None.

    Returns:
        :class:`SegmentationResult` in the camera frame; no leaves when nothing is usable.

    Raises:
        PlannerInputError: arrays of the wrong shape or type.
    """
    p = params or _default_params()
    depth, fl, Km = check_frame_arrays(depth_m, flags, K)
    H, W = depth.shape
    rays = pixel_rays(Km, distortion, H, W)
    # ``passable``: regions may be merged across these pixels (jump-edge curtains, unlabelled
    # plant pixels), not across background: see merge_regions.
    rays = np.ascontiguousarray(rays, dtype=np.float64)
    usable, passable, jump, n_usable, box, pts_full = kernels.frame_masks(
        depth, np.ascontiguousarray(fl), rays, int(p.exclude_flags), VALID, OUT_OF_BOX,
        JUMP_EDGE,
    )  # fmt: skip
    if n_usable < p.min_leaf_pixels:
        labels_full = np.zeros((H, W), np.uint16)
        normals_full = np.full((H, W, 3), np.nan)
        return SegmentationResult(labels_full, [], pts_full, usable, normals_full)
    # Work on the bounding box of the usable pixels (the box filter leaves the plant only).
    m = p.normal_step_px + 1
    r0, r1 = max(box[0] - m, 0), min(box[1] + m + 1, H)
    c0, c1 = max(box[2] - m, 0), min(box[3] + m + 1, W)
    crop = kernels.crop_images(depth, rays, usable, passable, jump, r0, r1, c0, c1)
    pts = pts_full[r0:r1, c0:c1]
    lab, keep, (nx, ny, nz), fits = _segment_crop(
        crop, pts, rays, _jacobian_of(rays), (r0, c0), p, split_hints
    )
    labels_full, normals_full = kernels.frame_outputs(lab, keep, nx, ny, nz, r0, c0, H, W)
    if not len(keep):
        return SegmentationResult(labels_full, [], pts_full, usable, normals_full)
    nrm, off, cen, area, count, rms = fits
    lines = (
        outlines(labels_full[r0:r1, c0:c1], pts, nrm[keep], cen[keep])
        if with_outlines
        else [np.zeros((0, 3))] * len(keep)
    )
    off_l, area_l, count_l, rms_l = off.tolist(), area.tolist(), count.tolist(), rms.tolist()
    leaves = [
        LeafPlane(
            id=new_id,
            normal=nrm[old].copy(),
            offset_m=off_l[old],
            centroid_m=cen[old].copy(),
            area_m2=area_l[old],
            n_pixels=int(count_l[old]),
            rms_m=rms_l[old],
            outline_m=line,
        )
        for new_id, (old, line) in enumerate(zip(keep.tolist(), lines, strict=True), start=1)
    ]
    return SegmentationResult(labels_full, leaves, pts_full, usable, normals_full)


@functools.lru_cache(maxsize=1)
def _default_params() -> SegmentationParams:
    """The default parameters, built (and validated) once: they are frozen."""
    return SegmentationParams()


def _segment_crop(crop, pts, rays, jac, origin, p: SegmentationParams, split_hints):
    """Segmentation of the crop images (:func:`plantnbv.planner.kernels.crop_images`) of a
    frame with ``rays`` and ray Jacobian ``jac``, the crop starting at ``origin`` (row, col).

    Returns:
        ``(labels, keep, (nx, ny, nz), fits)``: the crop's int32 labels, the labels kept as
        leaves (int64, in leaf order), the float32 normal images, and per label the plane fits
        ``(normals, offsets, centroids, areas, counts, rms)`` (None without regions).
    """
    Z, X, Y, rx32, ry32, usable, passable, jump = crop
    # Smoothing, normals and region growing. A normal needs its whole (2s+1)² window usable, so
    # that the differences never reach across an excluded jump-edge curtain into another
    # surface; regions are the connected components of the compatibility graph of 4-neighbours.
    zs = smooth_depth(Z, usable, p.smoothing_sigma_px)
    n_regions, nx, ny, nz, lab, mom = kernels.regions_and_moments(
        zs, usable, rx32, ry32, p.normal_step_px, float(np.cos(np.radians(p.normal_angle_deg))),
        p.point_plane_dist_m, max(3, p.min_leaf_pixels // 6), X, Y, Z, p.normal_support == "cross",
    )  # fmt: skip
    if n_regions == 0:
        return lab, np.zeros(0, np.int64), (nx, ny, nz), None

    # Plane refit per region (raw points) and merging of regions on one plane.
    rep = merge_regions(lab, mom, p, passable, split_hints, jump, pts)
    # Small leftovers (curtain-like bits at edges) are dropped before filling, so that they do
    # not capture the border pixels of a real leaf.
    lab, merged = kernels.apply_merge(
        lab, np.ascontiguousarray(rep, dtype=np.int64), mom, max(3, p.min_leaf_pixels // 2)
    )

    # Border filling: unlabelled usable pixels next to a leaf, on its plane.
    filled = _fill(lab, usable, X, Y, Z, p, merged)

    # Final planes (the merged moments plus the filled pixels'), area, size filter, order.
    mom = kernels.filled_moments(lab, filled, X, Y, Z, merged)
    n_lab = mom.shape[0]
    nrm, off, cen, rms = planes_from_moments(mom)
    n0, n1, n2 = np.ascontiguousarray(nrm.T)
    area = kernels.leaf_areas(
        filled, Z, rays, jac, origin[0], origin[1], n0, n1, n2,
        float(np.cos(np.radians(p.max_incidence_deg))), n_lab,
    )  # fmt: skip
    count = mom[:, 0]
    count_l, area_l = count.tolist(), area.tolist()
    keep_l = [
        k
        for k in range(1, n_lab)
        if count_l[k] >= p.min_leaf_pixels and area_l[k] >= p.min_leaf_area_m2
    ]
    keep_l.sort(key=lambda k: -count_l[k])  # stable: ties keep the label order
    keep = np.array(keep_l, dtype=np.int64)
    return filled, keep, (nx, ny, nz), (nrm, off, cen, area, count, rms)


_JAC_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _jacobian_of(rays: np.ndarray) -> np.ndarray:
    """``‖r_u × r_v‖`` per pixel of z = 1 rays (cached per rays array, which is itself cached)."""
    hit = _JAC_CACHE.get(id(rays))
    if hit is not None and hit[0] is rays:
        return hit[1]
    if len(_JAC_CACHE) > 8:
        _JAC_CACHE.clear()
    jac = _jacobian_uncached(rays)
    _JAC_CACHE[id(rays)] = (rays, jac)
    return jac


def _jacobian_uncached(rays: np.ndarray) -> np.ndarray:
    ru = np.gradient(rays, axis=1)
    rv = np.gradient(rays, axis=0)
    return np.linalg.norm(np.cross(ru, rv), axis=-1)


def _fill(lab: np.ndarray, usable, X, Y, Z, p: SegmentationParams, mom: np.ndarray) -> np.ndarray:
    """Border filling, one pixel ring per round, on the unlabelled usable pixels only.

    ``mom`` holds the moments of every label of ``lab`` (the planes the pixels are tested on).
    Each round an unlabelled pixel tries the largest and the smallest label among its
    8-neighbours and takes the one whose plane is nearer, if within ``fill_dist_m``
    (:func:`plantnbv.planner.kernels.fill_borders`).
    """
    if p.fill_iterations == 0 or lab.max() == 0:
        return lab
    nrm, off, _, _ = planes_from_moments(mom)
    n0, n1, n2 = (np.ascontiguousarray(nrm[:, i]) for i in range(3))
    out = np.ascontiguousarray(lab, dtype=np.int32).copy()
    kernels.fill_borders(
        out, np.ascontiguousarray(usable, dtype=bool), np.ascontiguousarray(X, dtype=np.float64),
        np.ascontiguousarray(Y, dtype=np.float64), np.ascontiguousarray(Z, dtype=np.float64),
        n0, n1, n2, np.ascontiguousarray(off), float(p.fill_dist_m), int(p.fill_iterations),
    )  # fmt: skip
    return out.astype(lab.dtype, copy=False)
