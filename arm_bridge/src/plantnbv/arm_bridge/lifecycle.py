"""The goal lifecycle of the bridge as a pure state machine (no Zenoh, no threads of its own).

One goal at a time is executed::

    admit ──refuse──▶ (refusal reported, nothing remembered)
      │
    accept ──▶ executing ──(newer goal accepted)──▶ preempted: the newer one takes over
                  │
          trajectory ended ──▶ reached      (measured joints within goal_tolerance_rad, at rest)
                  │         └─▶ fault/timeout (not there reach_timeout_s after the end)
          driver fault / setpoint refused ──▶ aborted (fault), streaming stops

Only accepted goals are remembered for duplicate detection, so a refused goal never blocks a
later valid goal with the same ``(planner_id, seq)``. A fault — the driver's, an aborted motion,
a timeout — is reported as status ``fault`` with its :class:`ReasonCode` until it is cleared
(by the operator, or automatically at rest when the bridge is configured to), or until the next
goal is accepted. Times are seconds on one monotonic clock, passed in by the caller.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np

from plantnbv.arm_bridge.arm import ArmReading
from plantnbv.arm_bridge.errors import SafetyError
from plantnbv.arm_bridge.trajectory import Trajectory
from plantnbv.common.messages import ArmStatus, ReasonCode


class Planned(Protocol):
    """What :meth:`GoalLifecycle.plan_and_accept` needs of a plan."""

    @property
    def trajectory(self) -> Trajectory: ...


P = TypeVar("P", bound=Planned)

#: plans of one goal before it is refused as busy (planning slower than the preemption margin)
PLAN_ATTEMPTS = 3


@dataclasses.dataclass(frozen=True)
class LifecycleConfig:
    """Timing and tolerances of the lifecycle.

    Attributes:
        goal_tolerance_rad: largest joint error at which a goal counts as reached [rad].
        still_velocity_rad_s: largest joint speed at which the arm counts as at rest [rad/s].
        reach_timeout_s: how long after its trajectory ends a goal may take to be reached [s].
        hold_after_end_s: how long the final setpoint is still streamed after the end [s].
        preempt_margin_s: a newer goal takes over this long after it was planned [s].
        auto_clear_period_s: at most one automatic fault clear per this period [s].
        remembered_goals: how many accepted ``(planner_id, seq)`` are kept for duplicates.
    """

    goal_tolerance_rad: float = 1e-3
    still_velocity_rad_s: float = 1e-2
    reach_timeout_s: float = 3.0
    hold_after_end_s: float = 0.2
    preempt_margin_s: float = 0.25
    auto_clear_period_s: float = 1.0
    remembered_goals: int = 4096


@dataclasses.dataclass(frozen=True)
class ArmView:
    """What the bridge reports about its goal next to the driver's reading (``ArmState``)."""

    status: ArmStatus
    goal_seq: int
    message: str
    reason_code: ReasonCode
    refused_goal_seq: int
    refused_planner_id: str


@dataclasses.dataclass(frozen=True)
class Refusal:
    """A refused goal: who sent it, why, and the text for people."""

    goal_seq: int
    planner_id: str
    code: ReasonCode
    detail: str

    @property
    def text(self) -> str:
        """``refused goal <seq>: <code>: <detail>`` (the text format of earlier versions)."""
        return f"refused goal {self.goal_seq}: {self.code.value}: {self.detail}"


@dataclasses.dataclass
class _Motion:
    traj: Trajectory
    start_s: float
    goal_seq: int
    planner_id: str

    def t(self, now_s: float) -> float:
        return now_s - self.start_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.traj.duration_s


@dataclasses.dataclass(frozen=True)
class _Outcome:
    status: ArmStatus
    code: ReasonCode
    message: str


