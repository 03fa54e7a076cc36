"""The planner node on loopback Zenoh: in-process with synthetic frames, and as a separate
process fed by the edge process."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from helpers import messages
from helpers import planner_synthetic as syn
from helpers.collector import Collector
from helpers.timing import hang_timeout_s, load_factor
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import (
    ArmState,
    ArmStatus,
    NBVGoal,
    RegionKind,
    Segmentation,
    Status,
)
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session
from plantnbv.planner.node import PlannerNode, PlannerNodeConfig

KEYS = Keys("default")


def _frame(seq, f, settled=True, arm_seq=-1, depth=None):
    return messages.frame(
        f.depth_m if depth is None else depth,
        seq=seq,
        K=f.K,
        amplitude=f.amplitude,
        flags=f.flags,
        arm_settled=settled,
        arm_state_seq=arm_seq,
    )


class _Collector(Collector):
    """The planner's goals, segmentations and statuses."""

    def __init__(self, session):
        super().__init__(
            session,
            goals=(KEYS.goal, NBVGoal),
            segs=(KEYS.segmentation, Segmentation),
            status=(KEYS.status("planner"), Status),
        )

    @property
    def goals(self) -> list[NBVGoal]:
        return self["goals"]

    @property
    def segs(self) -> list[Segmentation]:
        return self["segs"]

    @property
    def status(self) -> list[Status]:
        return self["status"]


