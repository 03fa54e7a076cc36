"""The planner's goal protocol (:class:`GoalAck`), without Zenoh: acknowledge, re-send,
refusals by typed cause, faults and their recovery, time-out."""

from __future__ import annotations

from helpers import messages
from helpers.messages import arm_state
from plantnbv.common.messages import ArmStatus, ReasonCode
from plantnbv.planner.goal_ack import GoalAck, Outcome, Skip


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def frame(stamp_ns, arm_seq=-1, settled=True):
    return messages.frame(stamp_ns=stamp_ns, arm_settled=settled, arm_state_seq=arm_seq)


def make():
    clock = Clock()
    return GoalAck("planner", timeout_s=20.0, resend_s=0.5, clock=clock), clock


def test_resent_until_acknowledged_then_reached_ends_the_wait():
    ack, clock = make()
    ack.sent(7, b"goal-7", frame_stamp_ns=500)
    assert ack.resend_due() is None  # just sent
    clock.t += 0.6
    assert ack.resend_due() == b"goal-7"
    assert ack.resend_due() is None  # not again before resend_s
    assert ack.on_arm_state(arm_state(1, status=ArmStatus.MOVING, goal_seq=7)) is None
    clock.t += 1.0
    assert ack.resend_due() is None  # acknowledged: no more re-sends
    assert ack.skip_reason(frame(2_000, arm_seq=1)) == Skip.MOVING  # still executing
    ended = ack.on_arm_state(arm_state(2, status=ArmStatus.REACHED, goal_seq=7))
    assert ended is not None and ended.outcome == Outcome.REACHED and ack.waiting is None
    assert ack.skip_reason(frame(2_000, arm_seq=1)) == Skip.MOVING  # taken before the end
    assert ack.skip_reason(frame(2_000, arm_seq=2)) is None
    assert ack.skip_reason(frame(2_000, arm_seq=3, settled=False)) == Skip.MOVING


def test_refusal_is_matched_by_the_typed_fields_not_the_text():
    ack, _ = make()
    ack.sent(7, b"g", 0)
    # text that names the goal but no typed fields: not a refusal of it
    assert ack.on_arm_state(arm_state(1, message="refused goal 7: unreachable")) is None
    assert ack.waiting == 7
    # another planner's goal 7, or this planner's goal 6: not ours
    assert (
        ack.on_arm_state(
            arm_state(2, refused_goal_seq=7, refused_planner_id="other", reason_code="unreachable")
        )
        is None
    )
    assert (
        ack.on_arm_state(
            arm_state(
                3, refused_goal_seq=6, refused_planner_id="planner", reason_code="unreachable"
            )
        )
        is None
    )
    assert ack.waiting == 7
    ended = ack.on_arm_state(
        arm_state(4, refused_goal_seq=7, refused_planner_id="planner", reason_code="plant_distance")
    )
    assert ended.outcome == Outcome.REFUSED and ended.reason_code == ReasonCode.PLANT_DISTANCE
    assert "plant_distance" in ended.describe() and ack.waiting is None


def test_duplicate_refusal_acknowledges_and_keeps_waiting():
    ack, clock = make()
    ack.sent(7, b"g", 0)
    assert (
        ack.on_arm_state(
            arm_state(1, refused_goal_seq=7, refused_planner_id="planner", reason_code="duplicate")
        )
        is None
    )
    assert ack.waiting == 7 and ack.acked
    clock.t += 5
    assert ack.resend_due() is None


def test_fault_ends_the_wait_and_blocks_planning_until_the_arm_is_back():
    ack, _ = make()
    ack.sent(7, b"g", 0)
    ended = ack.on_arm_state(
        arm_state(
            1, status=ArmStatus.FAULT, goal_seq=7, reason_code="timeout", message="heartbeat lost"
        )
    )
    assert ended.outcome == Outcome.FAULT and ended.reason_code == ReasonCode.TIMEOUT
    assert ack.skip_reason(frame(5_000, arm_seq=1)) == Skip.ARM_FAULT
    ack.on_arm_state(arm_state(2, status=ArmStatus.FAULT))
    assert ack.skip_reason(frame(5_000, arm_seq=2)) == Skip.ARM_FAULT
    ack.on_arm_state(arm_state(3, status=ArmStatus.IDLE))  # the operator cleared the fault
    assert ack.arm_fault is None
    assert ack.skip_reason(frame(5_000, arm_seq=3)) is None


def test_a_fault_while_idle_blocks_planning_too():
    ack, _ = make()
    ack.on_arm_state(arm_state(1, status=ArmStatus.FAULT, reason_code="fault"))
    assert ack.skip_reason(frame(5_000, arm_seq=1)) == Skip.ARM_FAULT
    ack.on_arm_state(arm_state(2, status=ArmStatus.IDLE))
    assert ack.skip_reason(frame(5_000, arm_seq=2)) is None


def test_no_answer_times_out_and_planning_resumes():
    ack, clock = make()
    ack.sent(7, b"g", frame_stamp_ns=1_000)
    clock.t += 19.0
    assert ack.check_timeout() is None
    assert ack.skip_reason(frame(5_000)) == Skip.MOVING
    clock.t += 2.0
    assert ack.skip_reason(frame(500)) == Skip.MOVING  # older than the goal's frame
    assert ack.last.outcome == Outcome.TIMED_OUT and ack.waiting is None
    assert ack.skip_reason(frame(5_000)) is None
