"""The arm-bridge node: NBV goals in, checked joint motion out (a thin Zenoh shell).

Keys (cell prefix ``plantnbv/<cell>``; see arm_bridge/README.md):

* in  ``Keys.goal`` (``planner/goal``): ``NBVGoal``.
* out ``Keys.arm_trajectory`` (``arm/trajectory``): ``JointTrajectory`` per accepted goal.
* out ``Keys.arm_command`` (``arm/command``): ``JointCommand`` setpoints at the command rate
  (``--arm zenoh`` only; with ``--arm sim`` they go to the in-process SimWAM).
* in  ``Keys.joint_state`` (``arm/joint_state``): ``JointState`` (``--arm zenoh`` only).
* out ``Keys.arm_state`` (``arm/state``): ``ArmState`` at ``state_rate_hz`` (≥ 100 Hz).
* out ``Keys.status("arm")``: ``Status`` at 1 Hz and on every refusal / fault.
* queryable ``Keys.reachable`` (``arm/reachable``): ``ReachabilityQuery`` → ``ReachabilityReply``.
* queryable ``Keys.arm_clear_fault`` (``arm/clear_fault``): the operator clears a fault → ``Status``.

The node decodes, calls its cores — :mod:`~plantnbv.arm_bridge.safety` (every rule),
:mod:`~plantnbv.arm_bridge.planning` (IK and trajectories), :mod:`~plantnbv.arm_bridge.lifecycle`
(accept, preempt, execute, refuse, reached, fault) — encodes and publishes. Threads: a state
publisher and a setpoint streamer (both :func:`~plantnbv.common.rate.run_at_rate`), a planner
(newest goal only; also clears faults automatically when configured), and Zenoh's callbacks.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from plantnbv.arm_bridge.arm import Arm, DriverContext, make_arm
from plantnbv.arm_bridge.config import ArmBridgeConfig
from plantnbv.arm_bridge.errors import ArmBridgeError, ArmDriverError, IKError
from plantnbv.arm_bridge.ik import solve_ik_world
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.lifecycle import GoalLifecycle, LifecycleConfig
from plantnbv.arm_bridge.model import JOINT_NAMES, WamModel
from plantnbv.arm_bridge.planning import (
    PlanCache,
    PlanResult,
    Reachability,
    check_reachability,
    plan_goal,
    unreachable,
    warm_kernels,
)
from plantnbv.arm_bridge.safety import check_goal, classify_undecodable_goal
from plantnbv.arm_bridge.zenoh_arm import status_reply
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import (
    ArmState,
    ArmStatus,
    JointTrajectory,
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
    ReasonCode,
)
from plantnbv.common.node import LatestSlot, Node
from plantnbv.common.rate import run_at_rate
from plantnbv.common.session import SessionConfig
from plantnbv.common.timeutil import now_ns


class ArmBridgeNode(Node):
    """The bridge (see module docstring).

    Counters: ``goals`` (samples on the goal key), ``bad_messages`` (undecodable goals, queries
    and driver states), ``goals_refused`` (valid goals a rule refused), ``goals_executed``
    (accepted), ``goals_reached``, ``goals_aborted``, ``goals_timed_out``, ``queries``,
    ``bad_queries``, ``faults_cleared``, ``command_errors``, ``state_errors``,
    ``plan_cache_hits``, ``ik_ms_last``.

    Args:
        config: the bridge configuration.
        session: Zenoh session settings.
        arm_kind: a kind of :data:`~plantnbv.arm_bridge.arm.ARMS` (``sim``, ``zenoh``, ...).
        cell: key cell.
        arm: an already-constructed driver (tests); ``arm_kind`` is then only reported.
        arm_options: driver-specific options (:attr:`DriverContext.options`).
    """

    def __init__(
        self,
        config: ArmBridgeConfig,
        session: SessionConfig,
        arm_kind: str = "sim",
        cell: str = "default",
        arm: Arm | None = None,
        arm_options: dict | None = None,
    ) -> None:
        super().__init__("arm", session, cell, config={**config.as_dict(), "arm": arm_kind})
        self.cfg = config
        self.wam = WamModel(config.model)
        self.rng = np.random.default_rng(config.node.ik_seed)
        self.arm_kind = arm_kind
        if arm is None:
            ctx = DriverContext(
                config=config,
                q0_rad=self._start_q(),
                lower_rad=self.wam.lower_rad,
                upper_rad=self.wam.upper_rad,
                session=self.session,
                keys=self.keys,
                on_bad_message=self._bad,
                options=dict(arm_options or {}),
            )
            arm = make_arm(arm_kind, ctx)
        self.arm = arm
        self.lifecycle = GoalLifecycle(
            LifecycleConfig(
                goal_tolerance_rad=config.node.goal_tolerance_rad,
                reach_timeout_s=config.node.reach_timeout_s,
            )
        )
        self._goal_slot = LatestSlot()
        self._plan_cache = PlanCache(max_age_s=config.safety.goal_timeout_s)
        warm_kernels(self.wam)  # before the first query, not during it
        self._traj_seq = 0
        self._state_seq = 0
        self._faulted = False
        self.counters.update(
            {
                "goals": 0,
                "goals_refused": 0,
                "goals_executed": 0,
                "goals_reached": 0,
                "goals_aborted": 0,
                "goals_timed_out": 0,
                "queries": 0,
                "bad_queries": 0,
                "faults_cleared": 0,
                "ik_ms_last": 0.0,
            }
        )
        self._threads: list[threading.Thread] = []

    # --- setup ---------------------------------------------------------------------------------

    def _start_q(self) -> np.ndarray:
        q0 = self.wam.clamp_to_limits(self.cfg.node.start_q_rad)
        if self.cfg.node.start_camera_pose is None:
            return q0
        T = np.array(self.cfg.node.start_camera_pose)
        try:
            return solve_ik_world(self.wam, T, q0, self.cfg.ik, "camera", self.rng).q
        except IKError as exc:
            raise ArmBridgeError(f"start_camera_pose is not reachable: {exc}") from exc

    def start(self) -> None:
        """Connect the arm, declare subscribers/queryables, start the worker threads."""
        self.arm.connect()
        self.arm.wait_for_state(5.0)
        self.hold(self.session.declare_subscriber(self.keys.goal, self._on_goal_sample))
        self.hold(self.session.declare_queryable(self.keys.reachable, self._on_query))
        self.hold(self.session.declare_queryable(self.keys.arm_clear_fault, self._on_clear_fault))
        self.publisher(self.keys.arm_state, express=True)
        self.publisher(self.keys.arm_trajectory, drop=False)
        loops = (
            (self._state_step, self.cfg.node.state_rate_hz, "arm-state"),
            (self._stream_step, self.cfg.trajectory.command_rate_hz, "arm-stream"),
        )
        for step, rate_hz, name in loops:
            t = threading.Thread(
                target=run_at_rate,
                args=(step, rate_hz, self.stop_event),
                kwargs={"on_error": self._loop_error},
                name=name,
                daemon=True,
            )
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._plan_loop, name="arm-plan", daemon=True)
        t.start()
        self._threads.append(t)
        self.set_state("ok", f"arm bridge up, arm={self.arm_kind}")

    def run(self) -> None:
        """Start and spin until SIGINT/SIGTERM, then close."""
        try:
            self.start()
            self.spin()
        finally:
            self.close()

    def close(self) -> None:
        self.stop_event.set()
        for t in self._threads:
            t.join(timeout=2.0)
        try:
            self.arm.close()
        finally:
            super().close()

    def _loop_error(self, exc: Exception) -> None:
        self.count("loop_errors")
        self.message = f"loop error: {exc}"
        self.log.error("loop error: %s", exc)

    # --- goals ---------------------------------------------------------------------------------

    def _refuse(self, planner_id: str, seq: int, code: ReasonCode, detail: str) -> None:
        refusal = self.lifecycle.refuse(planner_id, seq, code, detail)
        self.log.warning(refusal.text)
        self.message = refusal.text
        self.publish_status()

    def _on_goal_sample(self, sample) -> None:
        raw = sample.payload.to_bytes()
        self.count("goals")
        try:
            goal = codec.decode(raw, NBVGoal)
        except MessageError as exc:
            self._bad(str(sample.key_expr), exc)
            seq, planner_id, code = classify_undecodable_goal(raw)
            self._refuse(planner_id, seq, code, str(exc))
            return
        self._goal_slot.put(goal)

    def _plan_loop(self) -> None:
        while not self.stop_event.is_set():
            goal = self._goal_slot.take(timeout_s=0.1)
            if goal is None:
                self._maybe_auto_clear()
                continue
            try:
                self._handle_goal(goal)
            except ArmBridgeError as exc:
                self.count("goals_refused")
                self._refuse(goal.planner_id, goal.seq, exc.code, exc.detail)
            except Exception as exc:  # a node never dies on one bad goal
                self.log.exception("planning failed")
                self.count("goals_refused")
                self._refuse(goal.planner_id, goal.seq, ReasonCode.ERROR, f"internal error: {exc}")

    def _handle_goal(self, goal: NBVGoal) -> None:
        check_goal(
            self.cfg.safety,
            goal.T_world_camera_goal,
            goal.pivot_m,
            goal.planner_id,
            goal.stamp_ns,
            now_ns(),
        )
        reading = self.arm.state()
        if self.cfg.node.auto_clear_fault and self.lifecycle.faulted(reading):
            self._clear_fault("a new goal arrived")
            reading = self.arm.state()
        self.lifecycle.admit(goal.planner_id, goal.seq, reading)

        def plan_from(q0: np.ndarray, dq0: np.ndarray) -> PlanResult:
            t0 = time.perf_counter()
            plan = plan_goal(
                self.wam,
                q0,
                dq0,
                goal.T_world_camera_goal,
                goal.pivot_m,
                self.cfg.ik,
                self.cfg.trajectory,
                self.cfg.safety,
                self.rng,
                reuse=self._plan_cache,  # the planner's reachability query planned it already
            )
            self.set_counter("plan_cache_hits", self._plan_cache.hits)
            self.set_counter("ik_ms_last", (time.perf_counter() - t0) * 1e3)
            return plan

        plan = self.lifecycle.plan_and_accept(
            goal.planner_id, goal.seq, reading, plan_from, time.monotonic
        )
        self.count("goals_executed")
        traj = plan.trajectory
        self.message = (
            f"goal {goal.seq}: {plan.via} path, {traj.duration_s:.2f} s, "
            f"IK {plan.ik.attempts} start(s)"
        )
        self.publish(
            self.keys.arm_trajectory,
            JointTrajectory(
                seq=self._traj_seq,
                stamp_ns=now_ns(),
                goal_seq=int(goal.seq),
                joint_names=list(JOINT_NAMES),
                positions_rad=traj.q_rad,
                velocities_rad_s=traj.dq_rad_s,
                time_from_start_s=traj.t_s,
            ),
            drop=False,
        )
        self._traj_seq += 1

    # --- faults --------------------------------------------------------------------------------

    def _clear_fault(self, why: str) -> str:
        """Clear the driver's latched fault and the lifecycle's; raises ArmDriverError."""
        text = self.arm.clear_fault()
        self.lifecycle.cleared()
        self.count("faults_cleared")
        self.log.warning("fault cleared (%s): %s", why, text)
        return text

    def _maybe_auto_clear(self) -> None:
        if not self.cfg.node.auto_clear_fault:
            return
        try:
            reading = self.arm.state()
            if self.lifecycle.should_auto_clear(reading, time.monotonic()):
                self._clear_fault("automatic, arm at rest")
        except ArmDriverError as exc:
            self.message = f"automatic fault clear failed: {exc}"

    def _on_clear_fault(self, query) -> None:
        if str(query.key_expr) != self.keys.arm_clear_fault:
            # A wildcard query (plantnbv/**, arm/*) is a browse, not the operator's action.
            self.count("wildcard_clear_queries")
            return
        try:
            text = self._clear_fault("operator request")
            ok = True
        except ArmDriverError as exc:
            text, ok = f"could not clear the fault: {exc}", False
        self.message = text
        query.reply(self.keys.arm_clear_fault, status_reply(self.name, ok, text))

    # --- streaming -----------------------------------------------------------------------------

    def _stream_step(self) -> None:
        sp = self.lifecycle.setpoint(time.monotonic())
        if sp is None:
            return
        q, dq, goal_seq = sp
        try:
            self.arm.command(q, dq, goal_seq)
        except ArmDriverError as exc:
            # The driver refuses (fault, limits): drop the motion, never retry blindly.
            self.count("command_errors")
            self.lifecycle.abort(exc.code, f"driver refused setpoint: {exc}")
            self.message = f"driver refused setpoint, motion aborted: {exc}"

    # --- state ---------------------------------------------------------------------------------

    def _state_step(self) -> None:
        try:
            r = self.arm.state()
        except ArmDriverError as exc:
            self.count("state_errors")
            self.message = str(exc)
            return
        view = self.lifecycle.observe(r, time.monotonic())
        for name, key in (
            ("goals_reached", "reached"),
            ("goals_aborted", "aborted"),
            ("goals_timed_out", "timeouts"),
        ):
            self.set_counter(name, self.lifecycle.counts[key])
        self.publish(
            self.keys.arm_state,
            ArmState(
                seq=self._state_seq,
                stamp_ns=r.stamp_ns,
                q_rad=r.q_rad,
                dq_rad_s=r.dq_rad_s,
                T_world_camera=camera_pose_world(self.wam, r.q_rad),
                **dataclasses.asdict(view),  # status, goal_seq, message, reason_code, refused_*
            ),
        )
        self._state_seq += 1
        faulted = view.status == ArmStatus.FAULT
        if faulted != self._faulted:
            self._faulted = faulted
            if faulted:
                self.set_state("degraded", f"arm fault ({view.reason_code}): {view.message}")
            else:
                self.set_state("ok", "arm fault cleared")

    # --- reachability --------------------------------------------------------------------------

    def _on_query(self, query) -> None:
        self.count("queries")
        try:
            payload = query.payload
            if payload is None:
                raise MessageError("query has no payload (expected a ReachabilityQuery)")
            q_msg = codec.decode(payload.to_bytes(), ReachabilityQuery)
        except MessageError as exc:
            self.count("bad_queries")
            self._bad(str(query.key_expr), exc)
            query.reply(
                self.keys.reachable, _refused_reply(ReasonCode.BAD_GOAL, f"bad query: {exc}")
            )
            return
        try:
            ans = check_reachability(
                self.wam,
                self.arm.state().q_rad,
                q_msg.T_world_camera,
                self.cfg.ik,
                self.cfg.safety,
                np.random.default_rng(),
                pivot_m=q_msg.pivot_m,
                limits=self.cfg.trajectory,
                cache=self._plan_cache,
            )
        except ArmBridgeError as exc:
            query.reply(self.keys.reachable, _refused_reply(exc.code, str(exc)))
            return
        query.reply(self.keys.reachable, _reply(ans))


def _reply(ans: Reachability) -> bytes:
    """The wire reply of a reachability answer (the same fields)."""
    return codec.encode(ReachabilityReply(**dataclasses.asdict(ans)))


def _refused_reply(code: ReasonCode, text: str) -> bytes:
    return _reply(unreachable(code, text))
