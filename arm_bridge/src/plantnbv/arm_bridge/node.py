"""The arm-bridge node: NBV goals in, checked joint motion out.

Keys (cell prefix ``plantnbv/<cell>``; see arm_bridge/README.md):

* in  ``Keys.goal`` (``planner/goal``): ``NBVGoal``.
* out ``Keys.arm_trajectory`` (``arm/trajectory``): ``JointTrajectory`` per accepted goal.
* out ``Keys.arm_command`` (``arm/command``): ``JointCommand`` setpoints at the command rate
  (``--arm zenoh`` only; with ``--arm sim`` they go to the in-process SimWAM).
* in  ``Keys.joint_state`` (``arm/joint_state``): ``JointState`` (``--arm zenoh`` only).
* out ``Keys.arm_state`` (``arm/state``): ``ArmState`` at ``state_rate_hz`` (≥ 100 Hz).
* out ``Keys.status("arm")``: ``Status`` at 1 Hz and on every refusal / fault.
* queryable ``Keys.reachable`` (``arm/reachable``): ``ReachabilityQuery`` → ``ReachabilityReply``.

Threads: a state publisher, a streamer (setpoints at the command rate), a planner (IK and
trajectory for the newest goal), and Zenoh's callback threads (goals, queries). A goal arriving
during a motion preempts it: the planner plans from the state the running trajectory will have
``preempt_margin_s`` later, and the streamer switches there without a jump.
"""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np

from plantnbv.arm_bridge.arm import Arm, make_arm
from plantnbv.arm_bridge.config import ArmBridgeConfig
from plantnbv.arm_bridge.errors import ArmBridgeError, ArmDriverError, IKError, SafetyError
from plantnbv.arm_bridge.ik import solve_ik_world
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import JOINT_NAMES, WamModel
from plantnbv.arm_bridge.planning import PlanCache, check_reachability, plan_goal
from plantnbv.arm_bridge.safety import check_goal_fields
from plantnbv.arm_bridge.trajectory import Trajectory
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import (
    ArmState,
    JointTrajectory,
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
)
from plantnbv.common.node import LatestSlot, Node
from plantnbv.common.session import SessionConfig
from plantnbv.common.timeutil import now_ns

PREEMPT_MARGIN_S = 0.25
HOLD_AFTER_END_S = 0.2  # keep sending the final setpoint this long after a trajectory ends


class _Active:
    def __init__(self, traj: Trajectory, start_mono: float, goal_seq: int) -> None:
        self.traj = traj
        self.start_mono = start_mono
        self.goal_seq = goal_seq

    def t(self, now: float) -> float:
        return now - self.start_mono

    def done(self, now: float) -> bool:
        return self.t(now) > self.traj.duration_s


