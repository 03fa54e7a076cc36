"""Trajectories never exceed position/velocity/acceleration limits (property tests)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from plantnbv.arm_bridge.errors import ArmConfigError, TrajectoryError
from plantnbv.arm_bridge.model import WAM7_LOWER_RAD, WAM7_UPPER_RAD
from plantnbv.arm_bridge.trajectory import (
    REST_SPEED_RAD_S,
    TrajectoryLimits,
    check_trajectory_limits,
    plan_from_state,
    plan_joint_trajectory,
)

LO = np.array(WAM7_LOWER_RAD)
HI = np.array(WAM7_UPPER_RAD)

unit7 = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7).map(np.array)
limits_st = st.builds(
    TrajectoryLimits,
    max_velocity_rad_s=st.floats(0.05, 2.0),
    max_acceleration_rad_s2=st.floats(0.05, 5.0),
    command_rate_hz=st.sampled_from([50.0, 100.0, 125.0, 500.0]),
)


def _independent_check(traj, lim):
    """Limits checked here again without the module's checker."""
    q, dq, t = traj.q_rad, traj.dq_rad_s, traj.t_s
    assert np.all(q >= LO - 1e-9) and np.all(q <= HI + 1e-9)
    assert np.all(np.abs(dq) <= lim.v * (1 + 1e-9) + 1e-12)
    dt = np.diff(t)
    assert np.all(dt > 0) and np.all(dt <= 1.0 / lim.command_rate_hz + 1e-9)
    assert np.all(np.abs(np.diff(q, axis=0)) <= lim.v * dt[:, None] * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(np.diff(dq, axis=0)) <= lim.a * dt[:, None] * (1 + 1e-6) + 1e-12)


@settings(max_examples=150, deadline=None)
@given(a=unit7, b=unit7, lim=limits_st)
def test_rest_to_rest_within_limits_and_reaches_goal(a, b, lim):
    q0 = LO + a * (HI - LO)
    q1 = LO + b * (HI - LO)
    traj = plan_joint_trajectory(q0, q1, lim)
    np.testing.assert_allclose(traj.q_rad[0], q0, atol=1e-12)
    np.testing.assert_array_equal(traj.q_rad[-1], q1)
    assert np.all(traj.dq_rad_s[0] == 0) and np.all(traj.dq_rad_s[-1] == 0)
    _independent_check(traj, lim)
    assert check_trajectory_limits(traj, lim, LO, HI) == []
    # Time-synchronised straight line: every sample lies on the segment q0 → q1.
    d = q1 - q0
    if np.linalg.norm(d) > 1e-9:
        s = (traj.q_rad - q0) @ d / (d @ d)
        np.testing.assert_allclose(traj.q_rad, q0 + s[:, None] * d, atol=1e-9)
        assert np.all(np.diff(s) >= -1e-12)


@settings(max_examples=100, deadline=None)
@given(a=unit7, b=unit7, v=st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7), lim=limits_st)
# Speeds at the rest threshold: a braking shorter than the time resolution (a CI failure).
@example(
    np.zeros(7),
    np.zeros(7),
    [0.0] * 6 + [5.960464477539063e-08],
    TrajectoryLimits(0.0546875, 1.0, 50.0),
)
@example(np.zeros(7), np.zeros(7), [0.0] * 6 + [1e-7], TrajectoryLimits(0.05, 5.0, 50.0))
def test_preempt_from_moving_state_within_limits(a, b, v, lim):
    # Start in the inner half of the range so braking cannot leave the limits.
    q0 = LO + (0.25 + 0.5 * a) * (HI - LO)
    q1 = LO + b * (HI - LO)
    dq0 = np.array(v) * lim.v * 0.3
    traj = plan_from_state(q0, dq0, q1, lim)
    # A state slower than REST_SPEED_RAD_S on every joint is rest: no braking is planned.
    expected_dq0 = dq0 if np.max(np.abs(dq0)) >= REST_SPEED_RAD_S else np.zeros(7)
    np.testing.assert_allclose(traj.dq_rad_s[0], expected_dq0, rtol=1e-7, atol=0.0)
    np.testing.assert_array_equal(traj.q_rad[-1], q1)
    T_stop = np.max(np.abs(dq0) / lim.a)
    q_stop = q0 + 0.5 * dq0 * T_stop
    if np.all(q_stop >= LO) and np.all(q_stop <= HI):
        _independent_check(traj, lim)
    else:  # braking alone would leave the limits: the checker must say so (planning refuses)
        assert any(p.code == "joint_limits" for p in check_trajectory_limits(traj, lim, LO, HI))


def test_duration_of_a_known_move():
    # One joint, 1 rad at 0.5 rad/s and 0.5 rad/s²: 1 s accel, 1 s cruise, 1 s decel = 3 s.
    q0 = np.zeros(7)
    q1 = q0.copy()
    q1[2] = 1.0
    traj = plan_joint_trajectory(q0, q1, TrajectoryLimits())
    assert traj.duration_s == pytest.approx(3.0)
    assert np.max(traj.dq_rad_s[:, 2]) == pytest.approx(0.5)
    assert len(traj.t_s) == 301  # sampled at 100 Hz


def test_checker_detects_violations():
    lim = TrajectoryLimits()
    q1 = np.zeros(7)
    q1[0] = 1.0
    traj = plan_joint_trajectory(np.zeros(7), q1, TrajectoryLimits(max_velocity_rad_s=1.0))
    assert any(p.code == "velocity_limits" for p in check_trajectory_limits(traj, lim, LO, HI))
    fast = plan_joint_trajectory(np.zeros(7), q1, TrajectoryLimits(max_acceleration_rad_s2=2.0))
    assert any(p.code == "acceleration_limits" for p in check_trajectory_limits(fast, lim, LO, HI))
    assert any(p.code == "joint_limits" for p in check_trajectory_limits(traj, lim, LO, LO + 0.5))


def test_bad_inputs():
    with pytest.raises(TrajectoryError, match="finite"):
        plan_joint_trajectory(np.zeros(7), np.full(7, np.nan), TrajectoryLimits())
    with pytest.raises(ArmConfigError, match="positive"):
        TrajectoryLimits(max_velocity_rad_s=0.0)
    with pytest.raises(ArmConfigError, match="command_rate_hz"):
        TrajectoryLimits(command_rate_hz=0.0)
