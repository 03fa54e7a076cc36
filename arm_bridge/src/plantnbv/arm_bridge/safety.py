"""Every safety rule a goal and its path must pass before a command leaves the bridge.

The rules (docs/arm_bridge.md, "Safety") and their entry points:

* :func:`check_goal` — a goal as received: finite, rigid, stamped neither older than
  ``goal_timeout_s`` nor later than ``max_clock_skew_s`` ahead of the bridge clock, from an allowed
  ``planner_id`` when that list is set;
* :func:`check_pivot` — the goal's pivot lies in front of the goal camera, within the working
  range ``[pivot_min_distance_m, pivot_max_distance_m]`` and ``pivot_max_off_axis_rad`` of its
  optical axis (a sender cannot park the pivot on the camera to switch the clearance rule off);
* :func:`check_camera_positions` — the camera origin stays inside the workspace box at the goal and
  at every path sample, and keeps ``min_plant_distance_m`` from the plant: the configured plant
  box (what the bridge knows of the cell) and, as an additional constraint, the goal's pivot. A
  path that starts closer than the minimum (a start view at 0.14 m) may not get closer still;
* :func:`check_path` — the sampled trajectory against joint position, velocity and acceleration
  limits, then the camera positions along it.

Every refusal is a :class:`~plantnbv.arm_bridge.errors.SafetyError` carrying a
:class:`~plantnbv.common.messages.ReasonCode`.
"""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError, SafetyError
from plantnbv.arm_bridge.trajectory import Trajectory, TrajectoryLimits, check_trajectory_limits
from plantnbv.common.messages import ReasonCode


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
        max_clock_skew_s: goals stamped more than this ahead of the bridge clock are refused
            (``future``) [s]; the allowance for clocks of two hosts that disagree.
        pivot_min_distance_m: the pivot must lie at least this far in front of the goal camera,
            along its optical axis [m] (the near end of the working range).
        pivot_max_distance_m: and at most this far from it [m] (the far end).
        pivot_max_off_axis_rad: and within this angle of the optical axis [rad] (the camera's
            half field of view, diagonal).
        pivot_path_margin_m: along the path the camera may come at most this much nearer the
            goal's pivot than a turn about it would, whose distance goes from the start's to the
            goal's [m] (a path that cuts in sweeps through the plant about it).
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
    max_clock_skew_s: float = 0.5
    pivot_min_distance_m: float = 0.10
    pivot_max_distance_m: float = 1.0
    pivot_max_off_axis_rad: float = 0.8
    pivot_path_margin_m: float = 0.05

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
        for name in (
            "min_plant_distance_m",
            "distance_tolerance_m",
            "max_clock_skew_s",
            "pivot_min_distance_m",
            "pivot_max_distance_m",
            "pivot_max_off_axis_rad",
            "pivot_path_margin_m",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ArmConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.pivot_min_distance_m >= self.pivot_max_distance_m:
            raise ArmConfigError(
                "pivot_min_distance_m must be < pivot_max_distance_m, got "
                f"{self.pivot_min_distance_m} / {self.pivot_max_distance_m}"
            )
        if not (isinstance(self.goal_timeout_s, int | float) and self.goal_timeout_s > 0):
            raise ArmConfigError(f"goal_timeout_s must be > 0 [s], got {self.goal_timeout_s!r}")
        allowed = self.allowed_planners
        if isinstance(allowed, str):
            allowed = (allowed,)
        if not all(isinstance(a, str) for a in allowed):
            raise ArmConfigError(f"allowed_planners must be strings, got {allowed!r}")
        object.__setattr__(self, "allowed_planners", tuple(allowed))


def check_goal(
    cfg: SafetyConfig,
    T_world_camera_goal,
    pivot_m,
    planner_id: str,
    stamp_ns: int,
    now_ns: int,
) -> None:
    """Refuse a goal before planning: non-finite values, not rigid, stale, future, unknown sender.

    A goal's pivot is required and must be finite (a NaN or inf pivot is ``non_finite``; only a
    reachability query may omit it, with NaN).

    Raises:
        SafetyError: ``non_finite``, ``bad_goal``, ``stale``, ``future`` or ``unknown_sender``.
    """
    T = np.asarray(T_world_camera_goal, dtype=np.float64)
    if T.shape != (4, 4):
        raise SafetyError(ReasonCode.BAD_GOAL, f"goal pose must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise SafetyError(ReasonCode.NON_FINITE, "goal pose has NaN/inf entries")
    if pivot_m is not None:
        p = np.asarray(pivot_m, dtype=np.float64)
        if p.shape != (3,):
            raise SafetyError(ReasonCode.BAD_GOAL, f"goal pivot must be 3 values, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise SafetyError(ReasonCode.NON_FINITE, "goal pivot has NaN/inf entries")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0:
        raise SafetyError(ReasonCode.BAD_GOAL, "goal rotation is not a proper rotation matrix")
    age_s = (int(now_ns) - int(stamp_ns)) * 1e-9
    if age_s > cfg.goal_timeout_s:
        raise SafetyError(
            ReasonCode.STALE,
            f"goal is {age_s:.2f} s old, older than goal_timeout_s={cfg.goal_timeout_s}",
        )
    if -age_s > cfg.max_clock_skew_s:
        raise SafetyError(
            ReasonCode.FUTURE,
            f"goal is stamped {-age_s:.2f} s in the future, more than "
            f"max_clock_skew_s={cfg.max_clock_skew_s}",
        )
    if cfg.allowed_planners and planner_id not in cfg.allowed_planners:
        raise SafetyError(
            ReasonCode.UNKNOWN_SENDER,
            f"planner_id {planner_id!r} not in allowed_planners {list(cfg.allowed_planners)}",
        )


def pivot_query(pivot_m) -> np.ndarray | None:
    """A reachability query's pivot: None for "the pose only" (all NaN), else a finite (3,) array.

    Raises:
        SafetyError: ``non_finite`` for inf or a partly NaN pivot, ``bad_goal`` for a wrong shape.
    """
    if pivot_m is None:
        return None
    p = np.asarray(pivot_m, dtype=np.float64)
    if p.shape != (3,):
        raise SafetyError(ReasonCode.BAD_GOAL, f"pivot must be 3 values, got shape {p.shape}")
    if np.all(np.isnan(p)):
        return None
    if not np.all(np.isfinite(p)):
        raise SafetyError(
            ReasonCode.NON_FINITE, "pivot has inf or partly NaN entries (all NaN means no pivot)"
        )
    return p


def check_pivot(cfg: SafetyConfig, T_world_camera_goal, pivot_m) -> None:
    """The pivot must lie in front of the goal camera, within the working range and field of view.

    Raises:
        SafetyError: ``pivot``.
    """
    T = np.asarray(T_world_camera_goal, dtype=np.float64)
    rel = T[:3, :3].T @ (np.asarray(pivot_m, dtype=np.float64) - T[:3, 3])  # camera frame
    depth_m = float(rel[2])
    dist_m = float(np.linalg.norm(rel))
    off_axis_rad = math.atan2(float(np.hypot(rel[0], rel[1])), depth_m)
    if not (
        depth_m >= cfg.pivot_min_distance_m
        and dist_m <= cfg.pivot_max_distance_m
        and off_axis_rad <= cfg.pivot_max_off_axis_rad
    ):
        raise SafetyError(
            ReasonCode.PIVOT,
            f"pivot at {np.round(rel, 3).tolist()} m in the goal camera frame (depth "
            f"{depth_m:.3f} m, {math.degrees(off_axis_rad):.0f}° off axis) is not in front of the "
            f"camera within [{cfg.pivot_min_distance_m}, {cfg.pivot_max_distance_m}] m and "
            f"{math.degrees(cfg.pivot_max_off_axis_rad):.0f}°",
        )


def classify_undecodable_goal(raw: bytes) -> tuple[int, str, ReasonCode]:
    """What can be said of a goal payload the codec refused: its seq, planner_id and cause.

    The cause is ``non_finite`` when one of its float arrays holds NaN/inf (a goal the sender
    built from bad numbers), else ``bad_goal``. Reads the raw msgpack map, never error text.

    Returns:
        ``(seq, planner_id, code)``; seq -1 and planner_id "" when the payload does not say.
    """
    try:
        body = msgpack.unpackb(raw, raw=False)
    except Exception:  # noqa: BLE001 - any garbage: nothing to read
        return -1, "", ReasonCode.BAD_GOAL
    if not isinstance(body, dict):
        return -1, "", ReasonCode.BAD_GOAL
    seq = body.get("seq", -1)
    seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else -1
    pid = body.get("planner_id", "")
    pid = pid if isinstance(pid, str) else ""
    for value in body.values():
        if (
            isinstance(value, dict)
            and value.get("dtype") == "float64"
            and isinstance(value.get("data"), bytes)
            and len(value["data"]) % 8 == 0
            and not np.all(np.isfinite(np.frombuffer(value["data"], dtype="<f8")))
        ):
            return seq, pid, ReasonCode.NON_FINITE
    return seq, pid, ReasonCode.BAD_GOAL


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


def _sample_name(i: int, n_samples: int) -> str:
    """How a refusal names sample ``i`` of a path of ``n_samples`` (the last is the goal)."""
    return "the goal" if i == n_samples - 1 else f"path sample {i}/{n_samples - 1}"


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
        raise SafetyError(
            ReasonCode.WORKSPACE,
            f"camera at {np.round(p[i], 3).tolist()} m ({_sample_name(i, len(p))}) is outside "
            "the workspace box "
            f"{list(cfg.workspace_min_m)}..{list(cfg.workspace_max_m)}",
        )
    d = plant_distance(cfg, p, pivot_m)
    if not np.all(np.isfinite(d)):
        return
    limit = min(cfg.min_plant_distance_m, float(d[0])) - cfg.distance_tolerance_m
    if np.any(d[1:] < limit):
        i = int(np.argmin(d[1:])) + 1
        raise SafetyError(
            ReasonCode.PLANT_DISTANCE,
            f"camera comes {d[i]:.3f} m from the plant ({_sample_name(i, len(p))}); minimum is "
            f"{cfg.min_plant_distance_m} m",
        )
    if cfg.use_goal_pivot and pivot_m is not None and len(p) > 2:
        # A move about the pivot changes its distance from the start's to the goal's along the
        # arc (the arc path interpolates it); a joint-space path that cuts in nearer than that by
        # more than the margin sweeps through what lies about the pivot (the plant's middle, for
        # a view of the whole plant, is 0.3 m away). The samples are about evenly spaced in time.
        dp = np.linalg.norm(p - np.asarray(pivot_m, dtype=np.float64), axis=-1)
        along = np.linspace(float(dp[0]), float(dp[-1]), len(dp))
        inner = np.maximum(along - cfg.pivot_path_margin_m, limit)
        cut = (along - dp)[1:-1]
        if np.any(dp[1:-1] < inner[1:-1] - cfg.distance_tolerance_m):
            i = int(np.argmax(np.where(dp[1:-1] < inner[1:-1], cut, -np.inf))) + 1
            raise SafetyError(
                ReasonCode.PLANT_DISTANCE,
                f"camera comes {dp[i]:.3f} m from the goal's pivot ({_sample_name(i, len(p))}), "
                f"{along[i] - dp[i]:.3f} m nearer than a turn about it from "
                f"{dp[0]:.3f} to {dp[-1]:.3f} m; at most {cfg.pivot_path_margin_m} m is allowed",
            )


def check_path(
    cfg: SafetyConfig,
    traj: Trajectory,
    limits: TrajectoryLimits,
    lower_rad: np.ndarray,
    upper_rad: np.ndarray,
    camera_positions_m: np.ndarray,
    pivot_m=None,
) -> float:
    """Check a sampled trajectory: joint limits first, then the camera positions along it.

    Args:
        cfg: the safety limits.
        traj: the trajectory.
        limits: velocity and acceleration limits.
        lower_rad, upper_rad: joint limits (7,) [rad].
        camera_positions_m: (N, 3) camera origin (world) at each sample of ``traj`` [m].
        pivot_m: the goal's pivot (world) or None.

    Returns:
        The smallest camera–plant distance along the path [m] (inf: no plant known).

    Raises:
        SafetyError: ``joint_limits``, ``velocity_limits``, ``acceleration_limits``,
            ``workspace`` or ``plant_distance``.
    """
    problems = check_trajectory_limits(traj, limits, lower_rad, upper_rad)
    if problems:
        raise SafetyError(problems[0].code, "; ".join(p.text for p in problems))
    check_camera_positions(cfg, camera_positions_m, pivot_m)
    return float(np.min(plant_distance(cfg, camera_positions_m, pivot_m)))