def _wait(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_node_plans_waits_for_the_arm_and_survives_bad_input():
    port = free_tcp_port()
    node = PlannerNode(
        SessionConfig.loopback(port, listen=True),
        node_config=PlannerNodeConfig(goal_timeout_s=30.0),
    )
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    client = open_session(SessionConfig.loopback(port))
    try:
        col = _Collector(client)
        pub_frame = client.declare_publisher(KEYS.frame)
        pub_arm = client.declare_publisher(KEYS.arm_state)
        assert _wait(lambda: pub_frame.matching_status.matching)
        f = syn.occlusion_scene()

        def counter(name: str) -> float:
            with node._lock:
                return node.counters.get(name, 0)

        # A frame taken while the arm moves is not planned from (seen, counted, no goal).
        pub_frame.put(codec.encode(_frame(0, f, settled=False)))
        assert _wait(lambda: counter("frames_ignored_moving") == 1, timeout=60)
        assert col.goals == [] and counter("frames_planned") == 0
        pub_frame.put(codec.encode(_frame(1, f)))
        assert _wait(lambda: len(col.goals) == 1, timeout=60)
        g = col.goals[0]
        assert g.frame_seq == 1 and g.planner_id == "planner" and g.reason.startswith("occlusion")
        assert g.target_track_id == g.target_leaf and g.region_kind == RegionKind.OCCLUSION
        assert _wait(lambda: len(col.segs) >= 1, timeout=60)
        assert col.segs[-1].frame_seq == 1 and len(col.segs[-1].leaves) == 2
        # While the arm executes the goal, settled frames are not planned from.
        pub_frame.put(codec.encode(_frame(2, f)))
        assert _wait(lambda: counter("frames_ignored_moving") == 2, timeout=60)
        # (An unacknowledged goal is re-sent with its seq every goal_resend_s: count goals.)
        assert len({g.seq for g in col.goals}) == 1
        # Garbage is counted as a bad message; the node lives.
        pub_frame.put(b"\x00garbage")
        assert _wait(lambda: counter("bad_messages") == 1, timeout=60)
        arm = ArmState(
            seq=10,
            stamp_ns=time.time_ns(),
            q_rad=np.zeros(7),
            dq_rad_s=np.zeros(7),
            T_world_camera=np.eye(4),
            status=ArmStatus.REACHED,
            goal_seq=g.seq,
        )
        pub_arm.put(codec.encode(arm))
        assert _wait(lambda: node.ack.waiting is None, timeout=60)
        # A frame with no valid pixels: a null goal with the reason in the status.
        nan = np.full_like(f.depth_m, np.nan)
        pub_frame.put(codec.encode(_frame(5, f, arm_seq=11, depth=nan)))
        assert _wait(lambda: any("no valid pixels" in s.message for s in col.status), timeout=60)
        # A frame after the arm reached is planned from again; the same view would add nothing
        # to the fused model (target seen enough), a new situation gives the next goal.
        pub_frame.put(codec.encode(_frame(6, syn.ambiguity_scene(), arm_seq=11)))
        assert _wait(lambda: len({g.seq for g in col.goals}) == 2, timeout=60)
        # the status published after that plan (the goal may arrive before it)
        assert _wait(
            lambda: any(s.counters.get("views_used") == 2 for s in list(col.status)), timeout=60
        )
        last = next(s for s in reversed(col.status) if s.counters.get("views_used") == 2).counters
        assert last["bad_messages"] >= 1
        assert last["frames_skipped"] >= 2  # seq 3, 4 never arrived
        assert "plan_time_ms" in last
    finally:
        client.close()
        node.stop_event.set()
        t.join(5)
        node.close()


def test_every_bad_frame_of_a_flood_is_counted():
    """Bad frames are counted on receipt, not only the newest one the planner takes."""
    port = free_tcp_port()
    node = PlannerNode(SessionConfig.loopback(port, listen=True))
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    client = open_session(SessionConfig.loopback(port))
    try:
        pub = client.declare_publisher(KEYS.frame, congestion_control=zenoh.CongestionControl.BLOCK)
        assert _wait(lambda: pub.matching_status.matching, timeout=60)
        f = syn.occlusion_scene()
        good = codec.encode(_frame(0, f, settled=False))
        n_bad = 300
        for i in range(n_bad):
            pub.put(b"\x93not a frame" if i % 2 else good[: len(good) // 2])
            if i % 100 == 0:
                pub.put(good)

        def counts():
            with node._lock:
                return node.counters["bad_messages"], node.counters["frames"]

        assert _wait(lambda: counts() == (n_bad, 3), timeout=120), counts()
    finally:
        client.close()
        node.stop_event.set()
        t.join(5)
        node.close()


def _have_edge() -> bool:
    try:
        import plantnbv.edge.node  # noqa: F401
        import plantnbv.edge.sim  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.skipif(not _have_edge(), reason="plantnbv.edge (node + sim) not installed")
def test_planner_process_fed_by_edge_process_publishes_a_goal_within_1s():
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    bin_dir = os.path.dirname(sys.executable)
    edge = subprocess.Popen(
        [
            os.path.join(bin_dir, "plantnbv-edge"),
            "run",
            "--camera",
            "sim",
            "--scene",
            "occlusion",
            "--rate",
            "10",
            "--listen",
            ep,
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    client = open_session(SessionConfig(connect=(ep,)))
    planner = None
    try:
        got_frame = threading.Event()
        sub_f = client.declare_subscriber(KEYS.frame, lambda s: got_frame.set())
        assert got_frame.wait(hang_timeout_s(30)), "edge produced no frame"
        goals: list[tuple[float, NBVGoal]] = []
        alive_at: list[float] = []
        sub_g = client.declare_subscriber(
            KEYS.goal,
            lambda s: goals.append((time.monotonic(), codec.decode(s.payload.to_bytes(), NBVGoal))),
        )
        tok = client.liveliness().declare_subscriber(
            KEYS.alive("planner"), lambda s: alive_at.append(time.monotonic())
        )
        planner = subprocess.Popen(
            [os.path.join(bin_dir, "plantnbv-planner"), "run", "--connect", ep],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        assert _wait(lambda: goals, timeout=hang_timeout_s(30)), "no goal from the planner process"
        assert alive_at, "planner never declared its liveliness token"
        latency = goals[0][0] - alive_at[0]
        # 1 s on an idle machine; a loaded one stretches every process's time
        load = load_factor()
        assert latency < 1.0 * load, f"first goal {latency:.2f} s after start (load x{load:.1f})"
        assert goals[0][1].reason.startswith("occlusion")
        del sub_f, sub_g, tok
    finally:
        client.close()
        for p in (planner, edge):
            if p is not None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
