"""The paper's next best view (Sec. 2.3) and the choices it leaves open (docs/planner.md).

The paper, exactly: m = the median jump-edge point of the region (camera frame, a vector from the
camera centre), m̂ = m/‖m‖ the current viewing direction, axis = n × m̂ with n the normal of the
occluding (nearer) plane for an occlusion or of the containing plane for an ambiguity, and the
camera pose is rotated by 45° (10° for the incremental variant) about that axis through m.

A rotation R about an axis through the pivot m, expressed in the current camera frame, moves the
camera to ``T_camera_goal = [R | m − R·m]``; in the goal frame the pivot is ``Rᵀ(m − (m − R·m)) =
m``: the same coordinates, hence the same pixel and the same distance (a pure rotation about the
pivot, the paper's Fig. 4(a)).

Open choices, each a named parameter of :class:`plantnbv.planner.config.NBVParams`:

- ``sign_rule``: "paper" takes +angle about n × m̂ (a right-handed rotation, which turns the
  viewing direction towards −n, i.e. the camera towards the plane's frontal view); "reveal"
  takes the sign whose camera displacement points towards the far side of the edge (the
  occluded leaf / the deeper of two merged leaves): moving towards the far side makes nearer
  surfaces slide in the image relative to deeper ones so that the deeper surface emerges from
  behind the edge (motion parallax).
- ``axis_rule``: "paper" (n × m̂) or "far_side": (−m̂) × far for every region, which swings the
  camera straight towards the far side of the edge whatever the plane's tilt.
- degenerate axis (n within ``degenerate_deg`` of ±m̂, a frontal plane): the axis is
  (−m̂) × far, which moves the camera towards the far side; without a far side, the camera's x
  axis made ⟂ m̂ (a vertical swing).
- ``keep_working_distance``: slide the goal camera along its ray through the pivot into the
  15–20 cm range (the pivot keeps its pixel).
- ``reaim``: additionally turn the optical axis onto the pivot (separately named; it moves the
  pivot to the principal point).
- candidates: (sign, angle), (−sign, angle), then the same for each fallback angle; the first
  that keeps ``min_plane_clearance_m`` in front of the reference plane and that the arm bridge
  reports reachable wins.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from plantnbv.common.geometry import rotation_about_axis
from plantnbv.planner.config import NBVParams
from plantnbv.planner.errors import PlannerError
from plantnbv.planner.regions import JumpRegion


class DegenerateAxisError(PlannerError):
    """n × m̂ vanishes: the plane is seen exactly frontally; the paper's axis is undefined."""


@dataclass(frozen=True, eq=False)
class NBVGoalPose:
    """A next-best-view candidate.

    Attributes:
        T_world_camera: goal pose of the camera optical frame.
        axis_world: unit rotation axis (world), the rotation is right-handed about it.
        angle_rad: signed rotation angle about ``axis_world``.
        pivot_world_m: the median jump-edge point the rotation is about [m].
        axis_rule: "paper" (n × m̂), "far_side" or "camera_x" (degenerate fallbacks).
        distance_shift_m: slide towards the pivot applied to keep the working distance [m].
        region: the region it serves.
    """

    T_world_camera: np.ndarray
    axis_world: np.ndarray
    angle_rad: float
    pivot_world_m: np.ndarray
    axis_rule: str
    distance_shift_m: float
    region: JumpRegion = field(repr=False)


def rotate_about_pivot(
    T_world_camera: np.ndarray,
    pivot_camera_m: np.ndarray,
    axis_camera: np.ndarray,
    angle_rad: float,
) -> np.ndarray:
    """Rotate a camera pose by ``angle_rad`` about ``axis_camera`` through ``pivot_camera_m``.

    Args:
        T_world_camera: current pose.
        pivot_camera_m: pivot in the current camera frame [m].
        axis_camera: rotation axis in the current camera frame (normalised here).
        angle_rad: right-handed angle.

    Returns:
        The goal ``T_world_camera``; the pivot has the same camera coordinates in it.
    """
    R = rotation_about_axis(axis_camera, angle_rad)
    m = np.asarray(pivot_camera_m, dtype=np.float64)
    T_cam_goal = np.eye(4)
    T_cam_goal[:3, :3] = R
    T_cam_goal[:3, 3] = m - R @ m
    return T_world_camera @ T_cam_goal


def paper_axis(median_point_camera_m: np.ndarray, normal_camera: np.ndarray) -> np.ndarray:
    """The paper's rotation axis n × m̂ (unit), camera frame.

    Raises:
        DegenerateAxisError: n ∥ m̂ (‖n × m̂‖ < 1e-9).
    """
    m = np.asarray(median_point_camera_m, dtype=np.float64)
    mhat = m / np.linalg.norm(m)
    a = np.cross(np.asarray(normal_camera, dtype=np.float64), mhat)
    na = np.linalg.norm(a)
    if na < 1e-9:
        raise DegenerateAxisError(f"normal {np.round(normal_camera, 4).tolist()} is parallel to m̂")
    return a / na