class ArmBridgeNode(Node):
    """The bridge (see module docstring).

    Args:
        config: the bridge configuration.
        session: Zenoh session settings.
        arm_kind: ``sim`` (in-process SimWAM) or ``zenoh`` (remote driver) — or pass ``arm``.
        cell: key cell.
        arm: an already-constructed driver (tests).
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
            if arm_kind == "sim":
                arm = make_arm(
                    "sim",
                    q0_rad=self._start_q(),
                    config=config.sim,
                    lower_rad=self.wam.lower_rad,
                    upper_rad=self.wam.upper_rad,
                )
            elif arm_kind == "zenoh":
                arm = make_arm(
                    "zenoh",
                    session=self.session,
                    keys=self.keys,
                    state_timeout_s=config.node.joint_state_timeout_s,
                    on_bad_message=self._bad,
                )
            elif arm_kind == "ros2":
                arm = make_arm(
                    "ros2",
                    session=self.session,
                    lower_rad=self.wam.lower_rad,
                    upper_rad=self.wam.upper_rad,
                    max_velocity_rad_s=config.sim.max_velocity_rad_s,
                    max_acceleration_rad_s2=config.sim.max_acceleration_rad_s2,
                    heartbeat_timeout_s=config.sim.heartbeat_timeout_s,
                    state_timeout_s=config.node.joint_state_timeout_s,
                    **(arm_options or {}),
                )
            else:
                arm = make_arm(arm_kind)
        self.arm = arm
        self._lock = threading.Lock()
        self._goal_slot = LatestSlot()
        self._plan_cache = PlanCache(max_age_s=config.safety.goal_timeout_s)
        self._active: _Active | None = None
        self._pending: _Active | None = None
        self._last_setpoint: tuple[np.ndarray, np.ndarray] | None = None
        self._goal_seq = -1
        self._seen: set[tuple[str, int]] = set()
        self._refusal = ""
        self._traj_seq = 0
        self._state_seq = 0
        self.counters.update(
            {"goals": 0, "goals_refused": 0, "goals_executed": 0, "queries": 0, "ik_ms_last": 0.0}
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
        """Connect the arm, declare subscribers/queryable, start the worker threads."""
        self.arm.connect()
        if self.arm_kind in ("zenoh", "ros2"):
            self.arm.wait_for_state(5.0)  # type: ignore[attr-defined]
        self.hold(self.session.declare_subscriber(self.keys.goal, self._on_goal_sample))
        self.hold(self.session.declare_queryable(self.keys.reachable, self._on_query))
        self.publisher(self.keys.arm_state, express=True)
        self.publisher(self.keys.arm_trajectory, drop=False)
        for target, name in (
            (self._state_loop, "arm-state"),
            (self._stream_loop, "arm-stream"),
            (self._plan_loop, "arm-plan"),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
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

    # --- goals ---------------------------------------------------------------------------------

    def refuse(self, reason: str, goal_seq: int = -1) -> None:
        """Record a refusal: counters, status message (published at once), ArmState message."""
        text = f"refused goal {goal_seq}: {reason}"
        self.log.warning(text)
        self.count("goals_refused")
        with self._lock:
            self._refusal = text
        self.message = text
        self.publish_status()

    def _on_goal_sample(self, sample) -> None:
        raw = sample.payload.to_bytes()
        self.count("goals")
        try:
            goal = codec.decode(raw, NBVGoal)
        except MessageError as exc:
            seq = -1
            try:
                body = msgpack.unpackb(raw, raw=False)
                seq = int(body.get("seq", -1)) if isinstance(body, dict) else -1
            except Exception:  # noqa: BLE001 - garbage payload: report it as such
                pass
            code = "non_finite" if "finite" in str(exc) else "bad_goal"
            self.refuse(f"{code}: {exc}", seq)
            return
        self._goal_slot.put((goal, time.monotonic()))

    def _plan_loop(self) -> None:
        while not self.stop_event.is_set():
            item = self._goal_slot.take(timeout_s=0.1)
            if item is None:
                continue
            goal, _t = item
            try:
                self._handle_goal(goal)
            except SafetyError as exc:
                self.refuse(str(exc), goal.seq)
            except ArmBridgeError as exc:
                self.refuse(f"error: {exc}", goal.seq)
            except Exception as exc:  # a node never dies on one bad goal
                self.log.exception("planning failed")
                self.refuse(f"internal error: {exc}", goal.seq)

    def _handle_goal(self, goal: NBVGoal) -> None:
        key = (goal.planner_id, int(goal.seq))
        with self._lock:
            if key in self._seen:
                raise SafetyError(
                    "duplicate", f"goal seq {goal.seq} from {goal.planner_id!r} was already handled"
                )
            self._seen.add(key)
        check_goal_fields(
            self.cfg.safety,
            goal.T_world_camera_goal,
            goal.pivot_m,
            goal.planner_id,
            goal.stamp_ns,
            now_ns(),
        )
        reading = self.arm.state()
        if reading.status == "fault":
            if not self.cfg.node.auto_clear_fault:
                raise SafetyError("fault", f"arm is in fault ({reading.message}); clear it first")
            self.arm.clear_fault()
            with self._lock:
                self._active = self._pending = None
                self._last_setpoint = None
            reading = self.arm.state()
        for _attempt in range(3):
            now = time.monotonic()
            with self._lock:
                active = self._pending or self._active
            if active is not None and not active.done(now):
                switch = now + PREEMPT_MARGIN_S
                q0, dq0 = active.traj.sample(active.t(switch))
            else:
                switch = now
                q0, dq0 = (reading.q_rad, np.zeros(7))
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
            with self._lock:
                if active is None or active.done(now) or time.monotonic() < switch:
                    new = _Active(plan.trajectory, max(switch, time.monotonic()), int(goal.seq))
                    if active is not None and not active.done(now):
                        self._pending = new
                    else:
                        self._active, self._pending = new, None
                    self._goal_seq = int(goal.seq)
                    self._refusal = ""
                    break
        else:
            raise SafetyError(
                "busy", "could not switch to the new goal in time (planning too slow)"
            )
        self.count("goals_executed")
        self.message = (
            f"goal {goal.seq}: {plan.via} path, {plan.trajectory.duration_s:.2f} s, "
            f"IK {plan.ik.attempts} start(s)"
        )
        traj = plan.trajectory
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

    # --- streaming -----------------------------------------------------------------------------

    def _stream_loop(self) -> None:
        period = 1.0 / self.cfg.trajectory.command_rate_hz
        next_t = time.monotonic()
        while not self.stop_event.is_set():
            now = time.monotonic()
            with self._lock:
                if self._pending is not None and now >= self._pending.start_mono:
                    self._active, self._pending = self._pending, None
                active = self._active
            if active is not None and active.t(now) <= active.traj.duration_s + HOLD_AFTER_END_S:
                q, dq = active.traj.sample(active.t(now))
                try:
                    self.arm.command(q, dq, active.goal_seq)
                    self._last_setpoint = (q, dq)
                except ArmDriverError as exc:
                    # The driver refuses (fault, limits): drop the motion, never retry blindly.
                    self.count("command_errors")
                    self.message = f"driver refused setpoint, motion aborted: {exc}"
                    with self._lock:
                        self._active = self._pending = None
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:
                next_t = time.monotonic()
            elif delay > 0:
                self.stop_event.wait(delay)

    # --- state ---------------------------------------------------------------------------------

    def _state_loop(self) -> None:
        period = 1.0 / self.cfg.node.state_rate_hz
        next_t = time.monotonic()
        last_status = ""
        while not self.stop_event.is_set():
            try:
                self._publish_state()
                st = self._last_status
                if st != last_status:
                    last_status = st
                    if st == "fault":
                        self.set_state("degraded", f"arm fault: {self._last_message}")
                    elif self.state == "degraded":
                        self.set_state("ok", "arm fault cleared")
            except ArmDriverError as exc:
                self.count("state_errors")
                self.message = str(exc)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:
                next_t = time.monotonic()
            elif delay > 0:
                self.stop_event.wait(delay)

    _last_status = ""
    _last_message = ""

    def _publish_state(self) -> None:
        r = self.arm.state()
        now = time.monotonic()
        with self._lock:
            active = self._pending or self._active
            executing = active is not None and not active.done(now)
            goal_seq = self._goal_seq
            refusal = self._refusal
        status = r.status
        if status != "fault" and executing:
            status = "moving"
        elif status == "reached" and active is None:
            status = "idle"
        message = r.message if status == "fault" else refusal
        T = camera_pose_world(self.wam, r.q_rad)
        self.publish(
            self.keys.arm_state,
            ArmState(
                seq=self._state_seq,
                stamp_ns=r.stamp_ns,
                q_rad=r.q_rad,
                dq_rad_s=r.dq_rad_s,
                T_world_camera=T,
                status=status,
                goal_seq=goal_seq,
                message=message,
            ),
        )
        self._state_seq += 1
        self._last_status, self._last_message = status, message

    # --- reachability --------------------------------------------------------------------------

    def _on_query(self, query) -> None:
        self.count("queries")
        try:
            payload = query.payload
            if payload is None:
                raise MessageError("query has no payload (expected a ReachabilityQuery)")
            q_msg = codec.decode(payload.to_bytes(), ReachabilityQuery)
            q_now = self.arm.state().q_rad
            ans = check_reachability(
                self.wam,
                q_now,
                q_msg.T_world_camera,
                self.cfg.ik,
                self.cfg.safety,
                np.random.default_rng(),
                pivot_m=q_msg.pivot_m,
                limits=self.cfg.trajectory,
                cache=self._plan_cache,
            )
            reply = ReachabilityReply(
                reachable=ans.reachable,
                q_rad=ans.q_rad,
                joint_distance_rad=ans.joint_distance_rad,
                position_error_m=ans.position_error_m,
                rotation_error_rad=ans.rotation_error_rad,
                reason=ans.reason,
            )
        except (MessageError, ArmBridgeError) as exc:
            nan7 = np.full(7, np.nan)
            reply = ReachabilityReply(
                reachable=False,
                q_rad=nan7,
                joint_distance_rad=float("nan"),
                position_error_m=float("nan"),
                rotation_error_rad=float("nan"),
                reason=f"bad query: {exc}",
            )
        query.reply(self.keys.reachable, codec.encode(reply))
