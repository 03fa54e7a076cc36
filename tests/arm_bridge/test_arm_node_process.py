"""The bridge as separate processes on loopback Zenoh (explicit tcp endpoints, scouting off).

goal in → trajectory out → the simulated arm reaches it → ArmState ``reached`` with the camera
within 1 mm / 0.01 rad; the reachability queryable answers; NaN and out-of-workspace goals are
refused with a status; the same again with the robot in its own process (``--arm zenoh`` +
``wam-sim``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
from arm_watch import Watch, goal

from plantnbv.arm_bridge.kinematics import camera_pose_world, pose_error
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import (
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
)
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

pytestmark = pytest.mark.slow
KEYS = Keys("armtest")


def _spawn(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "plantnbv.arm_bridge.cli", *args, "--cell", KEYS.cell],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
    )


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.stdout.read().decode(errors="replace") if proc.stdout else ""


def _Listener(session) -> Watch:
    return Watch(session, KEYS)


def _goal(seq: int, T: np.ndarray, pivot: np.ndarray) -> NBVGoal:
    return goal(seq, T, pivot, planner_id="test")


def _exercise_bridge(session, listener: _Listener) -> None:
    wam = WamModel()
    first = listener.wait(lambda s: s.states[-1] if s.states else None, 30, "first ArmState")
    np.testing.assert_allclose(first.q_rad, DEFAULT_START_Q_RAD, atol=1e-6)
    # The state streams, measured from the states' stamps (delivery in bunches is not the arm's
    # rate). The bound is wide: a machine at load 10 on 2 cores gave 43 Hz; the nominal 100 Hz
    # schedule itself is tested on a fake clock (tests/common/test_common_rate.py).
    n0 = len(listener.states)
    time.sleep(1.0)
    window = listener.states[n0:]
    rate = (len(window) - 1) / ((window[-1].stamp_ns - window[0].stamp_ns) / 1e9)
    print(f"ArmState rate {rate:.1f} Hz")
    assert rate >= 20, f"ArmState at {rate:.0f} Hz"

    q_goal = np.array(DEFAULT_START_Q_RAD) + np.array([0.15, -0.1, 0.2, 0.1, -0.2, 0.15, 0.3])
    T_goal = camera_pose_world(wam, q_goal)
    pivot = T_goal[:3, 3] + 0.2 * T_goal[:3, 2]  # a plant point 20 cm in front of the camera

    # Reachability queryable.
    replies = list(
        session.get(
            KEYS.reachable,
            payload=codec.encode(ReachabilityQuery(T_world_camera=T_goal)),
            timeout=10.0,
        )
    )
    assert replies and replies[0].ok is not None
    rep = codec.decode(replies[0].ok.payload.to_bytes(), ReachabilityReply)
    assert rep.reachable and rep.joint_distance_rad > 0.05
    far = np.eye(4)
    far[:3, 3] = [0.9, 0.0, 1.15]
    replies = list(
        session.get(
            KEYS.reachable,
            payload=codec.encode(ReachabilityQuery(T_world_camera=far)),
            timeout=10.0,
        )
    )
    rep = codec.decode(replies[0].ok.payload.to_bytes(), ReachabilityReply)
    assert not rep.reachable and rep.reason

    pub = session.declare_publisher(KEYS.goal)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)

    # NaN goal: built on the wire (the codec refuses to encode one).
    body = msgpack.unpackb(codec.encode(_goal(1, T_goal, pivot)), raw=False)
    nan_pose = T_goal.copy()
    nan_pose[0, 3] = np.nan
    body["T_world_camera_goal"]["data"] = nan_pose.astype("<f8").tobytes()
    pub.put(msgpack.packb(body, use_bin_type=True))
    listener.wait(
        lambda s: any(
            "refused goal 1" in m.message and "non_finite" in m.message for m in s.status
        ),
        10,
        "status refusing the NaN goal",
    )
    # Out-of-workspace goal: below the table.
    T_low = T_goal.copy()
    T_low[2, 3] = -0.2
    pub.put(codec.encode(_goal(2, T_low, pivot)))
    listener.wait(
        lambda s: any("refused goal 2" in m.message and "workspace" in m.message for m in s.status),
        10,
        "status refusing the out-of-workspace goal",
    )

    # The planner's query carries the goal's pivot: the bridge plans the whole move, and the goal
    # that follows reuses that plan.
    replies = list(
        session.get(
            KEYS.reachable,
            payload=codec.encode(ReachabilityQuery(T_world_camera=T_goal, pivot_m=pivot)),
            timeout=10.0,
        )
    )
    rep_path = codec.decode(replies[0].ok.payload.to_bytes(), ReachabilityReply)
    assert rep_path.reachable, rep_path.reason

    # A real goal.
    pub.put(codec.encode(_goal(3, T_goal, pivot)))
    traj = listener.wait(
        lambda s: next((t for t in s.trajs if t.goal_seq == 3), None),
        20,
        "JointTrajectory for goal 3",
    )
    np.testing.assert_allclose(traj.positions_rad[0], DEFAULT_START_Q_RAD, atol=1e-4)
    listener.wait(
        lambda s: any(m.status == "moving" and m.goal_seq == 3 for m in s.states), 10, "moving"
    )
    reached = listener.wait(
        lambda s: next((m for m in s.states if m.status == "reached" and m.goal_seq == 3), None),
        traj.time_from_start_s[-1] + 20,
        "ArmState reached for goal 3",
    )
    ep, er = pose_error(reached.T_world_camera, T_goal)
    assert ep < 1e-3 and er < 0.01, (ep, er)
    np.testing.assert_allclose(
        traj.positions_rad[-1], rep_path.q_rad, atol=1e-9
    )  # the queried plan
    listener.wait(
        lambda s: any(m.counters.get("plan_cache_hits", 0) >= 1 for m in s.status),
        10,
        "status counting the reused plan",
    )
    # The same seq again is refused, not executed twice.
    pub.put(codec.encode(_goal(3, T_goal, pivot)))
    listener.wait(
        lambda s: any("refused goal 3" in m.message and "duplicate" in m.message for m in s.status),
        10,
        "duplicate goal refused",
    )
    assert len([t for t in listener.trajs if t.goal_seq == 3]) == 1
    pub.undeclare()


def test_bridge_process_with_in_process_sim():
    port = free_tcp_port()
    proc = _spawn(["run", "--arm", "sim", "--listen", f"tcp/127.0.0.1:{port}"])
    session = None
    try:
        time.sleep(0.5)
        session = open_session(SessionConfig.loopback(port))
        listener = _Listener(session)
        _exercise_bridge(session, listener)
    finally:
        if session is not None:
            session.close()
        out = _stop(proc)
    assert proc.returncode in (0, -15), out


def test_bridge_and_wam_sim_as_separate_processes(tmp_path):
    port = free_tcp_port()
    robot = _spawn(["wam-sim", "--listen", f"tcp/127.0.0.1:{port}"])
    # A slow arm (0.15 rad/s), so that the kill below lands mid-motion even when this process
    # sees the motion seconds late on a busy machine (at 0.5 rad/s the 3.4 s move once ended first).
    cfg = tmp_path / "bridge.toml"
    cfg.write_text("[trajectory]\nmax_velocity_rad_s = 0.15\n")
    bridge = None
    session = None
    try:
        time.sleep(0.5)
        bridge = _spawn(
            ["run", "--arm", "zenoh", "--connect", f"tcp/127.0.0.1:{port}", "--config", str(cfg)]
        )
        session = open_session(SessionConfig.loopback(port))
        listener = _Listener(session)
        _exercise_bridge(session, listener)
        # Kill the bridge mid-motion: the robot process must fault on the missing heartbeat.
        wam = WamModel()
        js_status: list[str] = []
        js_q1: list[float] = []
        from plantnbv.common.messages import JointState

        def on_js(sample) -> None:
            m = codec.decode(sample.payload.to_bytes(), JointState)
            js_status.append(m.status)
            js_q1.append(float(m.q_rad[0]))

        sub = session.declare_subscriber(KEYS.joint_state, on_js)
        # a long move (~8 s at 0.15 rad/s), so that the kill lands mid-motion on a loaded machine
        q_far = np.array(DEFAULT_START_Q_RAD) + np.array([1.2, 0, 0, 0, 0, 0, 0])
        T_far = camera_pose_world(wam, q_far)
        pub = session.declare_publisher(KEYS.goal)
        time.sleep(0.3)
        pub.put(codec.encode(_goal(10, T_far, T_far[:3, 3] + 0.3 * T_far[:3, 2])))
        listener.wait(
            lambda s: any(m.goal_seq == 10 and m.status == "moving" for m in s.states),
            20,
            "moving 10",
        )
        # Kill only once the robot itself has left its start: the bridge reports "moving" as it
        # sends the trajectory's first setpoint, which holds the start at rest, and a kill right
        # then leaves the robot at a reached setpoint, with nothing to fault on.
        q1_start = js_q1[0]
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and abs(js_q1[-1] - q1_start) < 0.005:
            time.sleep(0.01)
        assert abs(js_q1[-1] - q1_start) >= 0.005, "the robot did not start the move"
        bridge.kill()
        bridge.wait(5)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not js_status or js_status[-1] != "fault"):
            time.sleep(0.05)
        assert js_status and js_status[-1] == "fault", js_status[-8:]
        sub.undeclare()
        pub.undeclare()
    finally:
        if session is not None:
            session.close()
        if bridge is not None:
            _stop(bridge)
        out = _stop(robot)
    assert robot.returncode in (0, -15), out
