"""Camera sources: the interface, the factory, MCAP replay, the Royale adapter without its SDK."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from helpers.camcube import CAMCUBE_K as K
from plantnbv.common import codec
from plantnbv.common.messages import Frame, PixelFlag
from plantnbv.edge.camera import CAMERAS, TofCamera, build_camera, camera_class, make_camera
from plantnbv.edge.camera_replay import ReplayCamera, write_frames_mcap
from plantnbv.edge.config import build_edge_config
from plantnbv.edge.errors import (
    CameraError,
    CameraTimeoutError,
    EdgeError,
    EndOfStreamError,
    MissingDependencyError,
)


def make_frame(seq: int, h: int = 20, w: int = 30) -> Frame:
    rng = np.random.default_rng(seq)
    T = np.eye(4)
    T[:3, 3] = [0.1 * seq, 0.0, 0.5]
    flags = np.ones((h, w), np.uint8)
    flags[0, 0] |= PixelFlag.SATURATED
    return Frame(
        seq=seq,
        stamp_ns=1_000_000_000 + seq,
        camera_id="rec",
        width=w,
        height=h,
        K=K,
        distortion=np.zeros(5),
        depth_m=rng.uniform(0.2, 0.4, (h, w)).astype(np.float32),
        amplitude=rng.uniform(100, 200, (h, w)).astype(np.float32),
        flags=flags,
        T_world_camera=T,
        arm_settled=seq % 2 == 0,
    )


def test_registry_knows_sources_and_rejects_unknown():
    assert set(CAMERAS.kinds()) >= {"sim", "replay", "royale"}
    assert camera_class("replay") is ReplayCamera and ReplayCamera.kind == "replay"
    with pytest.raises(CameraError, match="unknown camera"):
        make_camera("kinect")


def test_a_source_is_built_from_the_edge_config_by_its_kind(tmp_path):
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(0), make_frame(1)])
    cfg = build_edge_config(camera="replay", file=str(path), fast=True, restamp=False)
    cam = build_camera(cfg)
    assert isinstance(cam, ReplayCamera) and cam.fast and not cam.restamp
    with cam:
        assert cam.read().stamp_ns == make_frame(0).stamp_ns  # the recorded stamp
        assert cam.counters() == {"bad_recorded_frames": 0}
        assert cam.plant_box_world() is None  # a recording knows no plant box
    restamped = build_camera(build_edge_config(camera="replay", file=str(path), fast=True))
    with restamped:
        assert restamped.read().stamp_ns > make_frame(0).stamp_ns + 10**18 // 2  # now


def test_a_new_source_registers_and_is_chosen_by_name():
    @CAMERAS.register("test-constant")
    class Constant(TofCamera):
        def __init__(self, rate_hz: float = 1.0, camera_id: str = "c") -> None:
            super().__init__()
            self._rate = rate_hz

        @property
        def rate_hz(self) -> float:
            return self._rate

        def _connect(self) -> None:
            pass

        def _read(self, timeout_s: float):
            raise CameraTimeoutError("none")

    try:
        cam = camera_class("test-constant").from_config(
            type("Cfg", (), {"rate_hz": 7.0, "camera_id": None})()
        )
        assert isinstance(cam, Constant) and cam.rate_hz == 7.0 and cam.kind == "test-constant"
    finally:
        CAMERAS._classes.pop("test-constant")


def test_replay_reads_frames_in_order_with_recorded_content(tmp_path):
    path = tmp_path / "rec.mcap"
    frames = [make_frame(i) for i in range(5)]
    assert write_frames_mcap(path, frames, rate_hz=100.0) == 5
    cam = make_camera("replay", file=path, fast=True)
    assert isinstance(cam, TofCamera)
    with cam:
        got = [cam.read() for _ in range(5)]
        with pytest.raises(EndOfStreamError):
            cam.read()
    for f, g in zip(frames, got, strict=True):
        assert g.source_seq == f.seq
        assert np.array_equal(g.depth_m, f.depth_m)
        assert np.array_equal(g.amplitude, f.amplitude)
        assert np.array_equal(g.T_world_camera, f.T_world_camera)
        assert g.arm_settled == f.arm_settled
        assert g.saturated[0, 0] and not g.saturated[0, 1]
    assert not cam.connected


def test_replay_keeps_recorded_timing_unless_fast(tmp_path, fake_time):
    from plantnbv.edge import camera_replay

    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(i) for i in range(6)], rate_hz=20.0)
    clock = fake_time(camera_replay)
    cam = ReplayCamera(path)
    with cam:
        assert cam.rate_hz == pytest.approx(20.0, rel=1e-6)
        t0 = clock.monotonic()
        due = []
        for i in range(6):
            cam.read()
            due.append(clock.monotonic() - t0)
            clock.work(0.01 if i != 2 else 0.08)  # frame 3 is handled late: no catch-up sleep
    # each frame is delivered at its recorded time (50 ms apart), or at once when already late
    assert due == pytest.approx([0.0, 0.05, 0.10, 0.18, 0.20, 0.25], abs=1e-6)
    fast = ReplayCamera(path, fast=True)
    with fast:
        n_sleeps = len(clock.sleeps)
        got = [fast.read().source_seq for _ in range(6)]
        assert got == list(range(6)) and len(clock.sleeps) == n_sleeps  # never waits
        assert fast.rate_hz == 0.0
    half = ReplayCamera(path, rate_scale=2.0)
    with half:
        t0 = clock.monotonic()
        for _ in range(6):
            half.read()
        assert clock.monotonic() - t0 == pytest.approx(0.125, abs=1e-6)  # twice as fast


def test_replay_timeout_keeps_the_pending_frame(tmp_path):
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(i) for i in range(2)], rate_hz=2.0)  # 0.5 s apart
    with ReplayCamera(path) as cam:
        assert cam.read(0.1).source_seq == 0
        with pytest.raises(CameraTimeoutError):
            cam.read(0.05)
        assert cam.read(1.0).source_seq == 1


def test_replay_loops(tmp_path):
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(i) for i in range(3)])
    with ReplayCamera(path, fast=True, loop=True) as cam:
        seqs = [cam.read().source_seq for _ in range(7)]
    assert seqs == [0, 1, 2, 0, 1, 2, 0]


def write_raw_mcap(path, messages) -> None:
    """An MCAP file of (topic, payload) messages, one channel a topic, stamped 1, 2, ..."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        s = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        channels: dict[str, int] = {}
        for i, (topic, payload) in enumerate(messages, start=1):
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "msgpack", s)
            w.add_message(channels[topic], i, payload, i)
        w.finish()


