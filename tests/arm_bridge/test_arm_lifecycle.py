"""The goal lifecycle as a pure state machine: no Zenoh, no threads, times passed in."""

from __future__ import annotations

import numpy as np
import pytest

from plantnbv.arm_bridge.arm import ArmReading
from plantnbv.arm_bridge.errors import SafetyError
from plantnbv.arm_bridge.lifecycle import GoalLifecycle, LifecycleConfig
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD
from plantnbv.arm_bridge.trajectory import TrajectoryLimits, plan_joint_trajectory
from plantnbv.common.messages import ArmStatus, ReasonCode

Q0 = np.array(DEFAULT_START_Q_RAD)
Q1 = Q0 + np.array([0.2, -0.1, 0.1, 0.0, 0.1, 0.0, 0.2])
TRAJ = plan_joint_trajectory(Q0, Q1, TrajectoryLimits())


def reading(q, status=ArmStatus.MOVING, dq=None, message=""):
    dq = np.zeros(7) if dq is None else dq
    return ArmReading(np.asarray(q, float), np.asarray(dq, float), status, message, 0)


def test_a_goal_is_reached_only_when_the_measured_joints_are_there():
    lc = GoalLifecycle(LifecycleConfig(goal_tolerance_rad=1e-3, reach_timeout_s=2.0))
    assert lc.observe(reading(Q0, ArmStatus.IDLE), 0.0).status == ArmStatus.IDLE
    lc.admit("p", 1, reading(Q0))
    q0, dq0, switch = lc.start_state(10.0, reading(Q0))
    np.testing.assert_array_equal(q0, Q0)
    assert switch == 10.0 and not np.any(dq0)
    assert lc.accept("p", 1, TRAJ, switch, 10.0)
    end = 10.0 + TRAJ.duration_s
    v = lc.observe(reading(Q0), 10.5)
    assert v.status == ArmStatus.MOVING and v.goal_seq == 1
    q, _dq, seq = lc.setpoint(10.5)
    np.testing.assert_allclose(q, TRAJ.sample(0.5)[0])
    assert seq == 1
    # The trajectory is over but the arm stayed where it was (a driver that dropped every
    # setpoint): never reached; after the timeout, fault with reason timeout.
    assert lc.observe(reading(Q0), end + 1.0).status == ArmStatus.MOVING
    assert lc.setpoint(end + 1.0) is not None  # the heartbeat goes on while waiting
    v = lc.observe(reading(Q0), end + 2.5)
    assert v.status == ArmStatus.FAULT and v.reason_code == ReasonCode.TIMEOUT
    assert "not reached" in v.message and lc.counts["timeouts"] == 1
    assert lc.setpoint(end + 2.5) is None  # streaming stops
    assert lc.counts["reached"] == 0


def test_reached_needs_the_arm_at_rest_within_tolerance():
    lc = GoalLifecycle(LifecycleConfig(goal_tolerance_rad=1e-3))
    lc.accept("p", 1, TRAJ, 0.0, 0.0)
    end = TRAJ.duration_s
    near = Q1 + 5e-4
    assert lc.observe(reading(near, dq=np.full(7, 0.1)), end + 0.1).status == ArmStatus.MOVING
    assert lc.observe(reading(Q1 + 2e-3), end + 0.1).status == ArmStatus.MOVING
    v = lc.observe(reading(near), end + 0.1)
    assert v.status == ArmStatus.REACHED and v.goal_seq == 1 and v.reason_code == ""
    assert lc.setpoint(end + 0.15) is not None  # final setpoint held a little longer
    assert lc.setpoint(end + 0.5) is None


def test_only_accepted_goals_are_remembered_as_duplicates():
    lc = GoalLifecycle()
    r = reading(Q0, ArmStatus.IDLE)
    lc.refuse("planner", 7, ReasonCode.STALE, "old")
    v = lc.observe(r, 0.0)
    assert (v.refused_goal_seq, v.refused_planner_id, v.reason_code) == (7, "planner", "stale")
    assert v.message.startswith("refused goal 7: stale:")
    lc.admit("planner", 7, r)  # the refused seq is not blocked
    assert lc.accept("planner", 7, TRAJ, 0.0, 0.0)
    v = lc.observe(r, 0.1)
    assert v.refused_goal_seq == -1 and v.reason_code == ""  # accepting clears the refusal
    with pytest.raises(SafetyError) as info:
        lc.admit("planner", 7, r)
    assert info.value.code == ReasonCode.DUPLICATE
    lc.admit("other-planner", 7, r)  # the key is (planner_id, seq)


def test_goals_are_refused_while_the_arm_is_faulted():
    lc = GoalLifecycle()
    with pytest.raises(SafetyError) as info:
        lc.admit("p", 1, reading(Q0, ArmStatus.FAULT, message="heartbeat lost"))
    assert info.value.code == ReasonCode.FAULT and "heartbeat lost" in str(info.value)


