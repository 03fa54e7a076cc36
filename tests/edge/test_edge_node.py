"""The edge node as a separate process on loopback Zenoh (explicit endpoints, no scouting)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from helpers.collector import Collector
from helpers.edge_process import edge_run_command
from helpers.timing import generous_timeout_s
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, Frame, Status
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

pytestmark = pytest.mark.slow
KEYS = Keys("default")


@contextlib.contextmanager
def edge_process(*args: str):
    port = free_tcp_port()
    cmd = edge_run_command(port, *args)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=generous_timeout_s(1))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def edge_collector(port: int) -> Collector:
    """Frames and the edge's statuses from the edge process listening on ``port``."""
    return Collector(
        open_session(SessionConfig.loopback(port)),
        frames=(KEYS.frame, Frame),
        status=(KEYS.status("edge"), Status),
    )


def close(col: Collector) -> None:
    col.close()
    col.session.close()


def camera_rate_hz(col: Collector, n_frames: int, timeout_s: float) -> tuple[float, list[Frame]]:
    """The camera's rate over the next ``n_frames`` frames, from their capture stamps.

    Delivery jitter on a loaded machine (frames arriving in bunches) is not the camera's rate.
    """
    start = col.count("frames")
    col.wait_count("frames", start + n_frames, timeout_s)
    window = col["frames"][start:]
    span_s = (window[-1].stamp_ns - window[0].stamp_ns) / 1e9
    return (len(window) - 1) / span_s, window


def test_sim_frames_at_the_configured_rate_and_the_arm_pose():
    pytest.importorskip("plantnbv.edge.sim", reason="the simulator extra is not installed")
    rate = 5.0  # what the simulator sustains on this 2-core machine under load (docs/edge.md)
    with edge_process("--camera", "sim", "--scene", "occlusion", "--rate", str(rate)) as (p, port):
        col = edge_collector(port)
        try:
            col.wait_count("frames", 3, timeout_s=generous_timeout_s(10))
            measured, frames = camera_rate_hz(col, 10, timeout_s=generous_timeout_s(2))
            # never faster than configured; slower only as far as a loaded machine explains
            assert 0.2 * rate <= measured <= 1.05 * rate, measured
            assert not col.errors
            f0 = frames[-1]
            assert f0.depth_m.shape == (200, 200) and f0.flags.dtype == np.uint8
            assert f0.arm_settled and f0.arm_state_seq == -1  # no arm yet: start pose
            assert np.any(f0.flags & 2)  # jump edges present
            start_pose = f0.T_world_camera

            # an arm state with another camera pose: frames follow it
            T2 = start_pose.copy()
            T2[:3, 3] += [0.02, -0.01, 0.015]
            pub = col.session.declare_publisher(KEYS.arm_state)
            stop = threading.Event()
            status = {"s": "reached", "dq": 0.0}

            def publish_states() -> None:
                seq = 0
                while not stop.is_set():
                    msg = ArmState(
                        seq=seq,
                        stamp_ns=time.time_ns(),
                        q_rad=np.zeros(7),
                        dq_rad_s=np.full(7, status["dq"]),
                        T_world_camera=T2,
                        status=status["s"],
                    )
                    pub.put(codec.encode(msg))
                    seq += 1
                    time.sleep(0.01)

            th = threading.Thread(target=publish_states, daemon=True)
            th.start()
            try:

                def moved_frame() -> Frame | None:
                    return next((f for f in col["frames"] if f.arm_state_seq >= 0), None)

                assert col.wait(lambda: moved_frame() is not None, generous_timeout_s(2)), (
                    "no frame took the arm's pose"
                )
                moved = moved_frame()
                assert np.allclose(moved.T_world_camera, T2, atol=1e-9)
                assert not np.allclose(moved.T_world_camera, start_pose)
                # the rendered content changed with the pose too
                assert np.nanmean(np.abs(moved.depth_m - f0.depth_m)) > 1e-3
                # the arm starts moving: frames rendered after that are no longer settled
                status.update(s="moving", dq=0.3)
                t_moving_ns = time.time_ns()
                assert col.wait(
                    lambda: any(
                        f.stamp_ns > t_moving_ns + 200_000_000 and not f.arm_settled
                        for f in col["frames"]
                    ),
                    generous_timeout_s(2),
                ), "frames stayed settled while the arm moved"
                # one state stamped an hour ahead must not freeze the pose (clock-skew check)
                n_states = col.last("status").counters["arm_states"]
                future = ArmState(
                    seq=10**6,
                    stamp_ns=time.time_ns() + 3600 * 10**9,
                    q_rad=np.zeros(7),
                    dq_rad_s=np.zeros(7),
                    T_world_camera=start_pose,
                    status="reached",
                )
                pub.put(codec.encode(future))
                assert col.wait(
                    lambda: (
                        col.last("status").counters.get("arm_states_future", 0) >= 1
                        and col.last("status").counters["arm_states"] > n_states + 20
                    ),
                    generous_timeout_s(3),
                ), col.last("status").counters
            finally:
                stop.set()
                th.join(timeout=2)
            st = col.last("status")
            assert st is not None and st.node == "edge"
            for key in ("fps", "frames", "dropped", "filter_ms", "bad_input"):
                assert key in st.counters, st.counters
        finally:
            close(col)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=generous_timeout_s(1)) == 0


