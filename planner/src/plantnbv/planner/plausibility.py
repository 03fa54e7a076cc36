"""Can this frame be a plant? Reject frames that decode fine but hold no plant (docs/planner.md).

A frame that passes the codec can still be garbage: random depths, a sensor fault, a frame of
the wrong scene. Fused as leaves, such frames fill the plant model with hundreds of spurious
tracks. Three physical tests, each returning a reason (empty = plausible):

1. **Too few valid pixels**: some, but fewer than ``min_valid_pixels``, measured pixels (VALID,
   finite, positive depth); no leaf of the minimum size could be seen (none at all is the
   planner's "no valid pixels").
2. **Implausible noise** (before segmentation, cheap): the robust depth noise of the frame,
   estimated from the differences of horizontal neighbours
   (σ ≈ 1.4826·MAD(Δz)/√2, over usable pixel pairs that are not jump edges), relative to the
   depth, is above ``max_relative_noise``. A ToF camera's noise is a few mm at plant distance
   (the CamCube's grows with distance and falls with amplitude, but stays well below 1 % of the
   range on any return strong enough to be VALID), and slopes add at most ``z·tan θ / f`` per
   pixel; uniform random depths give σ of the order of the depth range itself.
3. **No plane support** (after segmentation): less than ``min_plane_support`` of the usable
   pixels lie on a segmented leaf, and less than that share lie on smooth (planar or curved)
   surfaces either. A plant seen by the camera is made of smooth surfaces; curved leaves the
   planes take only in part, so smoothness is tested too; a frame whose pixels do not form
   surfaces is not one.
"""

from __future__ import annotations

import numpy as np

from plantnbv.planner.config import SegmentationParams
from plantnbv.planner.segmentation import VALID, SegmentationResult

NOT_A_PLANT = "not a plant"


def robust_relative_noise(depth_m: np.ndarray, usable: np.ndarray) -> float:
    """Robust depth noise relative to depth, from horizontal neighbour differences [-].

    Returns NaN when fewer than 50 neighbour pairs are usable.
    """
    a, b = depth_m[:, :-1], depth_m[:, 1:]
    both = usable[:, :-1] & usable[:, 1:]
    if both.sum() < 50:
        return float("nan")
    a, b = a[both], b[both]  # only usable pairs: no arithmetic on invalid (NaN, ±inf) depths
    dz = b - a
    z = 0.5 * (a + b)
    rel = dz / z
    k = (len(rel) - 1) // 2
    med = np.partition(rel, k)[k]
    mad = np.partition(np.abs(rel - med), k)[k]
    return float(1.4826 * mad / np.sqrt(2.0))


def implausible_frame(depth_m: np.ndarray, flags: np.ndarray, params: SegmentationParams) -> str:
    """Why the frame cannot be a plant, before segmentation ("" when it can).

    Args:
        depth_m: (H, W) float depth [m], NaN = invalid.
        flags: (H, W) uint8 PixelFlag bitmask.
        params: the thresholds (``min_valid_pixels``, ``max_relative_noise``).
    """
    with np.errstate(invalid="ignore"):
        measured = np.isfinite(depth_m) & (depth_m > 0) & ((flags & VALID) != 0)
        usable = measured & ((flags & params.exclude_flags) == 0)
    n_measured = int(measured.sum())
    if 0 < n_measured < params.min_valid_pixels:
        return f"{NOT_A_PLANT}: too few valid pixels ({n_measured} < {params.min_valid_pixels})"
    noise = robust_relative_noise(depth_m, usable)
    if np.isfinite(noise) and noise > params.max_relative_noise:
        return (
            f"{NOT_A_PLANT}: implausible depth noise ({100 * noise:.1f} % of the depth between "
            f"neighbours, a ToF plant frame has < {100 * params.max_relative_noise:.1f} %)"
        )
    return ""


def smooth_surface_share(points_m: np.ndarray, usable: np.ndarray, max_relative: float) -> float:
    """Share of the usable pixels that lie on a smooth surface, planar or curved [-].

    A pixel is on a smooth surface when its horizontal and vertical second depth differences
    (z[i−1] − 2 z[i] + z[i+1], zero on a plane and about the noise on a curved leaf, whose
    curvature is negligible over three pixels) are both below ``max_relative`` of its depth.
    Random depths give second differences of the order of their range.
    """
    n_usable = int(usable.sum())
    if n_usable == 0:
        return 0.0
    z = np.where(usable, points_m[..., 2], np.nan)
    with np.errstate(invalid="ignore"):
        d2h = np.abs(z[1:-1, :-2] - 2.0 * z[1:-1, 1:-1] + z[1:-1, 2:])
        d2v = np.abs(z[:-2, 1:-1] - 2.0 * z[1:-1, 1:-1] + z[2:, 1:-1])
        lim = max_relative * z[1:-1, 1:-1]
        smooth = (d2h <= lim) & (d2v <= lim)
    return float(smooth.sum()) / n_usable


def implausible_segmentation(seg: SegmentationResult, params: SegmentationParams) -> str:
    """Why the segmented frame cannot be a plant ("" when it can): no surface support.

    Fewer than ``min_plane_support`` of the usable pixels on a segmented leaf *and* on smooth
    surfaces (:func:`smooth_surface_share`): curved leaves, which the planes take only in part,
    still are smooth surfaces, so a real plant of curved leaves is not rejected.
    """
    n_usable = int(seg.usable.sum())
    if n_usable == 0:
        return ""
    support = float((seg.labels > 0).sum()) / n_usable
    if support >= params.min_plane_support:
        return ""
    smooth = smooth_surface_share(seg.points_m, seg.usable, params.max_relative_noise)
    if smooth < params.min_plane_support:
        return (
            f"{NOT_A_PLANT}: no plane support for most points ({100 * support:.0f} % of the "
            f"usable pixels on a leaf plane, {100 * smooth:.0f} % on smooth surfaces, "
            f"< {100 * params.min_plane_support:.0f} %)"
        )
    return ""
