"""Safety rules every goal and every path must pass before a command leaves the bridge.

Rules (docs/arm_bridge.md §Safety):

* goals with non-finite values, older than ``goal_timeout_s``, or from a ``planner_id`` outside
  ``allowed_planners`` (when that list is non-empty) are refused;
* the camera origin must stay inside the workspace box ``[workspace_min_m, workspace_max_m]``
  (world frame) at the goal and at every sample of the path;
* the camera origin must keep ``min_plant_distance_m`` (15 cm) from the plant: from the goal's
  pivot point (the median jump-edge point, on the plant) and from an optional keep-out box. A path
  that starts closer than the minimum (e.g. a start view at 0.14 m) may not get closer still;
* trajectories are re-checked against joint position, velocity and acceleration limits
  (:func:`plantnbv.arm_bridge.trajectory.check_trajectory_limits`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError, SafetyError


def _vec3(value, name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ArmConfigError(f"{name} must be 3 finite numbers [m], got {value!r}")
    return tuple(float(v) for v in arr)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Safety limits of the bridge.

    Attributes:
        workspace_min_m: lower corner of the camera workspace box, world frame [m].
        workspace_max_m: upper corner [m]. The default admits the plant views of the simulator
            (pots at x 0.45–0.65, y ±0.2; views 0.15–0.20 m from leaves at z 0.10–0.30, tilted by
            up to 75°) and keeps the camera 5 cm above the table (z = 0).
        min_plant_distance_m: minimum distance of the camera origin from the plant [m].
        use_goal_pivot: treat the goal's ``pivot_m`` as a point of the plant.
        plant_box_min_m: optional plant keep-out box lower corner (world) [m]; None = no box.
        plant_box_max_m: its upper corner [m].
        distance_tolerance_m: slack on the distance rule for numerical noise [m].
        goal_timeout_s: goals older than this (``stamp_ns`` vs. the bridge clock) are refused [s].
        allowed_planners: ``planner_id`` values accepted; empty = accept any sender.
    """

    workspace_min_m: tuple = (0.05, -0.7, 0.05)
    workspace_max_m: tuple = (1.0, 0.7, 1.2)
    min_plant_distance_m: float = 0.15
    use_goal_pivot: bool = True
    plant_box_min_m: tuple | None = None
    plant_box_max_m: tuple | None = None
    distance_tolerance_m: float = 0.002
    goal_timeout_s: float = 5.0
    allowed_planners: tuple = ()

    def __post_init__(self) -> None:
        lo = _vec3(self.workspace_min_m, "workspace_min_m")
        hi = _vec3(self.workspace_max_m, "workspace_max_m")
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ArmConfigError(f"workspace box must have min < max, got {lo} / {hi}")
        object.__setattr__(self, "workspace_min_m", lo)
        object.__setattr__(self, "workspace_max_m", hi)
        if (self.plant_box_min_m is None) != (self.plant_box_max_m is None):
            raise ArmConfigError("plant_box_min_m and plant_box_max_m must be given together")
        if self.plant_box_min_m is not None:
            pl = _vec3(self.plant_box_min_m, "plant_box_min_m")
            ph = _vec3(self.plant_box_max_m, "plant_box_max_m")
            if not all(a <= b for a, b in zip(pl, ph, strict=True)):
                raise ArmConfigError(f"plant box must have min <= max, got {pl} / {ph}")
            object.__setattr__(self, "plant_box_min_m", pl)
            object.__setattr__(self, "plant_box_max_m", ph)
        for name in ("min_plant_distance_m", "distance_tolerance_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ArmConfigError(f"{name} must be a finite number >= 0 [m], got {v!r}")
        if not (isinstance(self.goal_timeout_s, int | float) and self.goal_timeout_s > 0):
            raise ArmConfigError(f"goal_timeout_s must be > 0 [s], got {self.goal_timeout_s!r}")
        allowed = self.allowed_planners
        if isinstance(allowed, str):
            allowed = (allowed,)
        if not all(isinstance(a, str) for a in allowed):
            raise ArmConfigError(f"allowed_planners must be strings, got {allowed!r}")
        object.__setattr__(self, "allowed_planners", tuple(allowed))


def check_goal_fields(
    cfg: SafetyConfig,
    T_world_camera_goal,
    pivot_m,
    planner_id: str,
    stamp_ns: int,
    now_ns: int,
) -> None:
    """Refuse a goal before planning: non-finite values, stale, unknown sender.

    Raises:
        SafetyError: with reason ``non_finite``, ``stale``, ``unknown_sender`` or ``bad_goal``.
    """
    T = np.asarray(T_world_camera_goal, dtype=np.float64)
    if T.shape != (4, 4):
        raise SafetyError("bad_goal", f"goal pose must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise SafetyError("non_finite", "goal pose has NaN/inf entries")
    if pivot_m is not None and not np.all(np.isfinite(np.asarray(pivot_m, dtype=np.float64))):
        raise SafetyError("non_finite", "goal pivot has NaN/inf entries")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0:
        raise SafetyError("bad_goal", "goal rotation is not a proper rotation matrix")
    age_s = (now_ns - int(stamp_ns)) * 1e-9
    if age_s > cfg.goal_timeout_s:
        raise SafetyError(
            "stale", f"goal is {age_s:.2f} s old, older than goal_timeout_s={cfg.goal_timeout_s}"
        )
    if cfg.allowed_planners and planner_id not in cfg.allowed_planners:
        raise SafetyError(
            "unknown_sender",
            f"planner_id {planner_id!r} not in allowed_planners {list(cfg.allowed_planners)}",
        )


def _box_distance(p: np.ndarray, lo, hi) -> np.ndarray:
    """Euclidean distance of points (N, 3) from an axis-aligned box (0 inside)."""
    d = np.maximum(np.maximum(np.asarray(lo) - p, p - np.asarray(hi)), 0.0)
    return np.linalg.norm(d, axis=-1)


def plant_distance(cfg: SafetyConfig, p_world: np.ndarray, pivot_m=None) -> np.ndarray:
    """Distance [m] of camera positions (N, 3) from the plant (pivot point and/or box); inf if none."""
    p = np.atleast_2d(np.asarray(p_world, dtype=np.float64))
    d = np.full(p.shape[0], np.inf)
    if cfg.use_goal_pivot and pivot_m is not None:
        d = np.minimum(d, np.linalg.norm(p - np.asarray(pivot_m, dtype=np.float64), axis=-1))
    if cfg.plant_box_min_m is not None:
        d = np.minimum(d, _box_distance(p, cfg.plant_box_min_m, cfg.plant_box_max_m))
    return d


def check_camera_positions(cfg: SafetyConfig, p_world: np.ndarray, pivot_m=None) -> None:
    """Check camera positions along a path (first row = start, last row = goal).

    Raises:
        SafetyError: ``workspace`` when a position leaves the box, ``plant_distance`` when the
            camera comes closer to the plant than allowed.
    """
    p = np.atleast_2d(np.asarray(p_world, dtype=np.float64))
    lo = np.asarray(cfg.workspace_min_m)
    hi = np.asarray(cfg.workspace_max_m)
    outside = np.any((p < lo) | (p > hi), axis=1)
    # The start sample is where the arm already is; only refuse leaving the box, not being out.
    if np.any(outside[1:]):
        i = int(np.argmax(outside[1:])) + 1
        where = "the goal" if i == len(p) - 1 else f"path sample {i}/{len(p) - 1}"
        raise SafetyError(
            "workspace",
            f"camera at {np.round(p[i], 3).tolist()} m ({where}) is outside the workspace box "
            f"{list(cfg.workspace_min_m)}..{list(cfg.workspace_max_m)}",
        )
    d = plant_distance(cfg, p, pivot_m)
    if not np.all(np.isfinite(d)):
        return
    limit = min(cfg.min_plant_distance_m, float(d[0])) - cfg.distance_tolerance_m
    if np.any(d[1:] < limit):
        i = int(np.argmin(d[1:])) + 1
        where = "the goal" if i == len(p) - 1 else f"path sample {i}/{len(p) - 1}"
        raise SafetyError(
            "plant_distance",
            f"camera comes {d[i]:.3f} m from the plant ({where}); minimum is "
            f"{cfg.min_plant_distance_m} m",
        )
