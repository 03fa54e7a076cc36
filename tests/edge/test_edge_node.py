"""The edge node as a separate process on loopback Zenoh (explicit endpoints, no scouting)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, Frame, Status
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

pytestmark = pytest.mark.slow
KEYS = Keys("default")


@contextlib.contextmanager
def edge_process(*args: str):
    port = free_tcp_port()
    cmd = [
        sys.executable,
        "-m",
        "plantnbv.edge.cli",
        "run",
        *args,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--log-level",
        "warning",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class Collector:
    """Subscriber that decodes frames and statuses, with receive times."""

    def __init__(self, port: int) -> None:
        self.session = open_session(SessionConfig.loopback(port))
        self.frames: list[tuple[float, Frame]] = []
        self.status: list[Status] = []
        self.errors: list[Exception] = []
        self.lock = threading.Lock()
        self._subs = [
            self.session.declare_subscriber(KEYS.frame, self._on_frame),
            self.session.declare_subscriber(KEYS.status("edge"), self._on_status),
        ]

    def _on_frame(self, sample) -> None:
        t = time.monotonic()
        try:
            msg = codec.decode(sample.payload.to_bytes(), Frame)
        except Exception as exc:  # counted, asserted empty by the tests
            self.errors.append(exc)
            return
        with self.lock:
            self.frames.append((t, msg))

    def _on_status(self, sample) -> None:
        with self.lock:
            self.status.append(codec.decode(sample.payload.to_bytes(), Status))

    def wait_frames(self, n: int, timeout_s: float) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self.lock:
                if len(self.frames) >= n:
                    return
            time.sleep(0.02)
        raise AssertionError(f"only {len(self.frames)} frames within {timeout_s} s")

    def rate_over(self, seconds: float) -> tuple[float, list[Frame]]:
        with self.lock:
            start = len(self.frames)
        time.sleep(seconds)
        with self.lock:
            window = self.frames[start:]
        assert len(window) >= 2
        # the rate of the camera, from the frames' capture stamps: delivery jitter on a loaded
        # machine (frames arriving in bunches) is not the camera's rate
        span_s = (window[-1][1].stamp_ns - window[0][1].stamp_ns) / 1e9
        return (len(window) - 1) / span_s, [f for _, f in window]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def test_sim_frames_at_the_configured_rate_and_the_arm_pose():
    pytest.importorskip("plantnbv.edge.sim", reason="the simulator extra is not installed")
    rate = 5.0  # what the simulator sustains on this 2-core machine under load (docs/edge.md)
    with edge_process("--camera", "sim", "--scene", "occlusion", "--rate", str(rate)) as (p, port):
        col = Collector(port)
        try:
            col.wait_frames(3, timeout_s=60)
            measured, frames = col.rate_over(3.0)
            assert abs(measured - rate) <= 0.1 * rate, measured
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
                deadline = time.monotonic() + 20
                moved = None
                while time.monotonic() < deadline and moved is None:
                    with col.lock:
                        for _, f in col.frames:
                            if f.arm_state_seq >= 0:
                                moved = f
                    time.sleep(0.05)
                assert moved is not None, "no frame took the arm's pose"
                assert np.allclose(moved.T_world_camera, T2, atol=1e-9)
                assert not np.allclose(moved.T_world_camera, start_pose)
                # the rendered content changed with the pose too
                assert np.nanmean(np.abs(moved.depth_m - f0.depth_m)) > 1e-3
                # the arm starts moving: frames are no longer settled
                status.update(s="moving", dq=0.3)
                time.sleep(1.0)
                with col.lock:
                    last = col.frames[-1][1]
                assert not last.arm_settled
            finally:
                stop.set()
                th.join(timeout=2)
            with col.lock:
                st = col.status[-1] if col.status else None
            assert st is not None and st.node == "edge"
            for key in ("fps", "frames", "dropped", "filter_ms", "bad_input"):
                assert key in st.counters, st.counters
        finally:
            col.close()
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 0
        assert time.monotonic() - t0 < 5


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
        col = Collector(port)
        try:
            col.wait_frames(15, timeout_s=30)
            measured, window = col.rate_over(3.0)
            assert abs(measured - 30.0) <= 3.0, measured
            assert not col.errors
            f = window[-1]
            assert np.allclose(f.T_world_camera[:3, 3], [0, 0, 0.4])  # the recorded pose
            assert ((f.flags & 2) > 0)[:, 100].mean() > 0.9  # re-filtered: the step's curtain
            time.sleep(1.2)
            with col.lock:
                st = col.status[-1]
            assert st.counters["bad_input"] == 1.0, st.counters
        finally:
            col.close()


def test_replay_fast_runs_ahead_and_exits_at_the_end(tmp_path):
    from plantnbv.edge.camera_replay import write_frames_mcap

    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [_frame(i) for i in range(60)], rate_hz=2.0)  # 30 s at real speed
    with edge_process("--camera", "replay", "--file", str(path), "--fast") as (p, _port):
        assert p.wait(timeout=30) == 0  # the recording ends: the node stops cleanly


def test_missing_file_is_a_clear_error():
    with edge_process("--camera", "replay", "--file", "/nonexistent.mcap") as (p, _port):
        assert p.wait(timeout=30) == 2
        err = p.stderr.read()
        assert "does not exist" in err and "Traceback" not in err
