"""The edge's per-pixel flags: validity, jump edges, bounding box, amplitude (pure core).

:func:`compute_flags` turns one raw ToF frame into the ``flags`` bitmask of a Frame
(:class:`plantnbv.common.messages.PixelFlag`): VALID=1, JUMP_EDGE=2, OUT_OF_BOX=4,
LOW_AMPLITUDE=8, SATURATED=16. Nothing is deleted: the depth goes out unchanged and the flags say
what each pixel is; the planner uses JUMP_EDGE pixels as its NBV signal (paper Sec. 2.2) and the
box to drop the background (paper Fig. 3(b)).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from functools import lru_cache

import numpy as np

from plantnbv.common.frames import check_frame_arrays
from plantnbv.common.geometry import pixel_rays
from plantnbv.common.messages import PixelFlag
from plantnbv.edge.errors import InputError
from plantnbv.edge.jump_edge import (
    AGGREGATIONS,
    JumpEdgeParams,
    depth_noise_from_amplitude,
    detect_jump_edges,
)

BOX_FRAMES = ("world", "camera")

_VALID = np.uint8(PixelFlag.VALID)
_JUMP = np.uint8(PixelFlag.JUMP_EDGE)
_OUT = np.uint8(PixelFlag.OUT_OF_BOX)
_LOW = np.uint8(PixelFlag.LOW_AMPLITUDE)
_SAT = np.uint8(PixelFlag.SATURATED)


def _vec3(value, name: str) -> tuple[float, float, float] | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 numbers [m], got {value!r}") from None
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be 3 finite numbers [m], got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class FilterParams:
    """Configuration of the edge filters (one dataclass; loadable from TOML/JSON, CLI overrides).

    Attributes:
        threshold_deg: jump-edge grazing threshold ξ_th [deg] (see :mod:`plantnbv.edge.jump_edge`).
        neighbourhood: 4 or 8 neighbours in the jump-edge test.
        aggregation: how neighbours are combined: both|any|all|nearer|farther.
        min_jump_m: minimum step along the ray for a jump [m] (0 = off).
        isolated: also flag lone flying pixels (all valid neighbours grazing).
        invalid_as_far: an invalid neighbour counts as a far grazing neighbour.
        steep_ratio: the steep-surface test of the jump-edge filter (0 = off): flagged pixels
            on a surface that keeps its slope on both sides lose the flag.
        noise_sigmas: the jump-edge filter's noise test (0 = off): a step must also exceed this
            many σ of the two pixels' depth noise, measured from the amplitude.
        box_min_m: lower corner (x, y, z) of the plant's bounding box [m], or None (no box).
        box_max_m: upper corner (x, y, z) of the box [m], or None.
        box_frame: frame of the box: ``world`` (the WAM base) or ``camera`` (optical frame).
        min_amplitude: amplitude below which a pixel is LOW_AMPLITUDE [camera units] (0 = only
            non-finite amplitudes are flagged).
        saturation_amplitude: amplitude at or above which a pixel is SATURATED when the camera
            gives no saturation mask [camera units], or None.
    """

    # The jump-edge defaults are JumpEdgeParams' (one set, in plantnbv.edge.jump_edge).
    threshold_deg: float = JumpEdgeParams.threshold_deg
    neighbourhood: int = JumpEdgeParams.neighbourhood
    aggregation: str = JumpEdgeParams.aggregation
    min_jump_m: float = JumpEdgeParams.min_jump_m
    isolated: bool = JumpEdgeParams.isolated
    invalid_as_far: bool = JumpEdgeParams.invalid_as_far
    steep_ratio: float = JumpEdgeParams.steep_ratio
    noise_sigmas: float = JumpEdgeParams.noise_sigmas
    box_min_m: tuple[float, float, float] | None = None
    box_max_m: tuple[float, float, float] | None = None
    box_frame: str = "world"
    min_amplitude: float = 0.0
    saturation_amplitude: float | None = None

    def __post_init__(self) -> None:
        lo = _vec3(self.box_min_m, "box_min_m")
        hi = _vec3(self.box_max_m, "box_max_m")
        object.__setattr__(self, "box_min_m", lo)
        object.__setattr__(self, "box_max_m", hi)
        if (lo is None) != (hi is None):
            raise InputError("box_min_m and box_max_m must both be given or both be None")
        if lo is not None and not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise InputError(f"box_min_m {lo} must be below box_max_m {hi} on every axis")
        if self.box_frame not in BOX_FRAMES:
            raise InputError(f"box_frame must be one of {BOX_FRAMES}, got {self.box_frame!r}")
        if not (isinstance(self.min_amplitude, (int, float)) and math.isfinite(self.min_amplitude)):
            raise InputError(f"min_amplitude must be a finite number, got {self.min_amplitude!r}")
        sat = self.saturation_amplitude
        if sat is not None and not (isinstance(sat, (int, float)) and math.isfinite(sat)):
            raise InputError(f"saturation_amplitude must be a finite number or None, got {sat!r}")
        if self.aggregation not in AGGREGATIONS:
            raise InputError(f"aggregation must be one of {AGGREGATIONS}, got {self.aggregation!r}")
        self.jump_edge()  # validates the jump-edge fields

    def jump_edge(self) -> JumpEdgeParams:
        """The jump-edge part of the parameters."""
        return JumpEdgeParams(**{f.name: getattr(self, f.name) for f in fields(JumpEdgeParams)})

    @property
    def has_box(self) -> bool:
        return self.box_min_m is not None

    def to_dict(self) -> dict:
        """Plain JSON/msgpack-able dict (tuples as lists), e.g. ``Frame.filter_params``."""
        d = asdict(self)
        for k in ("box_min_m", "box_max_m"):
            if d[k] is not None:
                d[k] = list(d[k])
        return d


def check_frame_inputs(depth_m, amplitude, K, distortion, T_world_camera, saturated=None):
    """Validate one raw frame; returns float arrays. Raises :class:`InputError` naming the field.

    The checks are :func:`plantnbv.common.frames.check_frame_arrays`'; here the amplitude and
    the pose are required (None fails as a bad value).
    """
    arrays = check_frame_arrays(
        depth_m,
        K,
        amplitude=np.asarray(amplitude),
        distortion=distortion,
        T_world_camera=np.asarray(T_world_camera),
        saturated=saturated,
        error=InputError,
    )
    return arrays.depth_m, arrays.amplitude, arrays.K, arrays.T_world_camera, arrays.saturated


def box_mask(
    depth_m: np.ndarray,
    K: np.ndarray,
    distortion,
    T_world_camera: np.ndarray,
    box_min_m,
    box_max_m,
    box_frame: str = "world",
) -> np.ndarray:
    """True where a valid pixel's 3-D point lies outside the axis-aligned box.

    Args:
        depth_m: (H, W) z-depth [m], NaN = invalid.
        K: 3×3 camera matrix; distortion: Brown–Conrady coefficients or None.
        T_world_camera: 4×4 camera pose (used when ``box_frame == "world"``).
        box_min_m, box_max_m: box corners [m] in ``box_frame``.
        box_frame: ``world`` or ``camera``.

    Returns:
        (H, W) bool, False on invalid pixels.
    """
    h, w = depth_m.shape
    rays = _rays32(K, distortion, h, w)  # (3, H, W) float32: rx, ry, 1
    with np.errstate(invalid="ignore"):
        valid = depth_m > 0
        z = np.where(valid, depth_m, 0.0).astype(np.float32)
    if box_frame == "world":
        R = np.asarray(T_world_camera[:3, :3], dtype=np.float32)
        t = np.asarray(T_world_camera[:3, 3], dtype=np.float64)
    else:
        R = np.eye(3, dtype=np.float32)
        t = np.zeros(3)
    lo = np.asarray(box_min_m, dtype=np.float64)
    hi = np.asarray(box_max_m, dtype=np.float64)
    outside = np.zeros((h, w), dtype=bool)
    for k in range(3):
        # coordinate k of the point: z·(R_k · ray) + t_k, compared with the box edges
        a = R[k, 0] * rays[0] + R[k, 1] * rays[1] + R[k, 2]
        c = z * a
        outside |= c < np.float32(lo[k] - t[k])
        outside |= c > np.float32(hi[k] - t[k])
    return valid & outside


@lru_cache(maxsize=8)
def _rays32_cached(key: tuple) -> np.ndarray:
    K = np.array(key[0]).reshape(3, 3)
    rays = pixel_rays(K, np.array(key[1]), key[2], key[3])
    out = np.ascontiguousarray(np.moveaxis(rays, -1, 0).astype(np.float32))
    out.setflags(write=False)
    return out


def _rays32(K, distortion, h: int, w: int) -> np.ndarray:
    d = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).ravel()
    Kf = np.asarray(K, dtype=np.float64)
    return _rays32_cached((tuple(Kf.ravel().tolist()), tuple(d.tolist()), int(h), int(w)))


def compute_flags(
    depth_m: np.ndarray,
    amplitude: np.ndarray,
    K: np.ndarray,
    distortion,
    T_world_camera: np.ndarray,
    params: FilterParams | None = None,
    saturated: np.ndarray | None = None,
) -> np.ndarray:
    """The per-pixel flag bitmask of one frame.

    Args:
        depth_m: (H, W) float z-depth along the optical axis [m], NaN, ±inf or ≤ 0 = invalid.
        amplitude: (H, W) modulation amplitude.
        K: 3×3 camera matrix.
        distortion: Brown–Conrady ``[k1, k2, p1, p2, k3]`` or None.
        T_world_camera: 4×4 camera pose (for a box in the world frame).
        params: filter configuration (defaults: :class:`FilterParams`).
        saturated: optional (H, W) bool mask from the camera.

    Returns:
        (H, W) uint8 bitmask of :class:`~plantnbv.common.messages.PixelFlag`. VALID marks finite
        positive depth; JUMP_EDGE and OUT_OF_BOX are only set on valid pixels; LOW_AMPLITUDE and
        SATURATED are set wherever they apply. A frame with no valid pixel gives flags without
        VALID (not an error).

    Raises:
        InputError: wrong shapes or dtypes, singular K, a non-rigid pose, bad distortion.
    """
    p = params or FilterParams()
    depth, amp, Kc, T, sat = check_frame_inputs(
        depth_m, amplitude, K, distortion, T_world_camera, saturated
    )
    with np.errstate(invalid="ignore"):
        valid = depth > 0
    flags = np.zeros(depth.shape, dtype=np.uint8)
    flags[valid] = _VALID
    if valid.any():
        jp = p.jump_edge()
        noise = depth_noise_from_amplitude(depth, amp)[0] if jp.noise_sigmas > 0 else None
        jump = detect_jump_edges(depth, Kc, distortion, jp, noise)
        flags[jump] |= _JUMP
        if p.has_box:
            out = box_mask(depth, Kc, distortion, T, p.box_min_m, p.box_max_m, p.box_frame)
            flags[out] |= _OUT
    ampf = amp.astype(np.float32, copy=False)
    with np.errstate(invalid="ignore"):
        low = ~np.isfinite(ampf)
        if p.min_amplitude > 0:
            low |= ampf < p.min_amplitude
        flags[low] |= _LOW
        if sat is not None:
            flags[sat] |= _SAT
        if p.saturation_amplitude is not None:
            flags[ampf >= p.saturation_amplitude] |= _SAT
    return flags


def flag_counts(flags: np.ndarray) -> dict[str, int]:
    """Number of pixels carrying each flag (for status messages and reports)."""
    f = np.asarray(flags)
    return {flag.name.lower(): int(np.count_nonzero(f & flag)) for flag in PixelFlag}