def test_replay_skips_bad_messages_and_foreign_channels(tmp_path):
    path = tmp_path / "mixed.mcap"
    good, other = "plantnbv/c1/camera/frame", "plantnbv/c1/arm/state"
    write_raw_mcap(
        path,
        [
            (good, codec.encode(make_frame(0))),
            (other, b"not a frame"),
            (good, b"\x81\xa6schema\xa3bad"),  # garbage on a frame channel
            (good, codec.encode(make_frame(1))[:-50]),  # truncated
            (good, codec.encode(make_frame(2))),
        ],
    )
    with ReplayCamera(path, fast=True) as cam:
        assert cam.read().source_seq == 0
        assert cam.read().source_seq == 2
        assert cam.bad_messages == 2
        with pytest.raises(EndOfStreamError):
            cam.read()


def test_replay_of_a_file_cut_short(tmp_path):
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(i) for i in range(20)], chunk_size=1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    n = 0
    with ReplayCamera(cut, fast=True) as cam:
        try:
            while True:
                cam.read()
                n += 1
        except EndOfStreamError:
            pass
    assert 5 <= n < 20  # what was complete before the cut, then a clean end


@pytest.mark.parametrize("content", [b"", b"definitely not mcap" * 10])
def test_replay_bad_files(tmp_path, content):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(CameraError):
        ReplayCamera(path).connect()
    with pytest.raises(CameraError, match="does not exist"):
        ReplayCamera(tmp_path / "missing.mcap").connect()


