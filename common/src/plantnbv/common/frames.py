"""The one validator of a depth frame's arrays, shared by every stage that reads frames.

The edge's filters and the planner's stages read the same arrays (depth, amplitude, flags, K,
distortion, pose); :func:`check_frame_arrays` checks whichever of them a stage passes and
returns them converted, so the rules (and their messages) are written once. Each package turns
:class:`FrameError` into its own input error (``except FrameError as exc: raise
InputError(str(exc)) from None``) or passes its error class as ``error``.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plantnbv.common.errors import GeometryError, PlantNBVError
from plantnbv.common.geometry import check_intrinsics, check_pose


class FrameError(PlantNBVError, ValueError):
    """A frame's array is missing, of the wrong shape or dtype, or holds unusable values."""


@dataclass(frozen=True, eq=False)
class FrameArrays:
    """The validated arrays (None where not passed).

    Attributes:
        depth_m: (H, W) float z-depth [m] (dtype kept, NaN = invalid; ±inf comes back as NaN).
        K: 3×3 float64 camera matrix.
        amplitude: (H, W) numeric amplitude.
        flags: (H, W) uint8 :class:`~plantnbv.common.messages.PixelFlag` bitmask.
        distortion: (5,) float64 Brown–Conrady ``k1 k2 p1 p2 k3`` (zero-padded).
        T_world_camera: 4×4 float64 rigid camera pose.
        saturated: (H, W) bool saturation mask.
    """

    depth_m: np.ndarray
    K: np.ndarray
    amplitude: np.ndarray | None = None
    flags: np.ndarray | None = None
    distortion: np.ndarray | None = None
    T_world_camera: np.ndarray | None = None
    saturated: np.ndarray | None = None


def inf_to_nan(depth_m: np.ndarray) -> np.ndarray:
    """``depth_m`` with ±inf (no measurement) as NaN, the invalid value every stage tests for;
    the array itself when it holds no infinity (no copy)."""
    inf = np.isinf(depth_m)
    return np.where(inf, np.nan, depth_m) if inf.any() else depth_m


def _image(
    arr: object, name: str, shape: tuple[int, ...] | None, error: type[Exception]
) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != 2 or a.size == 0:
        raise error(f"{name} must be a non-empty (H, W) array, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise error(f"{name} has shape {a.shape}, expected {shape} (the depth image's)")
    return a


def check_frame_arrays(
    depth_m: object,
    K: object,
    *,
    amplitude: object | None = None,
    flags: object | None = None,
    distortion: object | None = None,
    T_world_camera: object | None = None,
    saturated: object | None = None,
    min_side_px: int = 1,
    error: type[Exception] = FrameError,
) -> FrameArrays:
    """Validate the arrays of one frame that a stage reads.

    Args:
        depth_m: (H, W) float depth [m].
        K: 3×3 pinhole matrix (finite, non-singular, positive focal lengths).
        amplitude: (H, W) numeric, same shape as the depth (optional).
        flags: (H, W) integer bitmask, same shape (optional).
        distortion: at most 5 finite coefficients (optional).
        T_world_camera: 4×4 rigid transform (optional).
        saturated: (H, W) mask, same shape (optional).
        min_side_px: the smallest height and width accepted [px].
        error: the exception class raised (default :class:`FrameError`).

    Returns:
        The converted arrays.

    Raises:
        error: naming the field and what was expected.
    """
    depth = _image(depth_m, "depth_m", None, error)
    if not np.issubdtype(depth.dtype, np.floating):
        raise error(f"depth_m must be a float array [m], got dtype {depth.dtype}")
    if min(depth.shape) < min_side_px:
        raise error(f"depth_m must be at least {min_side_px}x{min_side_px} px, got {depth.shape}")
    depth = inf_to_nan(depth)
    shape = depth.shape
    amp = fl = sat = dist = T = None
    if amplitude is not None:
        amp = _image(amplitude, "amplitude", shape, error)
        if not (np.issubdtype(amp.dtype, np.floating) or np.issubdtype(amp.dtype, np.integer)):
            raise error(f"amplitude must be a numeric array, got dtype {amp.dtype}")
    if flags is not None:
        fl = _image(flags, "flags", shape, error)
        if not np.issubdtype(fl.dtype, np.integer):
            raise error(f"flags must be an integer bitmask, got dtype {fl.dtype}")
        fl = fl.astype(np.uint8, copy=False)
    if saturated is not None:
        sat = _image(saturated, "saturated", shape, error).astype(bool, copy=False)
    try:
        Km = check_intrinsics(np.asarray(K, dtype=np.float64))
        if T_world_camera is not None:
            T = check_pose(np.asarray(T_world_camera, dtype=np.float64), "T_world_camera")
        if distortion is not None:
            d = np.asarray(distortion, dtype=np.float64).ravel()
            if d.size > 5 or not np.all(np.isfinite(d)):
                raise error(
                    "distortion must be at most 5 finite coefficients (k1 k2 p1 p2 k3), "
                    f"got {d.tolist()}"
                )
            dist = np.zeros(5)
            dist[: d.size] = d
    except GeometryError as exc:
        raise error(str(exc)) from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, error):
            raise
        raise error(f"K, distortion and T_world_camera must be numeric: {exc}") from None
    return FrameArrays(depth, Km, amp, fl, dist, T, sat)


def read_frame_npz(path: str | Path, required: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The arrays of a frame file written by ``numpy.savez`` (``plantnbv-edge snapshot`` /
    ``filter``), every one read into memory.

    Args:
        path: the .npz file.
        required: keys that must be present.

    Returns:
        ``{key: array}`` of every array in the file.

    Raises:
        FrameError: the file is missing, is not an .npz archive (a lone ``.npy`` array, a
            truncated or foreign file), holds object (pickled) arrays, or lacks a required key;
            the message names the file and what was found.
    """
    p = Path(path)
    if not p.is_file():
        raise FrameError(f"input file {str(p)!r} does not exist")
    if not zipfile.is_zipfile(p):
        raise FrameError(
            f"{str(p)!r} is not an .npz archive (numpy.savez of named arrays); "
            "a lone .npy array or another format is not a frame"
        )
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except ValueError as exc:  # object arrays: numpy refuses them without pickle
        raise FrameError(
            f"{str(p)!r} holds object (pickled) arrays, which are never read: {exc}"
        ) from None
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise FrameError(f"{str(p)!r} is not a readable .npz file: {exc}") from None
    missing = [k for k in required if k not in data]
    if missing:
        raise FrameError(f"{str(p)!r} lacks keys {missing}; it has {sorted(data)}")
    return data
