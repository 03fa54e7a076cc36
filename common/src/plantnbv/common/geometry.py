"""Camera geometry shared by every stage: pixel rays, back-projection, rigid transforms.

The simulator renders through :func:`pixel_rays` and every downstream stage back-projects
through the same function, so a pixel means the same ray everywhere.

Lens model: Brown–Conrady radial/tangential distortion as used by OpenCV
(Brown, "Decentering distortion of lenses", 1966; OpenCV ``calib3d`` documentation):
``x_d = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`` and
``y_d = y(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`` with ``r² = x² + y²``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from plantnbv.common.errors import GeometryError

DistortionLike = "np.ndarray | tuple[float, ...] | None"


def cross3(a: np.ndarray | list[float], b: np.ndarray | list[float]) -> np.ndarray:
    """``np.cross`` of two 3-vectors, the same products and differences in plain floats: a
    tenth of its per-call cost, for the hot paths that cross one pair at a time."""
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def distortion5(distortion: object) -> np.ndarray:
    """Distortion as a (5,) float64 ``k1 k2 p1 p2 k3`` (None → zeros; shorter lists zero-padded).

    Raises:
        GeometryError: more than 5 coefficients, or non-finite ones.
    """
    d = np.zeros(5, dtype=np.float64)
    if distortion is not None:
        arr = np.asarray(distortion, dtype=np.float64).ravel()
        if arr.size > 5:
            raise GeometryError(f"distortion has {arr.size} coefficients, expected at most 5")
        d[: arr.size] = arr
    if not np.all(np.isfinite(d)):
        raise GeometryError(f"distortion coefficients must be finite, got {d.tolist()}")
    return d


def check_intrinsics(K: np.ndarray) -> np.ndarray:
    """Validate a 3×3 pinhole matrix.

    Args:
        K: camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Returns:
        ``K`` as float64.

    Raises:
        GeometryError: wrong shape, non-finite, or a singular matrix.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise GeometryError(f"K must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise GeometryError("K has non-finite entries")
    if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GeometryError(f"K is singular or has non-positive focal lengths: {K.tolist()}")
    return K


def distort_normalized(xy: np.ndarray, distortion) -> np.ndarray:
    """Apply Brown–Conrady distortion to normalized image coordinates.

    Args:
        xy: (..., 2) undistorted normalized coordinates (x/z, y/z).
        distortion: ``[k1, k2, p1, p2, k3]`` (shorter lists are zero-padded) or None.

    Returns:
        (..., 2) distorted normalized coordinates.
    """
    k1, k2, p1, p2, k3 = distortion5(distortion)
    x = xy[..., 0]
    y = xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_points(uv: np.ndarray, K: np.ndarray, distortion, iterations: int = 50) -> np.ndarray:
    """Map distorted pixel coordinates to undistorted normalized coordinates.

    Solves ``distort(xy) = K⁻¹ uv`` by Gauss–Newton on the 2×2 Jacobian of the distortion model,
    started from the distorted point; converges for the CamCube's strong barrel distortion over the
    whole 200×200 image (tested).

    Args:
        uv: (N, 2) pixel coordinates (u right, v down; pixel centres at integers).
        K: 3×3 camera matrix.
        distortion: ``[k1, k2, p1, p2, k3]`` or None.
        iterations: maximum Gauss–Newton iterations.

    Returns:
        (N, 2) normalized coordinates (x/z, y/z).
    """
    K = check_intrinsics(K)
    d = distortion5(distortion)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    yd = (uv[:, 1] - cy) / fy
    xd = (uv[:, 0] - cx - s * yd) / fx
    target = np.stack([xd, yd], axis=-1)
    if not np.any(d):
        return target
    xy = target.copy()
    eps = 1e-7
    for _ in range(iterations):
        f = distort_normalized(xy, d) - target
        if np.max(np.abs(f)) < 1e-12:
            break
        jx = (distort_normalized(xy + [eps, 0.0], d) - distort_normalized(xy - [eps, 0.0], d)) / (
            2 * eps
        )
        jy = (distort_normalized(xy + [0.0, eps], d) - distort_normalized(xy - [0.0, eps], d)) / (
            2 * eps
        )
        a, b, c, e = jx[:, 0], jy[:, 0], jx[:, 1], jy[:, 1]
        det = a * e - b * c
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (e * f[:, 0] - b * f[:, 1]) / det
        dy = (-c * f[:, 0] + a * f[:, 1]) / det
        xy = xy - np.stack([dx, dy], axis=-1)
    return xy


@lru_cache(maxsize=16)
def _pixel_rays_cached(key: tuple) -> np.ndarray:
    K = np.array(key[0], dtype=np.float64).reshape(3, 3)
    distortion = np.array(key[1], dtype=np.float64)
    height, width = key[2], key[3]
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    uv = np.stack([u.ravel(), v.ravel()], axis=-1)
    xy = undistort_points(uv, K, distortion)
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=-1).reshape(height, width, 3)
    rays.setflags(write=False)
    return rays