class GoalLifecycle:
    """accept, preempt, execute, refuse, reached, fault (see the module docstring).

    Thread-safe: the node's goal, streaming and state threads call it concurrently.

    Args:
        config: timing and tolerances.
    """

    def __init__(self, config: LifecycleConfig | None = None) -> None:
        self.cfg = config or LifecycleConfig()
        self._lock = threading.Lock()
        self._active: _Motion | None = None
        self._pending: _Motion | None = None
        self._outcome: _Outcome | None = None
        self._refusal: Refusal | None = None
        self._accepted: collections.OrderedDict[tuple[str, int], None] = collections.OrderedDict()
        self._last_auto_clear_s = -np.inf
        self._fault_reported = False  # observe() has reported the current fault at least once
        self.counts = collections.Counter()

    # --- goals ---------------------------------------------------------------------------------

    def admit(self, planner_id: str, seq: int, reading: ArmReading) -> None:
        """Refuse a goal that was already accepted, or that arrives while the arm is faulted.

        Raises:
            SafetyError: ``duplicate`` or ``fault``.
        """
        with self._lock:
            if (planner_id, int(seq)) in self._accepted:
                raise SafetyError(
                    ReasonCode.DUPLICATE,
                    f"goal seq {seq} from {planner_id!r} was already accepted",
                )
        if reading.status == ArmStatus.FAULT:
            raise SafetyError(
                ReasonCode.FAULT,
                f"arm is in fault ({reading.message}); clear it first (plantnbv-arm clear-fault)",
            )

    def start_state(
        self, now_s: float, reading: ArmReading
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Where a new goal's trajectory must start, and when it would take over.

        Returns:
            ``(q0, dq0, switch_s)``: the measured state now when nothing runs, else the running
            trajectory's state ``preempt_margin_s`` ahead.
        """
        with self._lock:
            running = self._pending or self._active
            if running is not None and running.t(now_s) < running.traj.duration_s:
                switch = now_s + self.cfg.preempt_margin_s
                q0, dq0 = running.traj.sample(running.t(switch))
                return q0, dq0, switch
        return np.array(reading.q_rad, dtype=np.float64), np.zeros(len(reading.q_rad)), now_s

    def accept(
        self, planner_id: str, seq: int, traj: Trajectory, switch_s: float, now_s: float
    ) -> bool:
        """Take a planned goal: it runs from ``switch_s`` (at once when nothing runs).

        Returns:
            False when a motion runs and ``switch_s`` has already passed (planning took longer
            than the margin): plan again from :meth:`start_state`.
        """
        with self._lock:
            running = self._pending or self._active
            busy = running is not None and running.t(now_s) < running.traj.duration_s
            if busy and now_s >= switch_s:
                return False
            motion = _Motion(traj, max(switch_s, now_s), int(seq), planner_id)
            if busy:
                self._pending = motion
                self.counts["preempted"] += 1
            else:
                self._active, self._pending = motion, None
            self._outcome = None
            self._refusal = None
            self._accepted[(planner_id, int(seq))] = None
            while len(self._accepted) > self.cfg.remembered_goals:
                self._accepted.popitem(last=False)
            return True

    def plan_and_accept(
        self,
        planner_id: str,
        seq: int,
        reading: ArmReading,
        plan: Callable[[np.ndarray, np.ndarray], P],
        clock: Callable[[], float],
        attempts: int = PLAN_ATTEMPTS,
    ) -> P:
        """Plan an admitted goal from :meth:`start_state` and :meth:`accept` it, retrying when
        planning outlasted the switch margin.

        Args:
            planner_id, seq: the goal.
            reading: the arm's measured state.
            plan: ``(q0, dq0) → plan`` (anything with a ``trajectory``); raises to refuse.
            clock: monotonic time [s].
            attempts: plans before the goal is refused as busy.

        Returns:
            The accepted plan.

        Raises:
            SafetyError: ``busy`` when no plan was ready in time in ``attempts`` tries.
        """
        for _attempt in range(attempts):
            q0, dq0, switch_s = self.start_state(clock(), reading)
            result = plan(q0, dq0)
            if self.accept(planner_id, seq, result.trajectory, switch_s, clock()):
                return result
        raise SafetyError(
            ReasonCode.BUSY, "could not switch to the new goal in time (planning too slow)"
        )

    def refuse(self, planner_id: str, seq: int, code: ReasonCode, detail: str) -> Refusal:
        """Record a refusal (reported until the next accepted goal). Nothing is remembered."""
        refusal = Refusal(int(seq), planner_id, ReasonCode(code), detail)
        with self._lock:
            self._refusal = refusal
        return refusal

    # --- streaming -----------------------------------------------------------------------------

    def setpoint(self, now_s: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        """The setpoint to stream now ``(q, dq, goal_seq)``, or None (nothing to stream)."""
        with self._lock:
            if self._pending is not None and now_s >= self._pending.start_s:
                self._active, self._pending = self._pending, None
            m, outcome = self._active, self._outcome
            if m is None or (outcome is not None and outcome.status != ArmStatus.REACHED):
                return None
            # The final setpoint (the heartbeat) goes on until the goal is judged reached and
            # for hold_after_end_s after the end.
            if outcome is not None and m.t(now_s) > m.traj.duration_s + self.cfg.hold_after_end_s:
                return None
            q, dq = m.traj.sample(max(m.t(now_s), 0.0))
            return q, dq, m.goal_seq

    def abort(self, code: ReasonCode, message: str) -> None:
        """Stop the running motion (the driver refused a setpoint or faulted): status fault."""
        with self._lock:
            self._abort_locked(code, message)

    def _abort_locked(self, code: ReasonCode, message: str) -> None:
        m = self._pending or self._active
        if m is None or self._outcome is not None:
            return
        self._pending = None
        self._outcome = _Outcome(
            ArmStatus.FAULT, ReasonCode(code), f"goal {m.goal_seq} aborted: {message}"
        )
        self.counts["aborted"] += 1

    # --- state ---------------------------------------------------------------------------------

    def observe(self, reading: ArmReading, now_s: float) -> ArmView:
        """The status to report for this reading, judging reached against the measured joints."""
        with self._lock:  # one critical section: the outcome judged is the outcome reported
            if reading.status == ArmStatus.FAULT:
                self._abort_locked(ReasonCode.FAULT, f"arm fault: {reading.message}")
            status, code, msg, goal_seq, refusal = self._judge_locked(reading, now_s)
            if refusal is not None:
                msg = "; ".join(s for s in (refusal.text, msg) if s)
                if code == ReasonCode.NONE:
                    code = refusal.code
            if status == ArmStatus.FAULT:
                self._fault_reported = True
        return ArmView(
            status=status,
            goal_seq=goal_seq,
            message=msg,
            reason_code=code,
            refused_goal_seq=-1 if refusal is None else refusal.goal_seq,
            refused_planner_id="" if refusal is None else refusal.planner_id,
        )

    def _judge_locked(
        self, reading: ArmReading, now_s: float
    ) -> tuple[ArmStatus, ReasonCode, str, int, Refusal | None]:
        """(status, code, message, goal seq, refusal) for this reading; the lock is held."""
        m = self._pending or self._active
        refusal = self._refusal
        goal_seq = -1 if m is None else m.goal_seq
        if reading.status == ArmStatus.FAULT:
            status, code, msg = ArmStatus.FAULT, ReasonCode.FAULT, reading.message
        elif m is None:
            status, code, msg = ArmStatus.IDLE, ReasonCode.NONE, ""
        elif self._outcome is not None:
            status, code, msg = self._outcome.status, self._outcome.code, self._outcome.message
        elif self._pending is not None or m.t(now_s) <= m.traj.duration_s:
            status, code, msg = ArmStatus.MOVING, ReasonCode.NONE, ""
        else:
            err = float(np.max(np.abs(np.asarray(reading.q_rad) - m.traj.q_end)))
            still = float(np.max(np.abs(reading.dq_rad_s))) <= self.cfg.still_velocity_rad_s
            late_s = m.t(now_s) - m.traj.duration_s
            if err <= self.cfg.goal_tolerance_rad and still:
                self._outcome = _Outcome(ArmStatus.REACHED, ReasonCode.NONE, "")
                self.counts["reached"] += 1
                status, code, msg = ArmStatus.REACHED, ReasonCode.NONE, ""
            elif late_s > self.cfg.reach_timeout_s:
                msg = (
                    f"goal {m.goal_seq} not reached: joint error {err:.4f} rad "
                    f"{late_s:.1f} s after the trajectory ended (tolerance "
                    f"{self.cfg.goal_tolerance_rad} rad)"
                )
                self._outcome = _Outcome(ArmStatus.FAULT, ReasonCode.TIMEOUT, msg)
                self.counts["timeouts"] += 1
                status, code = ArmStatus.FAULT, ReasonCode.TIMEOUT
            else:
                status, code, msg = ArmStatus.MOVING, ReasonCode.NONE, ""
        return status, code, msg, goal_seq, refusal

    # --- faults --------------------------------------------------------------------------------

    def faulted(self, reading: ArmReading) -> bool:
        """The driver or the last goal is in fault."""
        with self._lock:
            outcome = self._outcome
        return reading.status == ArmStatus.FAULT or (
            outcome is not None and outcome.status == ArmStatus.FAULT
        )

    def should_auto_clear(self, reading: ArmReading, now_s: float) -> bool:
        """A fault may be cleared automatically now: reported at least once by :meth:`observe`
        (no fault goes unseen), at rest, nothing streaming, not too often."""
        if not self.faulted(reading):
            return False
        if float(np.max(np.abs(reading.dq_rad_s))) > self.cfg.still_velocity_rad_s:
            return False
        with self._lock:
            if not self._fault_reported:
                return False
            if now_s - self._last_auto_clear_s < self.cfg.auto_clear_period_s:
                return False
            self._last_auto_clear_s = now_s
        return True

    def cleared(self) -> None:
        """The fault was cleared: a faulted goal outcome becomes idle, nothing resumes."""
        with self._lock:
            self._fault_reported = False
            if self._outcome is not None and self._outcome.status == ArmStatus.FAULT:
                self._outcome = _Outcome(ArmStatus.IDLE, ReasonCode.NONE, "")
            self._pending = None
            self._active = None
