"""The planner's side of the goal protocol: send, wait for the arm's answer, re-send, time out.

One :class:`GoalAck` per planner node, pure (no Zenoh: the node feeds it arm states and frame
metadata, it answers what to do). The protocol, as docs/arm_bridge.md states it for the bridge:

* the planner publishes a goal (``NBVGoal.seq`` unique per ``planner_id``) and waits;
* the bridge acknowledges it by an :class:`~plantnbv.common.messages.ArmState` whose
  ``goal_seq`` is the goal's (executing, reached or fault), or refuses it
  (``refused_goal_seq``/``refused_planner_id`` name it, ``reason_code`` says why);
* until acknowledged the same bytes are re-sent every ``resend_s`` (a put can be lost while
  Zenoh learns a new subscriber); a ``duplicate`` refusal means the bridge already has it;
* the wait ends at ``reached``, ``fault``, a refusal, or after ``timeout_s``;
* frames are planned from only when settled, not waiting, and taken after the wait ended
  (their ``arm_state_seq`` at least the ending state's, or, without one, stamped later);
* while the arm reports ``fault`` no frame is planned from; planning resumes by itself once
  the arm reports another status (the operator cleared the fault).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass

from plantnbv.common.messages import ArmState, ArmStatus, Frame, ReasonCode


class Outcome(enum.StrEnum):
    """How the wait for a goal ended."""

    REACHED = "reached"
    FAULT = "fault"
    REFUSED = "refused"
    TIMED_OUT = "timed_out"


class Skip(enum.StrEnum):
    """Why a frame is not planned from (each has a node counter ``frames_ignored_<value>``)."""

    MOVING = "moving"  # not settled, waiting for the arm, or taken before the goal ended
    ARM_FAULT = "arm_fault"  # the arm is faulted


@dataclass(frozen=True)
class Ended:
    """The end of the wait for a goal.

    Attributes:
        goal_seq: the goal.
        outcome: how it ended.
        reason_code: the arm's typed cause (``NONE`` when reached or timed out).
        message: the arm's text, for people.
    """

    goal_seq: int
    outcome: Outcome
    reason_code: ReasonCode = ReasonCode.NONE
    message: str = ""

    def describe(self) -> str:
        """One line for the node's status message."""
        code = f" [{self.reason_code}]" if self.reason_code else ""
        text = f": {self.message}" if self.message else ""
        return f"goal {self.goal_seq}: {self.outcome}{code}{text}"


class GoalAck:
    """State of the goal being waited for.

    Args:
        planner_id: this planner's identity (refusals for other planners are ignored).
        timeout_s: stop waiting for the arm after this long [s].
        resend_s: re-send an unacknowledged goal this often [s].
        clock: monotonic clock [s] (tests pass a fake one).
    """

    def __init__(
        self,
        planner_id: str,
        timeout_s: float,
        resend_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.planner_id = planner_id
        self.timeout_s = timeout_s
        self.resend_s = resend_s
        self._clock = clock
        self.waiting: int | None = None  # seq of the goal waited for
        self._payload: bytes | None = None
        self.acked = False
        self._sent_s = 0.0
        self._resent_s = 0.0
        self._end_state_seq = -1  # seq of the arm state that ended the last wait
        self._end_stamp_ns = 0
        self._goal_frame_stamp_ns = 0
        self.arm_fault: ArmState | None = None  # the latest state, while the arm is faulted
        self.last: Ended | None = None

    def sent(self, seq: int, payload: bytes, frame_stamp_ns: int) -> None:
        """A goal was published (planned from a frame stamped ``frame_stamp_ns``)."""
        self.waiting = seq
        self._payload = payload
        self.acked = False
        self._sent_s = self._resent_s = self._clock()
        self._goal_frame_stamp_ns = frame_stamp_ns + 1

    def _end(self, state: ArmState | None, ended: Ended) -> Ended:
        if state is not None:
            self._end_state_seq = state.seq
            self._end_stamp_ns = state.stamp_ns
        self.waiting = None
        self._payload = None
        self.last = ended
        return ended

    def on_arm_state(self, state: ArmState) -> Ended | None:
        """Feed one arm state; the end of the wait if this state ends it."""
        self.arm_fault = state if state.status == ArmStatus.FAULT else None
        g = self.waiting
        if g is None:
            return None
        refused = state.refused_goal_seq == g and state.refused_planner_id in ("", self.planner_id)
        if refused or state.goal_seq == g:
            self.acked = True
        code = ReasonCode(state.reason_code) if state.reason_code else ReasonCode.NONE
        if refused:
            if code == ReasonCode.DUPLICATE:
                return None  # a re-send crossed the first answer: the bridge has the goal
            return self._end(state, Ended(g, Outcome.REFUSED, code, state.message))
        if state.goal_seq == g and state.status == ArmStatus.REACHED:
            return self._end(state, Ended(g, Outcome.REACHED))
        if state.goal_seq == g and state.status == ArmStatus.FAULT:
            return self._end(state, Ended(g, Outcome.FAULT, code, state.message))
        return None

    def resend_due(self) -> bytes | None:
        """The goal's bytes when a re-send is due (unacknowledged for ``resend_s``), else None."""
        if self.waiting is None or self.acked or self._payload is None:
            return None
        now = self._clock()
        if now - self._resent_s < self.resend_s:
            return None
        self._resent_s = now
        return self._payload

    def check_timeout(self) -> Ended | None:
        """End the wait if the arm has not answered within ``timeout_s``."""
        if self.waiting is None or self._clock() - self._sent_s <= self.timeout_s:
            return None
        return self._end(None, Ended(self.waiting, Outcome.TIMED_OUT, message="no arm answer"))

    def skip_reason(self, frame: Frame) -> Skip | None:
        """Why ``frame`` must not be planned from, or None to plan from it."""
        if self.arm_fault is not None:
            return Skip.ARM_FAULT
        if not frame.arm_settled:
            return Skip.MOVING
        self.check_timeout()
        if self.waiting is not None:
            return Skip.MOVING
        if self._end_state_seq >= 0 and frame.arm_state_seq >= 0:
            if frame.arm_state_seq < self._end_state_seq:
                return Skip.MOVING
        elif frame.stamp_ns < max(self._end_stamp_ns, self._goal_frame_stamp_ns):
            return Skip.MOVING
        return None
