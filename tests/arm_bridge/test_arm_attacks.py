"""The attacks and faults of the review, performed on loopback Zenoh against a running bridge.

The bridge (and, where named, the simulated WAM behind ``--arm zenoh``) run in this process on
their own sessions; a client session plays the attacker, the operator or the planner. Every
negative check waits on an event or a counter the bridge publishes, never on a sleep.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading

import msgpack
import numpy as np
import pytest
from arm_watch import WAIT_S, Watch, goal

from conftest import wait_for
from plantnbv.arm_bridge.arm import Arm, ArmReading, DriverContext
from plantnbv.arm_bridge.config import config_from_dict
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
from plantnbv.arm_bridge.node import ArmBridgeNode
from plantnbv.arm_bridge.sim_wam import SimWAM
from plantnbv.arm_bridge.zenoh_arm import run_wam_sim
from plantnbv.common import codec
from plantnbv.common.messages import (
    ArmStatus,
    JointCommand,
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
    ReasonCode,
)
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig, open_session
from plantnbv.common.timeutil import now_ns

pytestmark = pytest.mark.slow
Q0 = np.array(DEFAULT_START_Q_RAD)
WAM = WamModel()


def a_goal_pose(dq=(0.15, -0.1, 0.2, 0.1, -0.2, 0.15, 0.3)):
    """A reachable camera pose and an honest pivot 20 cm in front of it."""
    T = camera_pose_world(WAM, Q0 + np.array(dq))
    return T, T[:3, 3] + 0.2 * T[:3, 2]


class Cell:
    """A bridge on a listening session, an optional wam-sim node, and a client session."""

    def __init__(self, port: int, arm_kind="sim", arm=None, node_cfg=None, with_wam_sim=False):
        self.cfg = config_from_dict({"node": dict(node_cfg or {})})
        self.wam_node = None
        self.wam_thread = None
        self.cell = "atk"
        self.port = port
        listen = SessionConfig.loopback(port, listen=True)
        if with_wam_sim:  # the robot side listens; the bridge connects to it
            self.wam_node = Node("wam_sim", listen, self.cell)
            self.sim = SimWAM(Q0, self.cfg.sim, WAM.lower_rad, WAM.upper_rad, threaded=True)
            self.wam_thread = threading.Thread(
                target=run_wam_sim, args=(self.wam_node, self.sim), daemon=True
            )
            self.wam_thread.start()
            bridge_session = SessionConfig.loopback(port)
        else:
            bridge_session = listen
        self.bridge = ArmBridgeNode(self.cfg, bridge_session, arm_kind, self.cell, arm=arm)
        self.bridge.start()
        self.spinner = threading.Thread(target=self.bridge.spin, daemon=True)  # 1 Hz status
        self.spinner.start()
        self.client = open_session(SessionConfig.loopback(port))
        self.keys = self.bridge.keys
        self.watch = Watch(self.client, self.keys)
        self.goals = self.client.declare_publisher(self.keys.goal)
        assert wait_for(lambda: self.goals.matching_status.matching, WAIT_S)
        self.watch.until(lambda w: w.states and w.status, "first ArmState and Status")

    def put_goal(self, g: NBVGoal | bytes) -> None:
        self.goals.put(g if isinstance(g, bytes) else codec.encode(g))

    def ask(self, key: str, payload: bytes | None):
        replies = list(self.client.get(key, payload=payload, timeout=WAIT_S))
        assert replies and replies[0].ok is not None, replies
        return replies[0].ok.payload.to_bytes()

    def reachable(self, T, pivot=None) -> ReachabilityReply:
        q = ReachabilityQuery(T_world_camera=T) if pivot is None else None
        q = q or ReachabilityQuery(T_world_camera=T, pivot_m=pivot)
        return codec.decode(self.ask(self.keys.reachable, codec.encode(q)), ReachabilityReply)

    def reached(self, seq: int):
        return self.watch.until(
            lambda w: w.state(lambda m: m.goal_seq == seq and m.status == ArmStatus.REACHED),
            f"goal {seq} reached",
        )

    def refused(self, seq: int, code: ReasonCode):
        return self.watch.until(
            lambda w: w.state(lambda m: m.refused_goal_seq == seq and m.reason_code == code),
            f"goal {seq} refused as {code}",
        )

    def close(self) -> None:
        self.watch.close()
        with contextlib.suppress(Exception):
            self.goals.undeclare()
        self.client.close()
        self.bridge.stop_event.set()
        self.spinner.join(10)
        self.bridge.close()
        if self.wam_node is not None:
            self.wam_node.stop_event.set()
            self.wam_thread.join(10)
            self.wam_node.close()


@pytest.fixture
def cell(free_port):
    made: list[Cell] = []

    def make(**kw) -> Cell:
        c = Cell(free_port, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def test_refusals_are_typed_counted_and_do_not_block_a_later_valid_goal(cell):
    c = cell()
    T, pivot = a_goal_pose()
    # 8: an undecodable goal counts as a bad message, not as a refused goal, and says why.
    body = msgpack.unpackb(codec.encode(goal(1, T, pivot)), raw=False)
    nan_pose = T.copy()
    nan_pose[0, 3] = np.nan
    body["T_world_camera_goal"]["data"] = nan_pose.astype("<f8").tobytes()
    c.put_goal(msgpack.packb(body, use_bin_type=True))
    c.refused(1, ReasonCode.NON_FINITE)
    c.put_goal(b"\x92\x01")  # truncated / not a message
    c.watch.until(lambda w: w.counter("bad_messages") >= 2, "two bad messages counted")
    assert c.watch.counter("goals_refused") == 0
    # 8: a bad reachability query is answered, and counted.
    rep = codec.decode(c.ask(c.keys.reachable, b"\x00garbage"), ReachabilityReply)
    assert not rep.reachable and rep.reason_code == ReasonCode.BAD_GOAL
    c.watch.until(lambda w: w.counter("bad_queries") >= 1, "bad query counted")
    c.watch.until(lambda w: w.counter("bad_messages") >= 3, "bad query in bad_messages")
    # 3: future stamps (+1 h, +100 years) are refused.
    for seq, ahead_s in ((2, 3600), (3, 100 * 365 * 86400)):
        c.put_goal(goal(seq, T, pivot, stamp_ns=now_ns() + ahead_s * 10**9))
        st = c.refused(seq, ReasonCode.FUTURE)
        assert st.refused_planner_id == "planner" and "refused goal" in st.message
    # 2: a pivot on the camera is refused, for a goal and for a query.
    T_now = camera_pose_world(WAM, Q0)
    fwd = T_now.copy()
    fwd[:3, 3] += 0.08 * T_now[:3, 2]
    assert c.reachable(fwd, T_now[:3, 3]).reason_code == ReasonCode.PIVOT
    c.put_goal(goal(4, fwd, T_now[:3, 3].copy()))
    c.refused(4, ReasonCode.PIVOT)
    # 4: a stale goal with seq S, then a valid one with the same seq: the valid one runs.
    c.put_goal(goal(77, T, pivot, stamp_ns=now_ns() - 60 * 10**9))
    c.refused(77, ReasonCode.STALE)
    c.put_goal(goal(77, T, pivot))
    reached = c.reached(77)
    assert reached.refused_goal_seq == -1 and reached.reason_code == ""
    c.watch.until(lambda w: w.counter("goals_refused") >= 4, "four valid goals refused")
    assert c.watch.counter("goals_executed") == 1
    # an accepted goal is a duplicate the second time
    c.put_goal(goal(77, T, pivot))
    c.refused(77, ReasonCode.DUPLICATE)


class StuckArm(Arm):
    """A driver that takes every setpoint and never moves (a locked-out or dead controller)."""

    def __init__(self) -> None:
        self.commands = 0

    @classmethod
    def from_context(cls, ctx: DriverContext) -> StuckArm:
        return cls()

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def state(self) -> ArmReading:
        return ArmReading(Q0.copy(), np.zeros(7), ArmStatus.IDLE, "", now_ns())

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        self.commands += 1

    def clear_fault(self) -> str:
        return "no fault"


def test_a_goal_the_arm_never_reaches_is_reported_timeout_never_reached(cell):
    arm = StuckArm()
    c = cell(arm=arm, node_cfg={"reach_timeout_s": 0.5, "auto_clear_fault": False})
    T, pivot = a_goal_pose((0.05, 0, 0, 0, 0, 0, 0.05))
    c.put_goal(goal(5, T, pivot))
    st = c.watch.until(
        lambda w: w.state(lambda m: m.goal_seq == 5 and m.reason_code == ReasonCode.TIMEOUT),
        "goal 5 timed out",
    )
    assert st.status == ArmStatus.FAULT and "not reached" in st.message
    assert arm.commands > 0
    with c.watch.lock:
        assert not any(m.status == ArmStatus.REACHED for m in c.watch.states)
    c.watch.until(lambda w: w.counter("goals_timed_out") >= 1, "timeout counted")
    c.watch.until(lambda w: w.status[-1].state == "degraded", "status degraded")


def test_one_huge_command_seq_does_not_lock_out_the_wam_sim(cell):
    c = cell(arm_kind="zenoh", with_wam_sim=True)
    forged = JointCommand(seq=2**62, stamp_ns=now_ns(), goal_seq=99, q_rad=Q0, dq_rad_s=np.zeros(7))
    c.client.put(c.keys.arm_command, codec.encode(forged))
    c.watch.until(lambda w: w.joints, "JointState from wam-sim")
    T, pivot = a_goal_pose()
    c.put_goal(goal(6, T, pivot))
    reached = c.reached(6)
    assert np.linalg.norm(reached.T_world_camera[:3, 3] - T[:3, 3]) < 1e-3
    with c.watch.lock:
        js = c.watch.joints[-1]
    assert np.linalg.norm(camera_pose_world(WAM, js.q_rad)[:3, 3] - T[:3, 3]) < 1e-3


def _stall_streaming(bridge: ArmBridgeNode, after_setpoints: int = 5) -> threading.Event:
    """Make the bridge's setpoint stream stop while the event is set (a stalled process).

    The event sets itself after ``after_setpoints`` streamed setpoints, so the stall always
    falls inside the motion, however late an observer sees that the arm is moving.
    """
    stalled = threading.Event()
    setpoint = bridge.lifecycle.setpoint
    streamed = [0]

    def stalling(now_s):
        if stalled.is_set():
            return None
        out = setpoint(now_s)
        if out is not None:
            streamed[0] += 1
            if streamed[0] == after_setpoints:
                stalled.set()
        return out

    bridge.lifecycle.setpoint = stalling
    return stalled


def _far_goal(seq: int) -> NBVGoal:
    T = camera_pose_world(WAM, Q0 + np.array([1.0, 0, 0, 0, 0, 0, 0]))
    return goal(seq, T, T[:3, 3] + 0.3 * T[:3, 2])


def test_a_latched_wam_sim_fault_refuses_goals_until_the_operator_clears_it(cell, tmp_path):
    c = cell(arm_kind="zenoh", with_wam_sim=True, node_cfg={"auto_clear_fault": False})
    stalled = _stall_streaming(c.bridge)
    c.put_goal(_far_goal(10))
    c.watch.until(lambda w: w.state(lambda m: m.goal_seq == 10 and m.status == "moving"), "moving")
    assert stalled.wait(30.0)
    st = c.watch.until(
        lambda w: w.state(lambda m: m.status == ArmStatus.FAULT and "heartbeat" in m.message),
        "heartbeat fault",
    )
    assert st.reason_code == ReasonCode.FAULT
    c.watch.until(lambda w: w.status[-1].state == "degraded", "bridge degraded")
    stalled.clear()
    T, pivot = a_goal_pose()
    c.put_goal(goal(11, T, pivot))
    st = c.refused(11, ReasonCode.FAULT)
    assert "clear" in st.message
    # A wildcard query (someone browsing the keys) is not the operator's action.
    for ke in ("plantnbv/**", f"plantnbv/{c.cell}/arm/*", f"plantnbv/{c.cell}/arm/**"):
        list(c.client.get(ke, timeout=10.0))
    c.watch.until(lambda w: w.counter("wildcard_clear_queries") >= 3, "wildcard queries ignored")
    assert c.wam_node.counters.get("wildcard_clear_queries", 0) >= 2
    with c.watch.lock:
        assert c.watch.joints[-1].status == ArmStatus.FAULT
    # The documented operator action: plantnbv-arm clear-fault.
    out = subprocess.run(
        [sys.executable, "-m", "plantnbv.arm_bridge.cli", "clear-fault", "--cell", c.cell,
         "--connect", f"tcp/127.0.0.1:{c.port}", "--timeout-s", "30"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert "fault cleared" in out.stdout and "heartbeat" in out.stdout
    c.watch.until(lambda w: w.status[-1].state == "ok", "bridge ok again")
    c.put_goal(goal(12, T, pivot))
    c.reached(12)
    assert c.wam_node.counters["faults_cleared"] == 1


def test_after_a_heartbeat_fault_the_bridge_recovers_by_itself_when_configured(cell):
    c = cell(node_cfg={"auto_clear_fault": True})
    stalled = _stall_streaming(c.bridge)
    c.put_goal(_far_goal(20))
    c.watch.until(lambda w: w.state(lambda m: m.goal_seq == 20 and m.status == "moving"), "moving")
    assert stalled.wait(30.0)
    c.watch.until(
        lambda w: w.state(lambda m: m.status == ArmStatus.FAULT and "heartbeat" in m.message),
        "heartbeat fault",
    )
    stalled.clear()
    # No goal is needed: once at rest the fault is cleared, and the bridge says so.
    c.watch.until(lambda w: w.counter("faults_cleared") >= 1, "fault cleared automatically")
    c.watch.until(
        lambda w: w.states[-1].status == ArmStatus.IDLE and w.status[-1].state == "ok",
        "idle and ok",
    )
    T, pivot = a_goal_pose()
    c.put_goal(goal(21, T, pivot))
    c.reached(21)