def paper_nbv(
    T_world_camera: np.ndarray,
    median_point_camera_m: np.ndarray,
    normal_camera: np.ndarray,
    angle_rad: float = np.radians(45.0),
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's NBV, verbatim: rotate by ``angle_rad`` about n × m̂ through m.

    Returns:
        (goal ``T_world_camera``, unit axis in the camera frame).
    """
    axis = paper_axis(median_point_camera_m, normal_camera)
    return rotate_about_pivot(T_world_camera, median_point_camera_m, axis, angle_rad), axis


def choose_axis(region: JumpRegion, params: NBVParams) -> tuple[np.ndarray, float, str]:
    """Rotation axis (camera frame), sign and the rule that produced them.

    Returns:
        (unit axis, sign ±1, rule) with rule "paper", "far_side" or "camera_x".
    """
    m = region.median_point_m
    mhat = m / np.linalg.norm(m)
    raw = np.cross(region.normal, mhat)
    far = region.far_direction
    if params.axis_rule == "far_side" and np.linalg.norm(far) > 0.5:
        axis = np.cross(-mhat, far)
        return axis / np.linalg.norm(axis), 1.0, "far_side"
    if np.linalg.norm(raw) >= np.sin(np.radians(params.degenerate_deg)):
        axis = raw / np.linalg.norm(raw)
        sign = 1.0
        if params.sign_rule == "reveal" and np.linalg.norm(far) > 0.5:
            # Direction the camera centre starts to move for +angle: axis × (−m̂) (from the pivot).
            move = np.cross(axis, -mhat)
            sign = 1.0 if move @ far >= 0 else -1.0
        return axis, sign, "paper"
    if np.linalg.norm(far) > 0.5:
        axis = np.cross(-mhat, far)
        return axis / np.linalg.norm(axis), 1.0, "far_side"
    x = np.array([1.0, 0.0, 0.0]) - mhat[0] * mhat
    axis = np.cross(mhat, x / np.linalg.norm(x))
    return axis / np.linalg.norm(axis), 1.0, "camera_x"


def _as_bool(reply) -> tuple[bool, str]:
    if isinstance(reply, (bool, np.bool_)):
        return bool(reply), "" if reply else "unreachable"
    ok = bool(getattr(reply, "reachable", False))
    return ok, str(getattr(reply, "reason", "")) or ("" if ok else "unreachable")


def plan_region(
    region: JumpRegion,
    T_world_camera: np.ndarray,
    params: NBVParams,
    reachable: Callable[[np.ndarray, np.ndarray], object] | None = None,
    plane_world: tuple[np.ndarray, float] | None = None,
) -> tuple[NBVGoalPose | None, list[str]]:
    """Goal for one region, trying the candidates in order.

    Args:
        region: the region (camera frame).
        T_world_camera: current camera pose.
        params: NBV parameters.
        reachable: ``reachable(T_world_camera, pivot_world_m) -> bool`` or a reply with
            ``.reachable`` and ``.reason``; exceptions count as unreachable. None: every pose
            is reachable. The pivot lets the arm side check the move's path, not only the pose.
        plane_world: (n, d) of the reference plane in the world, for the clearance check
            (default: the region's plane through its median point).

    Returns:
        (the first acceptable goal or None, one note per rejected candidate).
    """
    m = region.median_point_m
    dist = float(np.linalg.norm(m))
    mhat = m / dist
    axis, sign, rule = choose_axis(region, params)
    R_wc, t_wc = T_world_camera[:3, :3], T_world_camera[:3, 3]
    if plane_world is None:
        n_w = R_wc @ region.normal
        plane_world = (n_w, -float(n_w @ (R_wc @ m + t_wc)))
    angles = [params.angle_deg, *params.fallback_angles_deg]
    notes: list[str] = []
    seen: set[tuple[float, float]] = set()
    for ang in angles:
        for s in (sign, -sign):
            if (s, ang) in seen:
                continue
            seen.add((s, ang))
            theta = s * np.radians(ang)
            T = rotate_about_pivot(T_world_camera, m, axis, theta)
            shift = 0.0
            if params.keep_working_distance:
                lo, hi = params.working_distance_m
                target = min(max(dist, lo), hi)
                shift = dist - target
                if shift != 0.0:
                    Tz = np.eye(4)
                    Tz[:3, 3] = shift * mhat
                    T = T @ Tz
            if params.reaim:
                z = np.array([0.0, 0.0, 1.0])
                a = np.cross(z, mhat)
                if np.linalg.norm(a) > 1e-12:
                    Rf = np.eye(4)
                    Rf[:3, :3] = rotation_about_axis(a, float(np.arccos(np.clip(mhat[2], -1, 1))))
                    T = T @ Rf
            n_w, d_w = plane_world
            clearance = float(n_w @ T[:3, 3] + d_w)
            label = f"{'+' if s > 0 else '-'}{ang:g}deg"
            if clearance < params.min_plane_clearance_m:
                notes.append(
                    f"{label}: {clearance * 100:.1f} cm in front of the plane "
                    f"(< {params.min_plane_clearance_m * 100:.1f} cm)"
                )
                continue
            if reachable is not None:
                try:
                    ok, why = _as_bool(reachable(T, R_wc @ m + t_wc))
                except Exception as exc:  # noqa: BLE001 - the bridge may fail in any way
                    ok, why = False, f"reachability query failed: {exc}"
                if not ok:
                    notes.append(f"{label}: {why}")
                    continue
            return (
                NBVGoalPose(
                    T_world_camera=T,
                    axis_world=R_wc @ axis,
                    angle_rad=float(theta),
                    pivot_world_m=R_wc @ m + t_wc,
                    axis_rule=rule,
                    distance_shift_m=float(shift),
                    region=region,
                ),
                notes,
            )
    return None, notes


def order_regions(regions: list[JumpRegion], priority: str) -> list[JumpRegion]:
    """Regions in the order they are served (``NBVParams.priority``)."""
    cands = [r for r in regions if r.kind in ("occlusion", "ambiguity")]
    if priority == "n_points":
        return sorted(cands, key=lambda r: -r.n_points)
    if priority == "ambiguity_first":
        return sorted(cands, key=lambda r: (r.kind != "ambiguity", -r.n_points))
    if priority == "occlusion_first":
        return sorted(cands, key=lambda r: (r.kind != "occlusion", -r.n_points))
    # "center": the region seen closest to the optical axis first.
    return sorted(cands, key=lambda r: -r.median_point_m[2] / np.linalg.norm(r.median_point_m))
