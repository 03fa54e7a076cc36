"""Goal → joint trajectory: IK, trajectory, and every safety check (a pure core).

:func:`plan_goal` is what the node calls for an ``NBVGoal``; :func:`check_reachability` answers
the ``arm/reachable`` queryable. Neither touches Zenoh or a driver.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError, IKError, SafetyError
from plantnbv.arm_bridge.ik import IKConfig, IKResult, solve_ik_world
from plantnbv.arm_bridge.kinematics import frame_pose
from plantnbv.arm_bridge.model import WamModel
from plantnbv.arm_bridge.safety import SafetyConfig, check_camera_positions
from plantnbv.arm_bridge.trajectory import (
    Trajectory,
    TrajectoryLimits,
    check_trajectory_limits,
    plan_joint_trajectory,
    plan_stop,
)


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """A checked plan.

    Attributes:
        q_goal: (7,) goal configuration [rad].
        trajectory: the sampled trajectory from the current state to ``q_goal``.
        ik: the IK result for the goal.
        via: ``"direct"`` or ``"retreat"`` (path through backed-off camera poses).
        min_plant_distance_m: smallest camera–plant distance along the path [m] (inf: no plant).
    """

    q_goal: np.ndarray
    trajectory: Trajectory
    ik: IKResult
    via: str
    min_plant_distance_m: float


def camera_poses_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera poses (N, 4, 4) in the world for configurations (N, 7), batched.

    The same product pinocchio forms for the serial chain — per joint its placement in the parent,
    then the rotation about its z axis, then the camera frame's placement on joint 7 — evaluated
    for all N configurations at once with numpy, since a path check needs the camera at every
    trajectory sample (hundreds per move) and one pinocchio call per sample costs ~6 µs of
    Python overhead each. Equal to :func:`frame_pose` to rounding (tested).
    """
    q = np.atleast_2d(np.asarray(q_path, dtype=np.float64))
    model = wam.model
    n = len(q)
    T = np.broadcast_to(wam.T_world_base, (n, 4, 4)).copy()
    rz = np.zeros((n, 4, 4))
    rz[:, 2, 2] = rz[:, 3, 3] = 1.0
    for j in range(1, model.njoints):
        c, s_ = np.cos(q[:, j - 1]), np.sin(q[:, j - 1])
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = c, -s_, s_, c
        T = T @ model.jointPlacements[j].homogeneous @ rz
    frame = model.frames[wam.frame_id("camera")]
    if frame.parentJoint != model.njoints - 1:
        raise ArmConfigError("the camera frame must hang on the last joint")
    return T @ frame.placement.homogeneous


