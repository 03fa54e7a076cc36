"""Jump-edge (mixed / flying pixel) detection on an organized ToF point cloud.

The angle test of Fuchs & May ("Calibration and registration for precise surface reconstruction
with Time-Of-Flight cameras", IJISTA 2008) and May et al. ("Three-dimensional mapping with
time-of-flight cameras", J. Field Robotics 26(11), 2009): for a pixel's point ``p_i`` and a
neighbour's point ``p_n`` whose pixel rays enclose the apex angle ``φ``, the angle of the triangle
(camera centre, ``p_i``, ``p_n``) at ``p_i`` is::

    ξ = atan2(‖p_n‖ sin φ, ‖p_i‖ − ‖p_n‖ cos φ)

A surface seen frontally gives ξ ≈ 90°; a surface seen at incidence θ gives ξ ≈ 90° ± θ. A
neighbour seen at a *grazing* angle (ξ < threshold: the neighbour is nearer, ``p_i`` lies behind
it along the ray; ξ > 180° − threshold: the neighbour is farther) marks a depth discontinuity.

The two base angles of the triangle add up to 180° − φ, so the test from ``p_i`` with
"ξ > 180° − ξ_th" and the test from ``p_n`` with "ξ < ξ_th" differ only by the apex angle φ
(≈ 0.2° between CamCube neighbours). We evaluate the test **once per pair, at the farther point**
(ξ_far < ξ_th), which makes it symmetric: a pair is either a jump or not, for both its pixels.

Which pixels of a discontinuity are flagged is the *aggregation* over neighbours (chosen by
measurement, see docs/edge.md, "Measured choice of aggregation, neighbourhood, threshold"):

* ``"any"``  — at least one grazing neighbour (the usual "max over neighbours" filter): flags the
  mixed pixel and also the pure pixels on both sides of it.
* ``"all"``  — every valid neighbour grazing ("min over neighbours"): flags only isolated points.
* ``"nearer"`` / ``"farther"`` — a grazing neighbour that is nearer / farther than ``p_i``.
* ``"both"`` — a grazing neighbour nearer *and* one farther: the point lies between the two
  surfaces of the step, which is exactly where a continuous-wave ToF camera puts a mixed pixel
  (its phase is the argument of the sum of the two surfaces' phasors).

``isolated`` additionally flags a point whose valid neighbours are *all* grazing (a lone flying
pixel in front of or behind a surface), and ``min_jump_m`` requires a minimum jump (measured along
the farther point's ray) for a pair to count as grazing, which keeps ToF phase noise on steep
surfaces from tripping the angle test. Pixels are only flagged here; nothing is deleted.

**Noise** (``noise_sigmas`` > 0). ToF depth noise grows as the amplitude falls (with the square
of the distance, and on dark leaves): a CamCube pixel at 0.45 m has about three times the noise
of one at 0.28 m. A fixed ``min_jump_m`` then lets the noise itself trip the angle test on plain
leaf surface: neighbours ~1.5 mm apart need only a ~7 mm range difference to look grazing, and
two pixels with 4 mm noise each differ by that in a fifth of the pairs. Those false flags are
scattered across the leaves of a far view, and each one takes a whole normal window out of the
planner's segmentation (docs/edge.md, "Noise"). The noise test asks a pair's step to exceed also
``noise_sigmas`` × √(σ_a² + σ_b²), with each pixel's σ measured from the frame
(:func:`depth_noise_from_amplitude`): a step the noise explains is not a jump.

**Steep surfaces** (``steep_ratio`` > 0). A surface seen at incidence θ > 90° − ξ_th is grazing
for the angle test although it has no depth discontinuity: every pixel of a leaf seen edge-on has
a nearer neighbour on one side and a farther one on the other, exactly like a mixed pixel. What
tells them apart is what lies *beyond* the neighbours: a steep surface continues the same slope
on both sides (its range changes by the same amount per pixel over several pixels), while at a
jump the two surfaces on either side are (much) less steep than the step between them. Along
each image axis through a pixel, with the range ``r`` averaged over the axis line and
:data:`STEEP_LINES` parallel lines on either side (the ToF noise on a grazing surface is as large
as its step per pixel), the slopes per pixel are

    inner = (r[+1] − r[−1]) / 2,   left = (r[−1] − r[−S]) / (S − 1),   right = (r[+S] − r[+1]) / (S − 1)

(S = :data:`STEEP_SPAN_PX`). The axis with the largest inner step (the depth gradient's, or
the one across an edge) decides: when its step is at least half the pair test's jump limit
(smaller steps are phase noise on a plain surface, or a lone flying pixel: those flags stay) and
left and right keep the inner slope's sign and at least ``steep_ratio`` of its size, the pixel
is a steep surface and loses its flag. Anything invalid (NaN) in that axis's stencil,
or outside the image, keeps the flag. At a jump J between two surfaces that are themselves
sloped by ``s`` per pixel, the flag goes only when ``s ≥ steep_ratio/(1 − steep_ratio) · J/2``
(≥ 5.4 mm per pixel for a 2 cm jump at the default 0.35, an incidence of ~82° at 0.2 m): such a
"jump" is the steep surfaces' own curtain.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from plantnbv.common.errors import GeometryError
from plantnbv.common.frames import inf_to_nan
from plantnbv.common.geometry import pixel_rays
from plantnbv.edge.errors import InputError

AGGREGATIONS = ("both", "any", "all", "nearer", "farther")

# Pixel offsets (drow, dcol) of the neighbour pairs; each unordered pair is visited once and the
# result is credited to both of its pixels. 4-neighbourhood: right, down; 8 adds the diagonals.
PAIRS_4 = ((0, 1), (1, 0))
PAIRS_8 = ((0, 1), (1, 0), (1, 1), (1, -1))
#: The steep-surface test's outer stencil reaches this many pixels either side of the pixel.
STEEP_SPAN_PX = 4
#: ... averaging the axis line with this many parallel lines on either side (noise).
STEEP_LINES = 2
# Per axis of the steep test: the parallel line offsets averaged with the axis line.
_STEEP_PERP = {(0, 1): (1, 0), (1, 0): (0, 1), (1, 1): (0, 1), (1, -1): (0, 1)}


@dataclass(frozen=True)
class JumpEdgeParams:
    """Parameters of the jump-edge angle test.

    Attributes:
        threshold_deg: grazing threshold ξ_th [deg]: a neighbour pair whose angle at the farther
            point is below ξ_th is a jump. A plane seen at incidence θ gives ξ ≈ 90° − θ, so planes
            up to 90° − ξ_th incidence stay unflagged.
        neighbourhood: 4 or 8 (pixel connectivity of the neighbours tested).
        aggregation: one of ``AGGREGATIONS`` (see the module docstring).
        min_jump_m: minimum jump ‖p_far‖ − ‖p_near‖ cos φ [m] (the step measured along the
            farther point's ray) for a pair to count as grazing (0 = off).
        isolated: also flag points that have grazing neighbours and no valid neighbour that is
            not grazing (a lone flying pixel).
        invalid_as_far: an invalid (NaN) neighbour inside the image counts as a grazing farther
            neighbour (no return behind the edge).
        steep_ratio: the steep-surface test (module docstring): the share of the inner slope
            that the slopes on both sides must keep for a flagged pixel to count as a steep
            surface and lose its flag, in (0, 1); 0 = off (the plain angle test).
        noise_sigmas: the noise test (module docstring, "Noise"): a pair's step must also
            exceed this many standard deviations of the difference of its two depths' noise,
            predicted per pixel from the amplitude (:func:`depth_noise_from_amplitude`);
            0 = off.
    """

    threshold_deg: float = 12.0  # measured choice, docs/edge.md ("System defaults")
    neighbourhood: int = 8  # measured choice, docs/edge.md ("System defaults")
    aggregation: str = "both"
    min_jump_m: float = 0.003  # measured choice, docs/edge.md ("System defaults")
    isolated: bool = True
    invalid_as_far: bool = False
    steep_ratio: float = 0.35  # measured choice, docs/edge.md ("Leaves seen edge-on")
    noise_sigmas: float = 3.0  # measured choice, docs/edge.md ("Noise")

    def __post_init__(self) -> None:
        if not (
            isinstance(self.threshold_deg, (int, float))
            and math.isfinite(self.threshold_deg)
            and 0.0 < self.threshold_deg < 90.0
        ):
            raise InputError(f"threshold_deg must be in (0, 90) degrees, got {self.threshold_deg}")
        if self.neighbourhood not in (4, 8):
            raise InputError(f"neighbourhood must be 4 or 8, got {self.neighbourhood}")
        if self.aggregation not in AGGREGATIONS:
            raise InputError(f"aggregation must be one of {AGGREGATIONS}, got {self.aggregation!r}")
        if not (
            isinstance(self.min_jump_m, (int, float))
            and math.isfinite(self.min_jump_m)
            and self.min_jump_m >= 0.0
        ):
            raise InputError(f"min_jump_m must be a finite value >= 0 m, got {self.min_jump_m}")
        if not (
            isinstance(self.steep_ratio, (int, float))
            and math.isfinite(self.steep_ratio)
            and 0.0 <= self.steep_ratio < 1.0
        ):
            raise InputError(f"steep_ratio must be in [0, 1) (0 = off), got {self.steep_ratio}")
        if not (
            isinstance(self.noise_sigmas, (int, float))
            and math.isfinite(self.noise_sigmas)
            and 0.0 <= self.noise_sigmas <= 10.0
        ):
            raise InputError(f"noise_sigmas must be in [0, 10] (0 = off), got {self.noise_sigmas}")

    def to_dict(self) -> dict:
        """The parameters as a plain dict (for messages and reports)."""
        return asdict(self)


@dataclass(frozen=True)
class _PairGeometry:
    """Flattened neighbour-pair geometry of one camera: pixel a = i, pixel b = i + step."""

    step: int  # flat index offset of the neighbour
    cos_phi: np.ndarray  # (N − step,) float32
    sin_over_tan: np.ndarray  # (N − step,) float32 sin φ / tan ξ_th; NaN where no such pair
    exists: np.ndarray  # (N − step,) bool: the pair lies inside the image (no row wrap)


@lru_cache(maxsize=16)
def _camera_geometry(key: tuple, threshold_deg: float) -> tuple[np.ndarray, tuple]:
    """Ray norms (H·W,) and per pair offset the :class:`_PairGeometry` (read-only, cached)."""
    K = np.array(key[0], dtype=np.float64).reshape(3, 3)
    height, width = key[2], key[3]
    rays = pixel_rays(K, np.array(key[1]), height, width).reshape(-1, 3)
    norm = np.linalg.norm(rays, axis=-1)
    unit = rays / norm[:, None]
    n = height * width
    rows, cols = np.divmod(np.arange(n), width)
    tan_th = math.tan(math.radians(threshold_deg))
    pairs = []
    for dr, dc in PAIRS_8:
        step = dr * width + dc
        if step >= n:
            pairs.append(None)
            continue
        ia = np.arange(n - step)
        ib = ia + step
        exists = (rows[ib] - rows[ia] == dr) & (cols[ib] - cols[ia] == dc)
        cos_phi = np.clip(np.sum(unit[ia] * unit[ib], axis=-1), -1.0, 1.0)
        sin_phi = np.sqrt(1.0 - cos_phi * cos_phi)
        sot = np.where(exists, sin_phi / tan_th, np.nan).astype(np.float32)
        geo = _PairGeometry(step, cos_phi.astype(np.float32), sot, exists)
        for arr in (geo.cos_phi, geo.sin_over_tan, geo.exists):
            arr.setflags(write=False)
        pairs.append(geo)
    norm32 = norm.astype(np.float32)
    norm32.setflags(write=False)
    return norm32, tuple(pairs)


def _geometry(K, distortion, height: int, width: int, threshold_deg: float):
    Karr = np.asarray(K, dtype=np.float64)
    d = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).ravel()
    if Karr.shape != (3, 3):
        raise InputError(f"K must be 3x3, got shape {Karr.shape}")
    key = (tuple(Karr.ravel().tolist()), tuple(d.tolist()), int(height), int(width))
    try:
        return _camera_geometry(key, float(threshold_deg))
    except GeometryError as exc:
        raise InputError(f"bad camera geometry: {exc}") from exc


def _check_depth(depth_m: np.ndarray) -> np.ndarray:
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.shape[0] < 1 or depth.shape[1] < 1:
        raise InputError(f"depth_m must be a non-empty (H, W) array, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"depth_m must be a float array, got dtype {depth.dtype}")
    return inf_to_nan(depth)  # ±inf is no measurement: invalid, as NaN


def range_image(depth_m: np.ndarray, K: np.ndarray, distortion=None) -> np.ndarray:
    """Radial range ‖p‖ [m] per pixel from z-depth (float64; NaN where depth is invalid/≤ 0)."""
    depth = _check_depth(depth_m)
    Karr = np.asarray(K, dtype=np.float64)
    try:
        rays = pixel_rays(Karr, distortion, depth.shape[0], depth.shape[1])
    except GeometryError as exc:
        raise InputError(f"bad camera geometry: {exc}") from exc
    r = depth.astype(np.float64) * np.linalg.norm(rays, axis=-1)
    r[~(depth > 0)] = np.nan
    return r


def detect_jump_edges(
    depth_m: np.ndarray,
    K: np.ndarray,
    distortion=None,
    params: JumpEdgeParams | None = None,
    noise_std_m: np.ndarray | None = None,
) -> np.ndarray:
    """Flag the jump-edge (mixed / flying) pixels of a depth image.

    Vectorised: the image is flattened and each neighbour offset is a handful of contiguous
    float32 array operations. The test ``ξ_far < ξ_th`` is evaluated without trigonometry as
    ``‖p_far‖ − ‖p_near‖ cos φ > ‖p_near‖ sin φ / tan ξ_th`` (the same inequality, since the
    angle at the farther point lies in (0°, 90°)).

    Args:
        depth_m: (H, W) z-depth along the optical axis [m], NaN, ±inf or ≤ 0 = invalid.
        K: 3×3 camera matrix of the image.
        distortion: Brown–Conrady ``[k1, k2, p1, p2, k3]`` or None.
        params: test parameters (defaults: :class:`JumpEdgeParams`).
        noise_std_m: (H, W) predicted depth noise σ per pixel [m] for the noise test
            (``params.noise_sigmas`` > 0), e.g. :func:`depth_noise_from_amplitude`; None: no
            noise test.

    Returns:
        (H, W) bool mask, True on jump-edge pixels (always False on invalid pixels).

    Raises:
        InputError: wrong shape/dtype of ``depth_m`` or unusable ``K``.
    """
    p = params or JumpEdgeParams()
    depth = _check_depth(depth_m)
    height, width = depth.shape
    n = height * width
    norm, pair_geo = _geometry(K, distortion, height, width, p.threshold_deg)
    with np.errstate(invalid="ignore"):
        dflat = depth.reshape(-1)
        valid = dflat > 0  # NaN compares False
        # float32: ranges of tens of metres keep sub-micrometre resolution; ~4× faster than f64.
        r = dflat.astype(np.float32) * norm
        r[~valid] = np.nan
    min_jump = np.float32(p.min_jump_m)
    noise_var = None
    if p.noise_sigmas > 0 and noise_std_m is not None:
        sig = np.asarray(noise_std_m, dtype=np.float32)
        if sig.shape != depth.shape:
            raise InputError(
                f"noise_std_m must have the depth's shape {depth.shape}, got {sig.shape}"
            )
        noise_var = np.square(np.nan_to_num(sig.reshape(-1), nan=0.0, posinf=0.0)) * np.float32(
            p.noise_sigmas**2
        )
    pairs = PAIRS_4 if p.neighbourhood == 4 else PAIRS_8

    nearer = np.zeros(n, dtype=bool)  # a grazing neighbour nearer than the pixel
    farther = np.zeros(n, dtype=bool)  # a grazing neighbour farther than the pixel
    flat = np.zeros(n, dtype=bool)  # a valid neighbour that is not grazing
    with np.errstate(invalid="ignore"):
        for k, off in enumerate(PAIRS_8):
            geo = pair_geo[k]
            if off not in pairs or geo is None:
                continue
            s = geo.step
            ra, rb = r[: n - s], r[s:]
            r_far = np.maximum(ra, rb)  # NaN propagates: invalid pairs fail both tests below
            r_near = np.minimum(ra, rb)
            jump = r_far - r_near * geo.cos_phi
            lim = np.maximum(r_near * geo.sin_over_tan, min_jump)
            if noise_var is not None:
                np.maximum(lim, np.sqrt(noise_var[: n - s] + noise_var[s:]), out=lim)
            graz = jump > lim
            fl = jump <= lim
            a_behind = ra > rb  # a is the farther point of the pair
            g_ab = graz & a_behind  # a behind b: a has a nearer grazing neighbour, b a farther
            g_ba = graz & ~a_behind
            nearer[: n - s] |= g_ab
            farther[s:] |= g_ab
            farther[: n - s] |= g_ba
            nearer[s:] |= g_ba
            flat[: n - s] |= fl
            flat[s:] |= fl
            if p.invalid_as_far:
                va, vb = valid[: n - s], valid[s:]
                farther[: n - s] |= va & ~vb & geo.exists
                farther[s:] |= vb & ~va & geo.exists

    agg = p.aggregation
    if agg == "both":
        mask = nearer & farther
    elif agg == "any":
        mask = nearer | farther
    elif agg == "nearer":
        mask = nearer
    elif agg == "farther":
        mask = farther
    else:  # "all"
        mask = (nearer | farther) & ~flat
    if p.isolated:
        mask |= (nearer | farther) & ~flat
    mask &= valid
    mask = mask.reshape(height, width)
    if p.steep_ratio > 0 and mask.any():
        fx = float(np.asarray(K, dtype=np.float64)[0, 0])
        mask &= ~steep_surface(r.reshape(height, width), fx, p, where=mask)
    return mask


def depth_noise_from_amplitude(
    depth_m: np.ndarray, amplitude: np.ndarray
) -> tuple[np.ndarray, float]:
    """Per-pixel depth noise σ [m] of a ToF frame, measured from the frame itself.

    A continuous-wave ToF camera's depth noise falls with the signal amplitude: σ_z ∝ 1/A to
    first order (Lange & Seitz, "Solid-state time-of-flight range camera", IEEE JQE 37(3), 2001;
    Frank et al., "Theoretical and experimental error analysis of continuous-wave time-of-flight
    range cameras", Opt. Eng. 48(1), 2009). The constant is not assumed but measured per frame:
    ``σ_z = c / A`` with ``c`` the robust spread (1.4826 × median absolute value) of
    ``A · (z − mean of the 8 neighbours)`` over the pixels whose 8 neighbours are all valid (on
    every second pixel of every second row), scaled by 1/√(1 + 1/8) (the residual's variance on
    a plane: σ² + σ²/8). Depth steps and curved surfaces inflate a minority of the residuals;
    the median ignores them.

    Args:
        depth_m: (H, W) z-depth [m], NaN, ±inf or ≤ 0 = invalid.
        amplitude: (H, W) modulation amplitude (any positive unit).

    Returns:
        ``(sigma_m, c)``: (H, W) float32 σ [m] (``inf`` where the depth or the amplitude is
        invalid), and the fitted constant ``c`` [m · amplitude unit] (0 when no pixel has 8
        valid neighbours, and then σ = 0: no noise test).

    Raises:
        InputError: the depth is not a 2-D image, or the amplitude has another shape.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    a = np.asarray(amplitude, dtype=np.float32)
    if z.ndim != 2 or a.shape != z.shape:
        raise InputError(
            f"depth_m must be (H, W) and amplitude the same shape, got {z.shape} and {a.shape}"
        )
    with np.errstate(invalid="ignore"):
        valid = (z > 0) & np.isfinite(z) & np.isfinite(a) & (a > 0)
    height, width = z.shape
    # The constant is a median: every second pixel of every second row is plenty (10⁴ pixels
    # of a 200×200 frame) and costs a quarter of the full grid.
    zc, vc, ac = z[1:-1:2, 1:-1:2], valid[1:-1:2, 1:-1:2], a[1:-1:2, 1:-1:2]
    ring_sum = np.zeros(zc.shape, np.float32)
    inner = vc.copy()
    with np.errstate(invalid="ignore"):
        for dr in (0, 1, 2):
            for dc in (0, 1, 2):
                if dr == 1 and dc == 1:
                    continue
                rows = slice(dr, height - 2 + dr, 2)
                cols = slice(dc, width - 2 + dc, 2)
                ring_sum += z[rows, cols]
                inner &= valid[rows, cols]
    if not inner.any():
        return np.where(valid, np.float32(0.0), np.float32(np.inf)), 0.0
    e = (zc[inner] - ring_sum[inner] / np.float32(8.0)) * ac[inner]
    c = float(1.4826 * np.median(np.abs(e)) / math.sqrt(1.0 + 1.0 / 8.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.where(valid, np.float32(c) / a, np.float32(np.inf)).astype(np.float32)
    return sigma, c


def _steep_limit(r: np.ndarray, fx: float, p: JumpEdgeParams) -> np.ndarray:
    """Per pixel: the range step across two pixels above which the pair test sees a jump."""
    per_px = r / (fx * math.tan(math.radians(p.threshold_deg)))
    return 2.0 * np.maximum(per_px, p.min_jump_m)


def steep_surface(
    range_m: np.ndarray,
    fx: float,
    params: JumpEdgeParams | None = None,
    where: np.ndarray | None = None,
) -> np.ndarray:
    """Pixels that lie on a steep, continuous surface rather than at a depth jump.

    The steep-surface test of the module docstring: the image axis with the largest step across
    the pixel (of 2 axes for the 4-neighbourhood, 4 for the 8-neighbourhood) has a step of at
    least half the jump limit and continues its slope on both sides.

    Args:
        range_m: (H, W) radial range ‖p‖ [m], NaN = invalid (see :func:`range_image`).
        fx: focal length [px] (sets the pixel pitch of the jump limit).
        params: the jump-edge parameters (``threshold_deg``, ``min_jump_m``, ``neighbourhood``,
            ``steep_ratio``; a ratio of 0 is taken as the default here).
        where: (H, W) bool, the pixels to test (default: all); the others come out False.

    Returns:
        (H, W) bool.
    """
    p = params or JumpEdgeParams()
    ratio = np.float32(p.steep_ratio if p.steep_ratio > 0 else JumpEdgeParams.steep_ratio)
    r = np.asarray(range_m, dtype=np.float32)
    h, w = r.shape
    S, n_l = STEEP_SPAN_PX, STEEP_LINES
    pad = S + n_l + 1
    hp, wp = h + 2 * pad, w + 2 * pad
    P = np.full((hp, wp), np.nan, dtype=np.float32)
    P[pad : pad + h, pad : pad + w] = r
    # Sums over the 2·n_l + 1 parallel lines: across rows (for the row axis) and across columns.
    sums = {}
    for pr, pc in set(_STEEP_PERP.values()):
        acc = np.full((hp, wp), np.nan, dtype=np.float32)
        core = acc[n_l : hp - n_l, n_l : wp - n_l]
        core[...] = 0.0
        for o in range(-n_l, n_l + 1):
            core += P[n_l + o * pr : hp - n_l + o * pr, n_l + o * pc : wp - n_l + o * pc]
        sums[(pr, pc)] = acc.ravel()
    test = np.isfinite(r) if where is None else (np.asarray(where, bool) & np.isfinite(r))
    rows, cols = np.nonzero(test)
    base = (rows + pad) * wp + (cols + pad)  # flat index of each tested pixel in the padding
    lim = _steep_limit(r[rows, cols], fx, p).astype(np.float32)
    axes = PAIRS_4 if p.neighbourhood == 4 else PAIRS_8
    best = np.full(len(base), -1.0, dtype=np.float32)  # |inner| of the dominant axis so far
    steep = np.zeros(len(base), dtype=bool)
    n = 2 * n_l + 1
    with np.errstate(invalid="ignore"):
        for dr, dc in axes:
            L = sums[_STEEP_PERP[(dr, dc)]]
            step = dr * wp + dc
            l_m1, l_p1 = L[base - step], L[base + step]
            inner = (l_p1 - l_m1) / (2.0 * n)
            left = (l_m1 - L[base - S * step]) / (n * (S - 1.0))
            right = (L[base + S * step] - l_p1) / (n * (S - 1.0))
            size = np.where(np.isnan(inner), np.inf, np.abs(inner))  # NaN: dominant, breaks
            c = ratio * inner * inner
            cont = (np.abs(4.0 * inner) > lim) & (left * inner >= c) & (right * inner >= c)
            upd = size > best
            best = np.where(upd, size, best)
            steep = np.where(upd, cont, steep)
    out = np.zeros((h, w), dtype=bool)
    out[rows, cols] = steep
    return out


_NEIGHBOURS_4 = ((0, 1), (1, 0), (0, -1), (-1, 0))
_NEIGHBOURS_8 = _NEIGHBOURS_4 + ((1, 1), (1, -1), (-1, -1), (-1, 1))


def triangle_angles_deg(
    depth_m: np.ndarray, K: np.ndarray, distortion=None, neighbourhood: int = 8
) -> np.ndarray:
    """The angle ξ [deg] at each pixel towards each neighbour (diagnostics, plots, tests).

    Args:
        depth_m: (H, W) z-depth [m], NaN = invalid.
        K: 3×3 camera matrix.
        distortion: Brown–Conrady coefficients or None.
        neighbourhood: 4 or 8.

    Returns:
        (H, W, neighbourhood) float64 ξ as seen from the pixel (May et al.'s per-point form);
        NaN where the neighbour is outside the image or either point is invalid. Neighbour
        order: (0,+1), (+1,0), (0,−1), (−1,0), then (+1,+1), (+1,−1), (−1,−1), (−1,+1).
    """
    if neighbourhood not in (4, 8):
        raise InputError(f"neighbourhood must be 4 or 8, got {neighbourhood}")
    depth = _check_depth(depth_m)
    height, width = depth.shape
    r = range_image(depth, K, distortion)
    rays = pixel_rays(np.asarray(K, dtype=np.float64), distortion, height, width)
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    offsets = _NEIGHBOURS_4 if neighbourhood == 4 else _NEIGHBOURS_8
    out = np.full((height, width, neighbourhood), np.nan)
    for slot, (dr, dc) in enumerate(offsets):
        i0, i1 = max(0, -dr), height - max(0, dr)
        j0, j1 = max(0, -dc), width - max(0, dc)
        if i1 <= i0 or j1 <= j0:
            continue
        ri = r[i0:i1, j0:j1]
        rn = r[i0 + dr : i1 + dr, j0 + dc : j1 + dc]
        cos_phi = np.clip(
            np.sum(unit[i0:i1, j0:j1] * unit[i0 + dr : i1 + dr, j0 + dc : j1 + dc], axis=-1),
            -1.0,
            1.0,
        )
        sin_phi = np.sqrt(1.0 - cos_phi * cos_phi)
        out[i0:i1, j0:j1, slot] = np.degrees(np.arctan2(rn * sin_phi, ri - rn * cos_phi))
    return out


def detect_jump_edges_loop(
    depth_m: np.ndarray,
    K: np.ndarray,
    distortion=None,
    params: JumpEdgeParams | None = None,
    noise_std_m: np.ndarray | None = None,
) -> np.ndarray:
    """Plain per-pixel loop implementation of :func:`detect_jump_edges` (reference, benchmark).

    Computes ξ at the farther point of every pixel/neighbour pair with ``math.atan2``, as written
    in May et al. 2009, then applies the same aggregation; pure Python and slow, used to check the
    vectorised version and as the benchmark baseline.
    """
    p = params or JumpEdgeParams()
    depth = _check_depth(depth_m)
    height, width = depth.shape
    try:
        rays = pixel_rays(np.asarray(K, dtype=np.float64), distortion, height, width)
    except GeometryError as exc:
        raise InputError(f"bad camera geometry: {exc}") from exc
    th = p.threshold_deg
    sig = None
    if p.noise_sigmas > 0 and noise_std_m is not None:
        sig = np.nan_to_num(np.asarray(noise_std_m, dtype=np.float64), nan=0.0, posinf=0.0)
    offsets = _NEIGHBOURS_4 if p.neighbourhood == 4 else _NEIGHBOURS_8
    mask = np.zeros((height, width), dtype=bool)
    for i in range(height):
        for j in range(width):
            zi = float(depth[i, j])
            if not zi > 0:
                continue
            ui = rays[i, j]
            ni = math.sqrt(ui[0] * ui[0] + ui[1] * ui[1] + ui[2] * ui[2])
            ri = zi * ni
            nearer = farther = has_flat = False
            for di, dj in offsets:
                k, m = i + di, j + dj
                if not (0 <= k < height and 0 <= m < width):
                    continue
                zn = float(depth[k, m])
                if not zn > 0:
                    if p.invalid_as_far:
                        farther = True
                    continue
                un = rays[k, m]
                nn = math.sqrt(un[0] * un[0] + un[1] * un[1] + un[2] * un[2])
                rn = zn * nn
                cos_phi = (ui[0] * un[0] + ui[1] * un[1] + ui[2] * un[2]) / (ni * nn)
                cos_phi = min(1.0, max(-1.0, cos_phi))
                sin_phi = math.sqrt(1.0 - cos_phi * cos_phi)
                r_far, r_near = (ri, rn) if ri >= rn else (rn, ri)
                xi_far = math.degrees(math.atan2(r_near * sin_phi, r_far - r_near * cos_phi))
                step = r_far - r_near * cos_phi
                noisy = sig is not None and step <= p.noise_sigmas * math.hypot(
                    sig[i, j], sig[k, m]
                )
                if xi_far < th and step > p.min_jump_m and not noisy:
                    if rn < ri:
                        nearer = True
                    else:
                        farther = True
                else:
                    has_flat = True
            lone = (nearer or farther) and not has_flat
            agg = p.aggregation
            if agg == "both":
                flag = nearer and farther
            elif agg == "any":
                flag = nearer or farther
            elif agg == "nearer":
                flag = nearer
            elif agg == "farther":
                flag = farther
            else:
                flag = lone
            mask[i, j] = flag or (p.isolated and lone)
    if p.steep_ratio > 0 and mask.any():
        r = np.full((height, width), np.nan)
        ok = depth > 0
        r[ok] = depth[ok] * np.linalg.norm(rays, axis=-1)[ok]
        mask &= ~_steep_surface_loop(r, float(np.asarray(K, dtype=np.float64)[0, 0]), p, mask)
    return mask


def _steep_surface_loop(r: np.ndarray, fx: float, p: JumpEdgeParams, where: np.ndarray):
    """Per-pixel loop form of :func:`steep_surface`, evaluated at the ``where`` pixels."""
    height, width = r.shape
    S, n_l = STEEP_SPAN_PX, STEEP_LINES
    n = 2 * n_l + 1
    tan_th = math.tan(math.radians(p.threshold_deg))
    out = np.zeros((height, width), dtype=bool)

    def val(i: int, j: int) -> float:
        return float(r[i, j]) if 0 <= i < height and 0 <= j < width else math.nan

    axes = PAIRS_4 if p.neighbourhood == 4 else PAIRS_8
    for i, j in zip(*np.nonzero(where), strict=True):
        ri = float(r[i, j])
        lim = 2.0 * max(ri / (fx * tan_th), p.min_jump_m)
        best, steep = -1.0, False
        for dr, dc in axes:
            pr, pc = _STEEP_PERP[(dr, dc)]
            inner = left = right = 0.0
            for o in range(-n_l, n_l + 1):
                a, b = i + o * pr, j + o * pc
                r_m1, r_p1 = val(a - dr, b - dc), val(a + dr, b + dc)
                inner += r_p1 - r_m1
                left += r_m1 - val(a - S * dr, b - S * dc)
                right += val(a + S * dr, b + S * dc) - r_p1
            inner /= 2.0 * n
            left /= n * (S - 1.0)
            right /= n * (S - 1.0)
            size = math.inf if math.isnan(inner) else abs(inner)
            if size > best:
                c = p.steep_ratio * inner * inner
                best = size
                steep = abs(4.0 * inner) > lim and left * inner >= c and right * inner >= c
        out[i, j] = steep and math.isfinite(ri)
    return out