def _frame(seq: int, K=None) -> Frame:
    rng = np.random.default_rng(seq)
    depth = np.full((200, 200), 0.3, np.float32)
    depth[:, 100:] = 0.5
    depth[:, 100] = 0.35
    depth += rng.normal(0, 0.0005, depth.shape).astype(np.float32)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.4]
    return Frame(
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        camera_id="rec",
        width=200,
        height=200,
        K=np.array([[273.14, 0, 107.87], [0, 273.49, 98.38], [0, 0, 1.0]]) if K is None else K,
        distortion=np.zeros(5),
        depth_m=depth,
        amplitude=np.full((200, 200), 500.0, np.float32),
        flags=np.ones((200, 200), np.uint8),
        T_world_camera=T,
        arm_settled=True,
    )


def test_replay_at_the_recorded_30_fps_with_bad_frames_counted(tmp_path):
    from plantnbv.edge.camera_replay import write_frames_mcap

    frames = [_frame(i) for i in range(240)]
    frames[10] = _frame(10, K=np.zeros((3, 3)))  # singular K: a bad frame, not a dead node
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, frames, rate_hz=30.0)
    with edge_process("--camera", "replay", "--file", str(path)) as (p, port):
        col = edge_collector(port)
        try:
            col.wait_count("frames", 15, timeout_s=generous_timeout_s(1))
            # restamped on publication: the replay's pace, never faster than recorded
            measured, window = camera_rate_hz(col, 30, timeout_s=generous_timeout_s(1))
            assert 3.0 <= measured <= 31.5, measured  # paced, and no faster than recorded
            assert not col.errors
            f = window[-1]
            assert np.allclose(f.T_world_camera[:3, 3], [0, 0, 0.4])  # the recorded pose
            assert ((f.flags & 2) > 0)[:, 100].mean() > 0.9  # re-filtered: the step's curtain
            assert col.wait(
                lambda: (
                    col.last("status") is not None
                    and col.last("status").counters.get("bad_input") == 1.0
                ),
                generous_timeout_s(2),
            ), col.last("status")
        finally:
            close(col)


def test_replay_fast_runs_ahead_and_exits_at_the_end(tmp_path):
    from plantnbv.edge.camera_replay import write_frames_mcap

    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [_frame(i) for i in range(60)], rate_hz=2.0)  # 30 s at real speed
    with edge_process("--camera", "replay", "--file", str(path), "--fast") as (p, _port):
        assert p.wait(timeout=generous_timeout_s(2)) == 0  # the recording ends: a clean stop


def test_missing_file_is_a_clear_error():
    with edge_process("--camera", "replay", "--file", "/nonexistent.mcap") as (p, _port):
        assert p.wait(timeout=generous_timeout_s(1)) == 2
        err = p.stderr.read()
        assert "does not exist" in err and "Traceback" not in err