def camera_positions_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera origins (N, 3) in the world for configurations (N, 7)."""
    return camera_poses_world(wam, q_path)[:, :3, 3]


def _check_path(wam, traj, limits, safety, pivot_m) -> float:
    problems = check_trajectory_limits(traj, limits, wam.lower_rad, wam.upper_rad)
    if problems:
        kind = problems[0].split(":")[0]
        reason = {
            "position limit": "joint_limits",
            "velocity limit": "velocity_limits",
            "acceleration limit": "acceleration_limits",
        }.get(kind, "joint_limits")
        raise SafetyError(reason, "; ".join(problems))
    p = camera_positions_world(wam, traj.q_rad)
    check_camera_positions(safety, p, pivot_m)
    from plantnbv.arm_bridge.safety import plant_distance

    return float(np.min(plant_distance(safety, p, pivot_m)))


def _backed_off(T_world_camera: np.ndarray, retreat_m: float) -> np.ndarray:
    T = T_world_camera.copy()
    T[:3, 3] -= retreat_m * T[:3, 2]
    return T


def plan_goal(
    wam: WamModel,
    q_now,
    dq_now,
    T_world_camera_goal,
    pivot_m,
    ik_config: IKConfig,
    limits: TrajectoryLimits,
    safety: SafetyConfig,
    rng: np.random.Generator | None = None,
    retreats_m: tuple[float, ...] = (0.08, 0.16),
    reuse: PlanCache | None = None,
) -> PlanResult:
    """Plan a checked trajectory that brings the camera to ``T_world_camera_goal``.

    The trajectory starts at the current state (braking first when the arm is moving, so a goal
    may preempt a running motion). The direct joint-space path is tried first; when it comes too
    close to the plant, paths through camera poses backed off by each of ``retreats_m`` along their
    optical axes (start → backed-off start → backed-off goal → goal) are tried in turn. A plan in
    ``reuse`` made by :func:`check_reachability` for this very move (see :class:`PlanCache`) is
    returned as it is.

    Raises:
        SafetyError: the goal or every path violates a rule (``workspace``, ``plant_distance``,
            ``unreachable`` (wrapping the IK error), limits).
    """
    T_goal = np.asarray(T_world_camera_goal, dtype=np.float64)
    q_now = wam.check_q(q_now, "q_now")
    dq_now = wam.check_q(dq_now, "dq_now")
    if reuse is not None:
        planned = reuse.get(q_now, dq_now, T_goal, pivot_m)
        if planned is not None:
            return planned
    # Cheap check of the goal pose itself before any IK.
    p_now = camera_positions_world(wam, q_now[None])[0]
    check_camera_positions(safety, np.vstack([p_now, T_goal[:3, 3]]), pivot_m)
    stop = plan_stop(q_now, dq_now, limits)
    q_start = stop.q_end
    try:
        ik = solve_ik_world(wam, T_goal, q_start, ik_config, "camera", rng)
    except IKError as exc:
        raise SafetyError("unreachable", str(exc)) from exc
    traj = stop.concat(plan_joint_trajectory(q_start, ik.q, limits))
    try:
        dmin = _check_path(wam, traj, limits, safety, pivot_m)
        return PlanResult(ik.q, traj, ik, "direct", dmin)
    except SafetyError as exc:
        if exc.reason != "plant_distance" or not retreats_m:
            raise
        first = exc
    # Retreat paths: back off along the optical axis, move, approach.
    T_start = wam.T_world_base @ frame_pose(wam, q_start, "camera")
    for r in retreats_m:
        try:
            qa = solve_ik_world(wam, _backed_off(T_start, r), q_start, ik_config, "camera", rng).q
            qb = solve_ik_world(wam, _backed_off(T_goal, r), ik.q, ik_config, "camera", rng).q
        except IKError:
            continue
        traj = stop.concat(plan_joint_trajectory(q_start, qa, limits))
        traj = traj.concat(plan_joint_trajectory(qa, qb, limits))
        traj = traj.concat(plan_joint_trajectory(qb, ik.q, limits))
        try:
            dmin = _check_path(wam, traj, limits, safety, pivot_m)
        except SafetyError:
            continue
        return PlanResult(ik.q, traj, ik, "retreat", dmin)
    raise first


@dataclasses.dataclass(frozen=True)
class Reachability:
    """Answer of :func:`check_reachability` (the fields of ``ReachabilityReply``)."""

    reachable: bool
    q_rad: np.ndarray
    joint_distance_rad: float
    position_error_m: float
    rotation_error_rad: float
    reason: str


class PlanCache:
    """The plan made for the last path-checked reachability query, for the goal that follows it.

    The planner asks ``arm/reachable`` with the goal's pose and pivot and then publishes that very
    goal, so the bridge would plan the same move twice. A plan is reused only for the same pose
    and pivot (exactly: the goal carries the queried values), from a configuration within
    ``q_tol_rad`` of the one it was planned from, with the arm at rest, and within ``max_age_s``.

    Args:
        q_tol_rad: largest joint difference from the planned start [rad].
        max_age_s: how long a plan stays valid [s].
    """

    def __init__(self, q_tol_rad: float = 1e-6, max_age_s: float = 5.0) -> None:
        self.q_tol_rad = float(q_tol_rad)
        self.max_age_s = float(max_age_s)
        self.hits = 0
        self._lock = threading.Lock()
        self._entry: tuple[float, np.ndarray, np.ndarray, np.ndarray, PlanResult] | None = None

    def put(self, q_start, T_world_camera, pivot_m, plan: PlanResult) -> None:
        """Remember ``plan`` (from ``q_start`` at rest to ``T_world_camera`` about ``pivot_m``)."""
        entry = (
            time.monotonic(),
            np.array(q_start, dtype=np.float64),
            np.array(T_world_camera, dtype=np.float64),
            np.array(pivot_m, dtype=np.float64),
            plan,
        )
        with self._lock:
            self._entry = entry

    def get(self, q_start, dq_start, T_world_camera, pivot_m) -> PlanResult | None:
        """The remembered plan if it is valid for this start state and goal, else None."""
        with self._lock:
            entry = self._entry
        if entry is None or pivot_m is None:
            return None
        t, q0, T0, p0, plan = entry
        if time.monotonic() - t > self.max_age_s or np.any(np.asarray(dq_start) != 0.0):
            return None
        if not (
            np.array_equal(T0, np.asarray(T_world_camera, dtype=np.float64))
            and np.array_equal(p0, np.asarray(pivot_m, dtype=np.float64))
            and float(np.max(np.abs(q0 - np.asarray(q_start, dtype=np.float64)))) <= self.q_tol_rad
        ):
            return None
        self.hits += 1
        return plan


def check_reachability(
    wam: WamModel,
    q_now,
    T_world_camera,
    ik_config: IKConfig,
    safety: SafetyConfig,
    rng: np.random.Generator | None = None,
    pivot_m=None,
    limits: TrajectoryLimits | None = None,
    cache: PlanCache | None = None,
) -> Reachability:
    """Whether the camera can be brought to ``T_world_camera`` safely from ``q_now``.

    Checks the pose (finite, workspace box, plant keep-out box) and solves IK seeded from
    ``q_now``; ``joint_distance_rad`` is ``max_i |q_i − q_now_i|``. Given a finite ``pivot_m``
    (the goal's pivot, world), the move is planned as :func:`plan_goal` would plan the goal —
    trajectory, path clearance from the pivot, retreat paths — so that "reachable" means the
    bridge will execute it (a pose reachable by IK alone may still be refused for its path).
    Never raises for a bad pose: the reason is in the answer. A successful path-checked plan is
    kept in ``cache`` for the goal that follows.
    """
    nan7 = np.full(7, np.nan)
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return Reachability(
            False, nan7, float("nan"), float("nan"), float("nan"), "non_finite: pose"
        )
    q_now = wam.check_q(q_now, "q_now")
    pivot = None if pivot_m is None else np.asarray(pivot_m, dtype=np.float64)
    if pivot is not None and (pivot.shape != (3,) or not np.all(np.isfinite(pivot))):
        pivot = None
    try:
        if pivot is not None:
            plan = plan_goal(
                wam, q_now, np.zeros(7), T, pivot, ik_config, limits or TrajectoryLimits(),
                safety, rng,
            )  # fmt: skip
            ik = plan.ik
            if cache is not None:
                cache.put(q_now, T, pivot, plan)
        else:
            p_now = camera_positions_world(wam, q_now[None])[0]
            check_camera_positions(safety, np.vstack([p_now, T[:3, 3]]), None)
            ik = solve_ik_world(wam, T, q_now, ik_config, "camera", rng)
    except SafetyError as exc:
        return Reachability(False, nan7, float("nan"), float("nan"), float("nan"), str(exc))
    except IKError as exc:
        return Reachability(
            False,
            nan7,
            float("nan"),
            exc.position_error_m,
            exc.rotation_error_rad,
            f"unreachable: {exc}",
        )
    return Reachability(
        True,
        ik.q,
        float(np.max(np.abs(ik.q - q_now))),
        ik.position_error_m,
        ik.rotation_error_rad,
        "",
    )