def pixel_rays(K: np.ndarray, distortion, height: int, width: int) -> np.ndarray:
    """Ray direction of every pixel centre in the camera optical frame, scaled so that z = 1.

    Args:
        K: 3×3 camera matrix.
        distortion: ``[k1, k2, p1, p2, k3]`` or None for a pinhole camera.
        height: image rows.
        width: image columns.

    Returns:
        Read-only (H, W, 3) float64 array; ``depth_m[..., None] * rays`` are the 3-D points.
    """
    # Fast path for the per-frame callers: the raw bytes of arguments seen (and validated)
    # before; the checks and the canonical key below cost tens of µs a call.
    try:
        Kb = np.asarray(K, dtype=np.float64)
        db = None if distortion is None else np.asarray(distortion, dtype=np.float64)
        fast = (
            Kb.shape, Kb.tobytes(), None if db is None else (db.shape, db.tobytes()),
            int(height), int(width),
        )  # fmt: skip
    except (TypeError, ValueError):
        fast = None
    hit = None if fast is None else _PIXEL_RAYS_SEEN.get(fast)
    if hit is not None:
        return hit
    K = check_intrinsics(K)
    if height <= 0 or width <= 0:
        raise GeometryError(f"image size must be positive, got {height}x{width}")
    key = (
        tuple(K.ravel().tolist()),
        tuple(distortion5(distortion).tolist()),
        int(height),
        int(width),
    )
    rays = _pixel_rays_cached(key)
    if fast is not None:
        if len(_PIXEL_RAYS_SEEN) >= 16:
            _PIXEL_RAYS_SEEN.clear()
        _PIXEL_RAYS_SEEN[fast] = rays
    return rays


_PIXEL_RAYS_SEEN: dict[tuple, np.ndarray] = {}


def backproject(depth_m: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """3-D points in the camera frame from z-depth and per-pixel rays.

    Args:
        depth_m: (H, W) z-depth along the optical axis in metres, NaN = invalid.
        rays: (H, W, 3) rays from :func:`pixel_rays`.

    Returns:
        (H, W, 3) float64 points; invalid pixels are NaN.
    """
    if depth_m.shape != rays.shape[:2]:
        raise GeometryError(f"depth shape {depth_m.shape} does not match rays {rays.shape[:2]}")
    return depth_m.astype(np.float64)[..., None] * rays


def project(points_camera: np.ndarray, K: np.ndarray, distortion=None) -> np.ndarray:
    """Project camera-frame points to (distorted) pixel coordinates.

    Args:
        points_camera: (N, 3) points with z > 0.
        K: 3×3 camera matrix.
        distortion: ``[k1, k2, p1, p2, k3]`` or None.

    Returns:
        (N, 2) pixel coordinates (u, v).
    """
    K = check_intrinsics(K)
    p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    xy = p[:, :2] / p[:, 2:3]
    xyd = distort_normalized(xy, distortion)
    u = K[0, 0] * xyd[:, 0] + K[0, 1] * xyd[:, 1] + K[0, 2]
    v = K[1, 1] * xyd[:, 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def check_pose(T: np.ndarray, name: str = "pose", tol: float = 1e-6) -> np.ndarray:
    """Validate a 4×4 rigid transform.

    Raises:
        GeometryError: wrong shape, non-finite, bottom row not [0 0 0 1], or rotation not orthonormal.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise GeometryError(f"{name} must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise GeometryError(f"{name} has non-finite entries")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise GeometryError(f"{name} bottom row must be [0,0,0,1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise GeometryError(f"{name} rotation is not a proper rotation matrix")
    return T


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map (..., 3) points from frame b to frame a with a 4×4 ``T_a_b``."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_pose(T_a_b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``T_b_a``."""
    R = T_a_b[:3, :3]
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ T_a_b[:3, 3]
    return T


def rotation_about_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """3×3 rotation by ``angle_rad`` about a unit ``axis`` (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise GeometryError("rotation axis has zero length")
    a = a / n
    Kx = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * Kx + (1.0 - np.cos(angle_rad)) * (Kx @ Kx)


def rotate_pose_about(
    T_world_camera: np.ndarray, axis_world: np.ndarray, angle_rad: float, pivot_world_m: np.ndarray
) -> np.ndarray:
    """Rotate a pose by ``angle_rad`` about the world axis ``axis_world`` through ``pivot_world_m``.

    The one rotation helper of the project (the NBV of the paper, Sec. 2.3, and every baseline
    move). The pivot keeps its coordinates in the rotated camera frame.

    Args:
        T_world_camera: (4, 4) pose to rotate.
        axis_world: rotation axis in the world frame (normalised here).
        angle_rad: right-handed angle [rad].
        pivot_world_m: (3,) point the axis passes through, world frame [m].

    Returns:
        The rotated (4, 4) ``T_world_camera``.
    """
    R = rotation_about_axis(np.asarray(axis_world, dtype=np.float64), float(angle_rad))
    p = np.asarray(pivot_world_m, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = R @ np.asarray(T_world_camera, dtype=np.float64)[:3, :3]
    T[:3, 3] = R @ (np.asarray(T_world_camera, dtype=np.float64)[:3, 3] - p) + p
    return T


def look_at(
    eye_world: np.ndarray, target_world: np.ndarray, up_world=(0.0, 0.0, 1.0)
) -> np.ndarray:
    """Camera pose ``T_world_camera`` (optical frame) at ``eye`` looking at ``target``.

    The optical z axis points at the target; image "up" (−y) is as close to ``up_world`` as possible.
    """
    eye = np.asarray(eye_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - eye
    nz = np.linalg.norm(z)
    if nz < 1e-12:
        raise GeometryError("look_at: eye and target coincide")
    z /= nz
    up = np.asarray(up_world, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
