"""The holes an attack found, closed in the pure cores: sender-chosen clearance, future stamps,
sequence numbers trusted forever, the heartbeat's latency, undecodable goals' causes."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from plantnbv.arm_bridge.errors import SafetyError
from plantnbv.arm_bridge.ik import IKConfig
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
from plantnbv.arm_bridge.planning import check_reachability, plan_goal
from plantnbv.arm_bridge.safety import SafetyConfig, check_goal, classify_undecodable_goal
from plantnbv.arm_bridge.sim_wam import SimWAM, SimWAMConfig
from plantnbv.arm_bridge.trajectory import TrajectoryLimits, plan_joint_trajectory
from plantnbv.arm_bridge.zenoh_arm import SetpointGate
from plantnbv.common import codec
from plantnbv.common.messages import ArmStatus, NBVGoal, ReasonCode

Q0 = np.array(DEFAULT_START_Q_RAD)
S = 10**9


@pytest.fixture(scope="module")
def wam():
    return WamModel()


def _forward(T: np.ndarray, d_m: float) -> np.ndarray:
    G = T.copy()
    G[:3, 3] += d_m * T[:3, 2]
    return G


def test_a_pivot_on_the_camera_does_not_switch_the_clearance_rule_off(wam):
    """Attack: goal 8 cm forward along the optical axis, pivot = the current camera position."""
    T0 = camera_pose_world(wam, Q0)
    G = _forward(T0, 0.08)
    pivot = T0[:3, 3].copy()
    cfg, ik, lim = SafetyConfig(), IKConfig(), TrajectoryLimits()
    with pytest.raises(SafetyError) as info:
        plan_goal(wam, Q0, np.zeros(7), G, pivot, ik, lim, cfg, np.random.default_rng(0))
    assert info.value.code == ReasonCode.PIVOT
    r = check_reachability(wam, Q0, G, ik, cfg, np.random.default_rng(0), pivot, lim)
    assert not r.reachable and r.reason_code == ReasonCode.PIVOT
    # pivots behind, too far, or far off the optical axis are refused the same way
    for rel in ([0, 0, -0.2], [0, 0, 1.5], [0.3, 0, 0.1]):
        p = G[:3, 3] + G[:3, :3] @ np.array(rel, float)
        r = check_reachability(wam, Q0, G, ik, cfg, np.random.default_rng(0), p, lim)
        assert not r.reachable and r.reason_code == ReasonCode.PIVOT, rel
    # the same goal about an honest pivot in front of it (the plant 20 cm ahead) is planned
    honest = G[:3, 3] + 0.2 * G[:3, 2]
    plan = plan_goal(wam, Q0, np.zeros(7), G, honest, ik, lim, cfg, np.random.default_rng(0))
    assert plan.min_plant_distance_m >= 0.15 - cfg.distance_tolerance_m


def test_the_configured_plant_box_binds_whatever_pivot_the_sender_chooses(wam):
    T0 = camera_pose_world(wam, Q0)
    G = _forward(T0, 0.08)
    plant = G[:3, 3] + 0.10 * G[:3, 2]  # the real plant, 10 cm in front of the goal
    cfg = SafetyConfig(plant_box_min_m=tuple(plant - 0.02), plant_box_max_m=tuple(plant + 0.02))
    decoy = G[:3, 3] + 0.6 * G[:3, 2]  # a pivot in front of the camera, far from the plant
    with pytest.raises(SafetyError) as info:
        plan_goal(
            wam, Q0, np.zeros(7), G, decoy, IKConfig(), TrajectoryLimits(), cfg,
            np.random.default_rng(0),
        )  # fmt: skip
    assert info.value.code == ReasonCode.PLANT_DISTANCE
    r = check_reachability(wam, Q0, G, IKConfig(), cfg, np.random.default_rng(0))  # pose only
    assert not r.reachable and r.reason_code == ReasonCode.PLANT_DISTANCE


def test_an_infinite_pivot_is_non_finite_and_only_all_nan_means_pose_only(wam):
    T = camera_pose_world(wam, Q0 + 0.1)
    cfg, ik = SafetyConfig(), IKConfig()
    pose_only = check_reachability(wam, Q0, T, ik, cfg, np.random.default_rng(0))
    nan = check_reachability(wam, Q0, T, ik, cfg, np.random.default_rng(0), np.full(3, np.nan))
    assert pose_only.reachable and nan.reachable
    for bad in ([np.inf, 0, 0], [0.5, np.nan, 0.2], [-np.inf, np.inf, np.nan]):
        r = check_reachability(wam, Q0, T, ik, cfg, np.random.default_rng(0), np.array(bad))
        assert not r.reachable and r.reason_code == ReasonCode.NON_FINITE, bad
    with pytest.raises(SafetyError) as info:  # a goal needs a finite pivot
        check_goal(cfg, T, np.array([np.inf, 0, 0]), "p", S, S)
    assert info.value.code == ReasonCode.NON_FINITE


@pytest.mark.parametrize("ahead_s", [3600.0, 100 * 365.25 * 86400.0])
def test_goals_stamped_in_the_future_are_refused(ahead_s):
    cfg = SafetyConfig(max_clock_skew_s=0.5)
    now = 1_800_000_000 * S
    with pytest.raises(SafetyError) as info:
        check_goal(cfg, np.eye(4), np.zeros(3), "p", now + int(ahead_s * 1e9), now)
    assert info.value.code == ReasonCode.FUTURE
    check_goal(cfg, np.eye(4), np.zeros(3), "p", now + int(0.4e9), now)  # within the skew


def test_a_huge_setpoint_seq_does_not_lock_the_driver_out():
    gate = SetpointGate(max_age_s=0.5, max_skew_s=0.25)
    now = 1_000 * S
    assert gate.admit(2**62, now, now) == ReasonCode.NONE  # the forged one
    for k in range(1, 50):  # the bridge's real stream, seq from 0, 10 ms apart
        t = now + k * 10_000_000
        assert gate.admit(k - 1, t, t) == ReasonCode.NONE, k
    t = now + 50 * 10_000_000
    assert gate.admit(10, t - 20_000_000, t) == ReasonCode.STALE  # out of order
    assert gate.admit(11, t - 600_000_000, t) == ReasonCode.STALE  # too old
    assert gate.admit(12, t + 3600 * S, t) == ReasonCode.FUTURE  # +1 h


def test_a_forged_near_future_setpoint_blocks_the_stream_less_than_the_heartbeat():
    gate = SetpointGate(max_age_s=0.5, max_skew_s=0.25)
    now = 1_000 * S
    assert gate.admit(2**62, now + int(0.25e9), now) == ReasonCode.NONE
    blocked = [k for k in range(60) if gate.admit(k, now + k * 10**7, now + k * 10**7) != ""]
    assert max(blocked) * 0.01 <= 0.25 < SimWAMConfig().heartbeat_timeout_s


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_heartbeat_fault_latches_within_one_step_of_the_documented_timeout():
    """On a fake clock: the fault comes 0.3 s (+ at most one 4 ms step) after the last setpoint."""
    clock = _Clock()
    cfg = SimWAMConfig(rate_hz=250.0, heartbeat_timeout_s=0.3)
    sim = SimWAM(Q0, cfg, threaded=False, clock=clock)
    q1 = Q0.copy()
    q1[0] += 1.0
    traj = plan_joint_trajectory(Q0, q1, TrajectoryLimits())
    dt = 1.0 / cfg.rate_hz
    last_sp = None
    fault_t = None
    for _ in range(int(3.0 / dt)):
        if clock.t < 1.0 and round(clock.t / dt) % 2 == 0:  # setpoints at 125 Hz until 1 s
            sim.command(*traj.sample(clock.t), goal_seq=1)
            last_sp = clock.t
        clock.t += dt
        sim.step(dt)
        if sim.state().status == ArmStatus.FAULT:
            fault_t = clock.t
            break
    assert fault_t is not None
    latency = fault_t - last_sp
    assert cfg.heartbeat_timeout_s < latency <= cfg.heartbeat_timeout_s + dt + 1e-9, latency
    assert "no setpoint for 0.30 s" in sim.state().message


def _goal_bytes(**fields) -> bytes:
    g = NBVGoal(
        seq=41, stamp_ns=S, frame_seq=0, planner_id="planner", reason="t", target_leaf=-1,
        T_world_camera_goal=np.eye(4), axis=np.array([0, 0, 1.0]), angle_rad=0.1,
        pivot_m=np.array([0.5, 0, 0.2]),
    )  # fmt: skip
    body = msgpack.unpackb(codec.encode(g), raw=False)
    body.update(fields)
    return msgpack.packb(body, use_bin_type=True)


def test_undecodable_goals_are_classified_from_the_payload_not_the_error_text():
    pivot_inf = {"dtype": "float64", "shape": [3], "data": np.array([np.inf, 0, 0]).tobytes()}
    assert classify_undecodable_goal(_goal_bytes(pivot_m=pivot_inf)) == (
        41, "planner", ReasonCode.NON_FINITE
    )  # fmt: skip
    assert classify_undecodable_goal(_goal_bytes(angle_rad="x")) == (
        41, "planner", ReasonCode.BAD_GOAL
    )  # fmt: skip
    assert classify_undecodable_goal(b"\xc1garbage") == (-1, "", ReasonCode.BAD_GOAL)
    assert classify_undecodable_goal(msgpack.packb([1, 2])) == (-1, "", ReasonCode.BAD_GOAL)
    assert classify_undecodable_goal(_goal_bytes(seq=True))[0] == -1
