"""Goal → checked joint trajectory (a pure core): IK, trajectory, retreat paths, every safety rule.

:func:`plan_goal` is what the node calls for an ``NBVGoal``; :func:`check_reachability` answers
the ``arm/reachable`` queryable by planning the same way. Neither touches Zenoh or a driver. The
batched FK of the path check lives in :mod:`~plantnbv.arm_bridge.kinematics`, the rules in
:mod:`~plantnbv.arm_bridge.safety`, the reuse of a queried plan in
:mod:`~plantnbv.arm_bridge.plan_cache`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from plantnbv.arm_bridge.analytic_ik import swivel_solutions
from plantnbv.arm_bridge.errors import IKError, SafetyError
from plantnbv.arm_bridge.ik import IKConfig, IKResult, solve_ik_world
from plantnbv.arm_bridge.kinematics import camera_positions_world, frame_pose
from plantnbv.arm_bridge.model import WamModel
from plantnbv.arm_bridge.plan_cache import PlanCache
from plantnbv.arm_bridge.safety import (
    SafetyConfig,
    check_camera_positions,
    check_path,
    check_pivot,
    pivot_query,
)
from plantnbv.arm_bridge.trajectory import (
    Trajectory,
    TrajectoryLimits,
    plan_joint_trajectory,
    plan_stop,
)
from plantnbv.common.messages import ReasonCode

__all__ = [
    "ARC_STEP_RAD",
    "PlanCache",
    "PlanResult",
    "Reachability",
    "arc_waypoints",
    "check_reachability",
    "plan_goal",
    "unreachable",
    "warm_kernels",
]


ARC_STEP_RAD = float(np.radians(20.0))  # waypoint spacing of the arc path about the pivot


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """A checked plan.

    Attributes:
        q_goal: (7,) goal configuration [rad].
        trajectory: the sampled trajectory from the current state to ``q_goal``.
        ik: the IK result for the goal.
        via: ``"direct"``, ``"retreat"`` (path through backed-off camera poses) or ``"arc"``
            (through waypoints on the arc about the pivot).
        min_plant_distance_m: smallest camera–plant distance along the path [m] (inf: no plant).
    """

    q_goal: np.ndarray
    trajectory: Trajectory
    ik: IKResult
    via: str
    min_plant_distance_m: float


def warm_kernels(wam: WamModel) -> None:
    """Compile (or load from the on-disk cache) the numba kernels of planning: the batched FK
    of the path check and the closed-form IK sweep. A node calls this before it answers its
    first query, which would otherwise wait for the compiler (~1 s the first time)."""
    q = 0.5 * (wam.lower_rad + wam.upper_rad)
    camera_positions_world(wam, q[None])
    swivel_solutions(wam, frame_pose(wam, q, "flange"))


def _check_path(wam: WamModel, traj: Trajectory, limits, safety, pivot_m) -> float:
    p = camera_positions_world(wam, traj.q_rad)
    return check_path(safety, traj, limits, wam.lower_rad, wam.upper_rad, p, pivot_m)


def _chord_cuts_in(T_start: np.ndarray, T_goal: np.ndarray, pivot_m, safety: SafetyConfig) -> bool:
    """Whether the straight line between the two camera positions would be refused for coming
    too near the plant (:func:`~plantnbv.arm_bridge.safety.check_camera_positions`): by the
    pivot rule, true of a turn about the pivot wider than ``2·acos(1 − margin / distance)``
    (~60–80° at 0.2–0.35 m)."""
    if pivot_m is None:
        return False
    t = np.linspace(0.0, 1.0, 33)[:, None]
    chord = (1.0 - t) * T_start[:3, 3] + t * T_goal[:3, 3]
    try:
        check_camera_positions(safety, chord, pivot_m)
    except SafetyError as exc:
        return exc.code == ReasonCode.PLANT_DISTANCE
    return False


def _backed_off(T_world_camera: np.ndarray, retreat_m: float) -> np.ndarray:
    T = T_world_camera.copy()
    T[:3, 3] -= retreat_m * T[:3, 2]
    return T


def arc_waypoints(
    T_world_camera_start: np.ndarray,
    T_world_camera_goal: np.ndarray,
    pivot_m: np.ndarray,
    max_step_rad: float,
) -> list[np.ndarray]:
    """Camera poses between two views of one pivot, along the arc about it (ends excluded).

    The camera centre's direction from the pivot turns on the great circle from the start's to
    the goal's, its distance changes linearly, and its orientation is the geodesic (slerp)
    between the two; so a turn about an axis through the pivot, which every NBV candidate is,
    is followed exactly. Steps of at most ``max_step_rad`` of the larger of the two turns.

    Returns:
        The intermediate (4, 4) poses, in order; none for a turn within one step.
    """
    p = np.asarray(pivot_m, dtype=np.float64)
    Ts, Tg = np.asarray(T_world_camera_start), np.asarray(T_world_camera_goal)
    vs, vg = Ts[:3, 3] - p, Tg[:3, 3] - p
    ds, dg = float(np.linalg.norm(vs)), float(np.linalg.norm(vg))
    if ds < 1e-9 or dg < 1e-9:
        return []
    us, ug = vs / ds, vg / dg
    axis = np.cross(us, ug)
    phi = float(np.arctan2(np.linalg.norm(axis), us @ ug))
    R_rel = Rotation.from_matrix(Ts[:3, :3].T @ Tg[:3, :3]).as_rotvec()
    turn = max(phi, float(np.linalg.norm(R_rel)))
    n = int(np.ceil(turn / max_step_rad))
    if n <= 1:
        return []
    a = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-9 else np.zeros(3)
    out = []
    for k in range(1, n):
        f = k / n
        T = np.eye(4)
        T[:3, :3] = Ts[:3, :3] @ Rotation.from_rotvec(f * R_rel).as_matrix()
        u = Rotation.from_rotvec(f * phi * a).apply(us)
        T[:3, 3] = p + (ds + f * (dg - ds)) * u
        out.append(T)
    return out


def _arc_plan(
    wam: WamModel,
    stop: Trajectory,
    q_start: np.ndarray,
    T_start: np.ndarray,
    T_goal: np.ndarray,
    pivot_m: np.ndarray,
    ik_config: IKConfig,
    limits: TrajectoryLimits,
    safety: SafetyConfig,
    rng: np.random.Generator | None,
    max_step_rad: float,
) -> PlanResult:
    """The move as rest-to-rest joint segments through :func:`arc_waypoints`, each waypoint's IK
    seeded from the one before (so the arm stays on one branch), checked as a whole.

    Raises:
        SafetyError, IKError: a waypoint out of reach, or the path breaks a rule.
    """
    q_prev = q_start
    traj = stop
    for T in [*arc_waypoints(T_start, T_goal, pivot_m, max_step_rad), T_goal]:
        ik = solve_ik_world(wam, T, q_prev, ik_config, "camera", rng)
        traj = traj.concat(plan_joint_trajectory(q_prev, ik.q, limits))
        q_prev = ik.q
    dmin = _check_path(wam, traj, limits, safety, pivot_m)
    return PlanResult(q_prev, traj, ik, "arc", dmin)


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
    arc_step_rad: float = ARC_STEP_RAD,
) -> PlanResult:
    """Plan a checked trajectory that brings the camera to ``T_world_camera_goal``.

    The trajectory starts at the current state (braking first when the arm is moving, so a goal
    may preempt a running motion). A given pivot must lie in front of the goal camera
    (:func:`~plantnbv.arm_bridge.safety.check_pivot`). The direct joint-space path is tried
    first; when it comes too close to the plant, paths through camera poses backed off by each
    of ``retreats_m`` along their optical axes (start → backed-off start → backed-off goal →
    goal) are tried in turn, and (given a pivot and ``arc_step_rad`` > 0) the path along the
    arc about the pivot (:func:`arc_waypoints`, every ``arc_step_rad``): a joint-space path
    between two views of the whole plant cuts in towards it, the arc keeps its distance. The
    arc comes first when the straight chord between the two views would itself break the
    pivot rule (a wide turn about the pivot, :func:`_chord_cuts_in`), the back-off paths
    first otherwise. A plan in ``reuse`` made by :func:`check_reachability` for this very move
    is returned as it is, and ``reuse`` keeps the backed-off start's IK for the other goals
    planned from that start.

    Raises:
        SafetyError: the goal or every path violates a rule (``pivot``, ``workspace``,
            ``plant_distance``, ``unreachable`` (wrapping the IK error), limits).
    """
    T_goal = np.asarray(T_world_camera_goal, dtype=np.float64)
    q_now = wam.check_q(q_now, "q_now")
    dq_now = wam.check_q(dq_now, "dq_now")
    if pivot_m is not None:
        pivot_m = np.asarray(pivot_m, dtype=np.float64)
    if reuse is not None:
        planned = reuse.get(q_now, dq_now, T_goal, pivot_m)
        if planned is not None:
            return planned
    # Cheap checks of the goal pose itself before any IK.
    p_now = camera_positions_world(wam, q_now[None])[0]
    check_camera_positions(safety, np.vstack([p_now, T_goal[:3, 3]]), pivot_m)
    if pivot_m is not None:
        check_pivot(safety, T_goal, pivot_m)
    stop = plan_stop(q_now, dq_now, limits)
    q_start = stop.q_end
    try:
        ik = solve_ik_world(wam, T_goal, q_start, ik_config, "camera", rng)
    except IKError as exc:
        raise SafetyError(ReasonCode.UNREACHABLE, str(exc)) from exc
    traj = stop.concat(plan_joint_trajectory(q_start, ik.q, limits))
    try:
        dmin = _check_path(wam, traj, limits, safety, pivot_m)
        return PlanResult(ik.q, traj, ik, "direct", dmin)
    except SafetyError as exc:
        if exc.code != ReasonCode.PLANT_DISTANCE or not retreats_m:
            raise
        first = exc
    T_start = wam.T_world_base @ frame_pose(wam, q_start, "camera")

    def retreat() -> PlanResult | None:
        """Back off along the optical axis, move, approach (the first of ``retreats_m``)."""
        for r in retreats_m:
            T_back = _backed_off(T_start, r)

            def start_ik(T_back=T_back) -> np.ndarray | None:
                try:
                    return solve_ik_world(wam, T_back, q_start, ik_config, "camera", rng).q
                except IKError:
                    return None

            # Every query of one plan backs off the same start: solved once (at rest only;
            # when braking, q_start is where the stop ends, not a kept state).
            if reuse is not None and not np.any(dq_now):
                qa = reuse.backed_off_start(q_start, r, start_ik)
            else:
                qa = start_ik()
            if qa is None:
                continue
            try:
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
        return None

    def arc() -> PlanResult | None:
        if pivot_m is None or arc_step_rad <= 0.0:
            return None
        try:
            return _arc_plan(
                wam, stop, q_start, T_start, T_goal, pivot_m, ik_config, limits, safety, rng,
                arc_step_rad,
            )  # fmt: skip
        except (SafetyError, IKError):
            return None

    # A turn whose straight chord would itself cut in towards the pivot (the pivot rule) is a
    # turn about it: its path is the arc, tried first; the back-off paths suit the others.
    order = (arc, retreat) if _chord_cuts_in(T_start, T_goal, pivot_m, safety) else (retreat, arc)
    for path in order:
        plan = path()
        if plan is not None:
            return plan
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
    reason_code: ReasonCode = ReasonCode.NONE


def unreachable(code: ReasonCode, text: str, ep=float("nan"), er=float("nan")) -> Reachability:
    """A "not reachable" answer with its cause (NaN solution and distances)."""
    return Reachability(False, np.full(7, np.nan), float("nan"), ep, er, text, code)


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
    arc_step_rad: float = ARC_STEP_RAD,
) -> Reachability:
    """Whether the camera can be brought to ``T_world_camera`` safely from ``q_now``.

    Checks the pose (finite, workspace box, plant keep-out box) and solves IK seeded from
    ``q_now``; ``joint_distance_rad`` is ``max_i |q_i − q_now_i|``. Given a finite ``pivot_m``
    (the goal's pivot, world), the move is planned as :func:`plan_goal` would plan the goal —
    pivot in front of the camera, trajectory, path clearance, retreat and arc paths (every
    ``arc_step_rad``, 0: none) — so that
    "reachable" means the bridge will execute it. An all-NaN pivot means "the pose only"; inf or
    a partly NaN pivot is refused (``non_finite``). Never raises for a bad pose: the cause is in
    the answer's ``reason_code``. A successful path-checked plan is kept in ``cache``, and the
    same question asked again while it is valid is answered from it without planning.
    """
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return unreachable(ReasonCode.NON_FINITE, "non_finite: pose")
    q_now = wam.check_q(q_now, "q_now")
    try:
        pivot = pivot_query(pivot_m)
        if pivot is not None:
            # The same question asked again (the arm at rest where it was) has the kept answer.
            plan = None if cache is None else cache.get(q_now, np.zeros(7), T, pivot)
            if plan is None:
                plan = plan_goal(
                    wam, q_now, np.zeros(7), T, pivot, ik_config, limits or TrajectoryLimits(),
                    safety, rng, reuse=cache, arc_step_rad=arc_step_rad,
                )  # fmt: skip
                if cache is not None:
                    cache.put(q_now, T, pivot, plan)
            ik = plan.ik
        else:
            p_now = camera_positions_world(wam, q_now[None])[0]
            check_camera_positions(safety, np.vstack([p_now, T[:3, 3]]), None)
            ik = solve_ik_world(wam, T, q_now, ik_config, "camera", rng)
    except SafetyError as exc:
        cause = exc.__cause__
        if isinstance(cause, IKError):
            return unreachable(exc.code, str(exc), cause.position_error_m, cause.rotation_error_rad)
        return unreachable(exc.code, str(exc))
    except IKError as exc:
        return unreachable(
            exc.code, f"unreachable: {exc}", exc.position_error_m, exc.rotation_error_rad
        )
    return Reachability(
        True,
        ik.q,
        float(np.max(np.abs(ik.q - q_now))),
        ik.position_error_m,
        ik.rotation_error_rad,
        "",
    )