def test_replay_file_without_frames(tmp_path):
    path = tmp_path / "noframes.mcap"
    write_raw_mcap(path, [("plantnbv/c1/arm/state", b"x")])
    with pytest.raises(CameraError, match="no frame channel"):
        ReplayCamera(path).connect()


def test_read_before_connect_is_an_error(tmp_path):
    path = tmp_path / "rec.mcap"
    write_frames_mcap(path, [make_frame(0)])
    with pytest.raises(CameraError, match="before connect"):
        ReplayCamera(path).read()


def test_royale_without_sdk_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "roypy", None)  # make "import roypy" fail
    cam = make_camera("royale")
    with pytest.raises(MissingDependencyError, match="Royale SDK") as info:
        cam.connect()
    assert isinstance(info.value, EdgeError)
    assert not cam.connected


def test_royale_conversions():
    from plantnbv.edge.drivers.royale import lens_to_intrinsics, points_to_frame

    K1, d1 = lens_to_intrinsics(
        {
            "fx": 212.7,
            "fy": 212.8,
            "cx": 106.0,
            "cy": 87.6,
            "k1": 0.36,
            "k2": -4.4,
            "k3": 7.9,
            "p1": 1e-3,
            "p2": 2e-3,
        }
    )
    assert K1[0, 0] == 212.7 and K1[1, 2] == 87.6
    assert np.allclose(d1, [0.36, -4.4, 1e-3, 2e-3, 7.9])
    K2, d2 = lens_to_intrinsics(
        {
            "principalPoint": (106.0, 87.6),
            "focalLength": (212.7, 212.8),
            "distortionRadial": (0.36, -4.4, 7.9),
            "distortionTangential": (1e-3, 2e-3),
        }
    )
    assert np.allclose(K1, K2) and np.allclose(d1, d2)
    pts = np.zeros((3, 4, 6), np.float32)
    pts[..., 2] = 0.5
    pts[..., 4] = 7.0
    pts[..., 5] = 1.0
    pts[0, 0, 5] = 0.0  # no confidence
    pts[1, 1, 2] = 0.0  # no depth
    z, a = points_to_frame(pts)
    assert np.isnan(z[0, 0]) and np.isnan(z[1, 1]) and z[2, 3] == pytest.approx(0.5)
    assert np.all(a == 7.0)
    with pytest.raises(CameraError):
        points_to_frame(np.zeros((3, 4)))


def test_sim_camera_without_the_extra_names_the_extra(monkeypatch):
    from plantnbv.edge import camera_sim

    monkeypatch.setitem(sys.modules, "plantnbv.edge.sim", None)
    with pytest.raises(MissingDependencyError, match=r"plantnbv-edge\[sim\]"):
        camera_sim.SimCamera()


def test_pacer_paces_and_counts_missed_ticks(fake_time):
    from plantnbv.edge import camera_sim
    from plantnbv.edge.camera_sim import Pacer

    clock = fake_time(camera_sim)
    p = Pacer(50.0)
    ticks = []
    for _ in range(6):
        assert p.wait()
        ticks.append(clock.monotonic())
        clock.work(0.005)  # each frame takes 5 ms to render
    assert np.diff(ticks) == pytest.approx([0.02] * 5, abs=1e-9)  # 20 ms apart, work absorbed
    assert p.missed == 0
    clock.work(0.07)  # the consumer stalls: 3.5 periods late
    t_late = clock.monotonic()
    assert p.wait() and clock.monotonic() == t_late  # no sleep: serve the late tick at once
    assert p.missed == 2  # 3 ticks fell due in the stall: one served now, 2 counted, not burst
    assert p.wait() and clock.monotonic() == pytest.approx(t_late + 0.02)  # schedule restarted
    slow = Pacer(1.0)
    t0 = clock.monotonic()
    assert slow.wait() and clock.monotonic() == t0  # the first tick is immediate
    assert slow.wait(timeout_s=0.01) is False  # the next is 1 s away: give up after the timeout
    assert clock.monotonic() == pytest.approx(t0 + 0.01)
    assert slow.wait() and clock.monotonic() == pytest.approx(t0 + 1.0)