def test_a_newer_goal_preempts_at_the_margin_without_a_jump():
    lc = GoalLifecycle(LifecycleConfig(preempt_margin_s=0.25))
    long = plan_joint_trajectory(Q0, Q0 + 1.0, TrajectoryLimits())
    assert long.duration_s > 2.0
    lc.accept("p", 1, long, 0.0, 0.0)
    q0, dq0, switch = lc.start_state(1.0, reading(Q0))
    assert switch == 1.25
    np.testing.assert_allclose(q0, long.sample(1.25)[0])
    np.testing.assert_allclose(dq0, long.sample(1.25)[1])
    assert not lc.accept("p", 2, TRAJ, switch, 1.3)  # planned too slowly: plan again
    traj2 = plan_joint_trajectory(q0, Q0, TrajectoryLimits())
    assert lc.accept("p", 2, traj2, switch, 1.1)
    assert lc.setpoint(1.2)[2] == 1  # the old goal until the switch
    q, _dq, seq = lc.setpoint(1.25)
    assert seq == 2
    np.testing.assert_allclose(q, q0)
    assert lc.counts["preempted"] == 1


def test_a_driver_fault_aborts_the_motion_and_a_clear_at_rest_recovers():
    lc = GoalLifecycle(LifecycleConfig(auto_clear_period_s=1.0))
    lc.accept("p", 1, TRAJ, 0.0, 0.0)
    faulted = reading(Q0, ArmStatus.FAULT, message="heartbeat lost: no setpoint for 0.30 s")
    v = lc.observe(faulted, 0.5)
    assert v.status == ArmStatus.FAULT and v.reason_code == ReasonCode.FAULT
    assert lc.setpoint(0.6) is None and lc.counts["aborted"] == 1
    assert lc.faulted(faulted)
    # not while the arm still moves; then once per period
    assert not lc.should_auto_clear(reading(Q0, ArmStatus.FAULT, dq=np.full(7, 0.2)), 1.0)
    assert lc.should_auto_clear(faulted, 1.0)
    assert not lc.should_auto_clear(faulted, 1.5)
    lc.cleared()
    v = lc.observe(reading(Q0, ArmStatus.IDLE), 2.0)
    assert v.status == ArmStatus.IDLE and v.reason_code == ""
    assert not lc.should_auto_clear(reading(Q0, ArmStatus.IDLE), 5.0)
    # and the next goal runs
    lc.admit("p", 2, reading(Q0, ArmStatus.IDLE))
    assert lc.accept("p", 2, TRAJ, 3.0, 3.0) and lc.setpoint(3.1)[2] == 2


def test_a_fault_is_auto_cleared_only_after_it_was_reported():
    # The driver latches a fault between two state reports (a starved state thread): clearing
    # it before observe() reports it would make the fault silent (a race seen under load).
    lc = GoalLifecycle(LifecycleConfig(auto_clear_period_s=0.0))
    lc.accept("p", 1, TRAJ, 0.0, 0.0)
    faulted = reading(Q0, ArmStatus.FAULT, message="heartbeat lost")
    assert lc.faulted(faulted) and not lc.should_auto_clear(faulted, 1.0)
    assert lc.observe(faulted, 1.0).status == ArmStatus.FAULT
    assert lc.should_auto_clear(faulted, 1.1)
    lc.cleared()
    # the next fault must be reported again before it may be cleared
    assert not lc.should_auto_clear(faulted, 2.0)


def test_a_refused_setpoint_aborts_with_its_cause():
    lc = GoalLifecycle()
    lc.accept("p", 1, TRAJ, 0.0, 0.0)
    lc.abort(ReasonCode.JOINT_LIMITS, "driver refused setpoint")
    v = lc.observe(reading(Q0), 0.2)
    assert v.status == ArmStatus.FAULT and v.reason_code == ReasonCode.JOINT_LIMITS
    assert "goal 1 aborted" in v.message


class _Plan:
    def __init__(self, trajectory):
        self.trajectory = trajectory


def test_plan_and_accept_plans_from_the_running_motion_and_retries_when_too_slow():
    lc = GoalLifecycle(LifecycleConfig())
    assert lc.accept("p", 1, TRAJ, 0.0, 0.0)
    lc.admit("p", 2, reading(Q0))
    now = [0.1]
    starts = []

    def slow_then_fast(q0, dq0):
        starts.append(np.array(q0))
        if len(starts) == 1:  # the first plan outlasts the preemption margin
            now[0] += lc.cfg.preempt_margin_s + 0.01
        return _Plan(plan_joint_trajectory(q0, Q0, TrajectoryLimits()))

    plan = lc.plan_and_accept("p", 2, reading(Q0), slow_then_fast, lambda: now[0])
    assert len(starts) == 2
    # each attempt starts on the running trajectory, a margin ahead of the clock at its start
    np.testing.assert_allclose(starts[0], TRAJ.sample(0.1 + lc.cfg.preempt_margin_s)[0])
    np.testing.assert_allclose(starts[1], TRAJ.sample(now[0] + lc.cfg.preempt_margin_s)[0])
    assert lc.counts["preempted"] == 1
    _q, _dq, seq = lc.setpoint(now[0] + lc.cfg.preempt_margin_s + 0.01)
    assert seq == 2 and plan.trajectory is not TRAJ


def test_plan_and_accept_refuses_as_busy_when_every_plan_is_late():
    lc = GoalLifecycle(LifecycleConfig())
    assert lc.accept("p", 1, TRAJ, 0.0, 0.0)
    now = [0.1]

    def always_slow(q0, dq0):
        now[0] += lc.cfg.preempt_margin_s + 0.01
        return _Plan(TRAJ)

    with pytest.raises(SafetyError) as err:
        lc.plan_and_accept("p", 2, reading(Q0), always_slow, lambda: now[0], attempts=3)
    assert err.value.code == ReasonCode.BUSY
    _q, _dq, seq = lc.setpoint(now[0])
    assert seq == 1  # the running goal goes on
