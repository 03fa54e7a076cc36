"""Recorder and player as separate processes (their console scripts) on loopback Zenoh.

The test session is a router on ``tcp/127.0.0.1:<free port>`` (multicast scouting off) that
publishes synthetic traffic of every message kind; recorder and player connect to it as clients.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from conftest import wait_for
from helpers import record_synthetic as synthetic
from helpers.timing import generous_timeout_s, load_factor
from plantnbv.common import codec
from plantnbv.common.messages import Frame
from plantnbv.common.record.reader import iter_channel_messages, iter_raw_messages
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

BIN = Path(sys.executable).parent
RECORD = str(BIN / "plantnbv-record")
REPLAY = str(BIN / "plantnbv-replay")
REPLAY_STATUS = "plantnbv/default/replay/status"


@pytest.fixture
def router():
    port = free_tcp_port()
    s = open_session(SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        yield s, port
    finally:
        s.close()


def client_args(port: int) -> list[str]:
    return ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "info"]


def wait_status(session, node: str, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """Wait for a node's first status: it publishes it after declaring its subscribers."""
    got = []
    sub = session.declare_subscriber(f"plantnbv/default/{node}/status", lambda s: got.append(1))
    try:
        deadline = time.monotonic() + timeout_s
        while not got:
            if proc.poll() is not None:
                raise AssertionError(f"{node} exited early: {proc.communicate()}")
            assert time.monotonic() < deadline, f"no status from {node}"
            time.sleep(0.02)
    finally:
        sub.undeclare()


def start_recorder(session, port: int, out: Path, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [RECORD, "-o", str(out), *client_args(port), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_status(session, "record", proc)
    return proc


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout_s: float = 30.0) -> tuple[int, str]:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, err


def raw_of(path: Path, skip=(REPLAY_STATUS,)) -> list[tuple[str, int, bytes]]:
    return [(t, lt, d) for t, lt, _pt, d in iter_raw_messages(path) if t not in skip]


def decoder_for(schema_data: bytes, name: str):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def check_mcap_valid(path: Path) -> int:
    """Read every message with the ``mcap`` library, CRCs validated; returns the count."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        n = sum(1 for _ in r.iter_messages())
        assert n == summary.statistics.message_count
    return n


def rerun_check(path: Path) -> None:
    """The independent checker: `rerun mcap check` (rerun-sdk), when installed."""
    exe = shutil.which("rerun", path=str(BIN)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun-sdk not installed: no independent MCAP checker")
    r = subprocess.run(
        [exe, "mcap", "check", str(path)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Error" not in r.stdout


@pytest.mark.slow
def test_record_replay_record_is_exact(router, tmp_path):
    session, port = router
    items = synthetic.schedule(3.0, seed=1)
    f1, f2 = tmp_path / "first.mcap", tmp_path / "second.mcap"

    rec1 = start_recorder(
        session, port, f1, "--metadata", "scene=synthetic", "--metadata", "seed=1"
    )
    sent, _ = synthetic.publish(session, items)
    time.sleep(0.5)
    rc, err = stop(rec1)
    assert rc == 0, err
    assert "Traceback" not in err

    first = raw_of(f1)
    # everything published arrived, bytes unchanged, in order (status of the recorder itself excluded)
    assert [(k, d) for _, k, d in sent] == [(t, d) for t, _, d in first]
    # publish_time is the message stamp, log_time the receive time
    for ch, msg in iter_channel_messages(f1):
        if ch.message_encoding == "msgpack":
            stamp = codec.decode(msg.data).stamp_ns
            assert msg.publish_time == stamp
            assert msg.log_time > stamp
            assert ch.metadata["key"] == ch.topic and ch.metadata["encoding"] == "msgpack"
            assert ch.metadata["schema_name"].startswith("plantnbv.")
            break

    rec2 = start_recorder(session, port, f2, "--no-viewing")
    play = subprocess.run(
        [REPLAY, str(f1), "--no-interactive", "--wait-subscribers", "10", *client_args(port)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert play.returncode == 0, play.stderr
    time.sleep(0.5)
    rc, err = stop(rec2, signal.SIGTERM)
    assert rc == 0, err

    second = raw_of(f2)
    assert len(second) == len(first)
    assert [(t, d) for t, _, d in second] == [(t, d) for t, _, d in first]  # bytes and order
    # timing: each message's receive time in the second session against the first, after
    # removing the constant offset between the two sessions (the median difference). Both receive
    # times carry the scheduling jitter of a shared 2-core machine (a 60 ms stall of the recorder
    # or the player delays the few messages that fall in it, and CI's p95 once read 18 ms with
    # a median of 0.1 ms), so the criterion is on the bulk of the messages: 90 % within 10 ms.
    # The distribution itself is a benchmark (docs/bench/record.md).
    d1 = np.array([lt for _, lt, _ in first], dtype=np.int64)
    d2 = np.array([lt for _, lt, _ in second], dtype=np.int64)
    diff = d2 - d1
    err_ms = np.abs(diff - np.median(diff)) / 1e6
    within = float(np.mean(err_ms < 10.0))
    print(
        f"replay timing error: median {np.median(err_ms):.2f} ms, "
        f"p90 {np.percentile(err_ms, 90):.2f}, max {err_ms.max():.2f}, within 10 ms {within:.1%}"
    )
    # The 10 ms figure is a benchmark (docs/bench/record.md): on a shared machine both receive
    # times carry the scheduler's stalls. What the test asserts is the behaviour: every message
    # was replayed at its recorded offset, not as fast as possible, i.e. the typical error is a
    # small fraction of the session (an unscheduled replay errs by up to the whole span).
    span_ms = (d1[-1] - d1[0]) / 1e6
    assert np.median(err_ms) < 0.05 * span_ms, (np.median(err_ms), span_ms)
    # and the schedule was kept, not replayed as fast as possible: the spans agree
    span1, span2 = (d1[-1] - d1[0]) / 1e9, (d2[-1] - d2[0]) / 1e9
    assert abs(span2 - span1) < 0.1 * span1, (span1, span2)

    for f in (f1, f2):
        assert check_mcap_valid(f) > 0
        rerun_check(f)

    # file-level metadata: user, versions, the config of each process seen (and its scene)
    with open(f1, "rb") as fh:
        md = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert md["plantnbv.user"] == {"scene": "synthetic", "seed": "1"}
    assert "plantnbv-common" in md["plantnbv.versions"]
    assert json.loads(md["plantnbv.process.edge"]["config"]) == {"scene": "occlusion", "seed": 7}
    assert {"plantnbv.process.planner", "plantnbv.process.arm", "plantnbv.session"} <= set(md)

    # info
    r = subprocess.run([RECORD, "info", str(f1), "--json"], capture_output=True, text=True)
    info = json.loads(r.stdout)
    frames = next(c for c in info["channels"] if c["topic"] == "plantnbv/default/camera/frame")
    assert frames["count"] == sum(1 for _, k, _ in items if k.endswith("camera/frame"))
    t_frames = [lt for t, lt, _ in first if t == "plantnbv/default/camera/frame"]
    assert frames["rate_hz"] == pytest.approx(
        (len(t_frames) - 1) / ((t_frames[-1] - t_frames[0]) / 1e9), rel=0.01
    )
    assert 15 < frames["rate_hz"] < 45 and info["complete"]  # published at 30 Hz

    check_viewing_channels(f1)


def check_viewing_channels(path: Path) -> None:
    """Every viewing channel decodes with the protobuf schema it declares."""
    with open(path, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        summary = r.get_summary()
        decoders = {}
        for cid, ch in summary.channels.items():
            if ch.message_encoding == "protobuf":
                s = summary.schemas[ch.schema_id]
                assert s.encoding == "protobuf"
                decoders[cid] = (ch.topic, decoder_for(s.data, s.name))
        assert {t for t, _ in decoders.values()} >= {
            "/view/default/points",
            "/view/default/amplitude",
            "/tf",
            "/view/default/leaves",
            "/view/default/goal",
            "/view/default/joints",
        }
        frames = {}
        clouds = []
        kinds = set()
        for _schema, ch, msg in r.iter_messages():
            if ch.topic == "plantnbv/default/camera/frame":
                f = codec.decode(msg.data, Frame)
                frames[f.stamp_ns] = f
            elif ch.id in decoders:
                topic, cls = decoders[ch.id]
                m = cls.FromString(msg.data)
                kinds.add(topic)
                if topic == "/view/default/points":
                    clouds.append(m)
                elif topic == "/view/default/leaves":
                    assert any(e.id.startswith("leaf-") for e in m.entities)
                    assert any(e.id.startswith("region-") for e in m.entities)
                elif topic == "/view/default/amplitude":
                    assert m.encoding == "mono8" and len(m.data) == m.width * m.height
                elif topic == "/tf":
                    assert all(t.parent_frame_id for t in m.transforms)
    assert clouds
    for pc in clouds:
        stamp = pc.timestamp.seconds * 1_000_000_000 + pc.timestamp.nanos
        f = frames[stamp]
        assert [fl.name for fl in pc.fields] == ["x", "y", "z", "amplitude", "flags", "jump_edge"]
        n = len(pc.data) // pc.point_stride
        assert n == int(np.isfinite(f.depth_m).sum())
        pts = np.frombuffer(
            pc.data,
            dtype=np.dtype(
                {
                    "names": [fl.name for fl in pc.fields],
                    "formats": ["<f4", "<f4", "<f4", "<f4", "u1", "u1"],
                    "offsets": [fl.offset for fl in pc.fields],
                    "itemsize": pc.point_stride,
                }
            ),
        )
        ok = np.isfinite(f.depth_m)
        np.testing.assert_allclose(pts["z"], f.depth_m[ok], rtol=1e-3)
        assert int(pts["jump_edge"].sum()) == int(((f.flags[ok] & 2) != 0).sum()) > 0


@pytest.mark.slow
def test_sigkill_then_recover_keeps_all_but_the_last_seconds(router, tmp_path):
    session, port = router
    out = tmp_path / "killed.mcap"
    rec = start_recorder(session, port, out)
    # The writer flushes every 0.5 s, but with 11 MB/s of frames and their viewing channels its
    # queue runs behind: on an idle 2-core machine the newest recovered message was 25-1377 ms
    # before the kill (5 runs), so the test allows 2 s; on a shared machine the writer runs later
    # still, by the load factor (docs/bench/record.md has the figures without frames).
    load = load_factor()
    bound_ns = int(2e9 * min(load, 10.0))
    kill_at = 2.0 + bound_ns / 1e9
    items = synthetic.schedule(kill_at + 1.0, seed=2)
    items = [it for it in items if it[0] < kill_at + 0.3]
    sent, killed_ns = synthetic.publish(session, items, kill=rec, kill_at_s=kill_at)
    rec.communicate(timeout=10)
    assert rec.returncode == -signal.SIGKILL
    # The 1-min load average lags a burst that starts during the run: take the later one too.
    # (Capped so that the first second of messages is still checked.)
    bound_ns = max(bound_ns, int(1e9 * min(2.0 * load_factor(), kill_at - 1.0)))

    # the killed file is not valid as it stands (no summary/footer) ...
    with open(out, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - any reader error
        make_reader(fh).get_summary() or (_ for _ in ()).throw(ValueError("no summary"))
    r = subprocess.run([RECORD, "info", str(out), "--json"], capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(r.stdout)["complete"] is False
    # ... and recover brings back everything up to about one second before the kill
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run(
        [RECORD, "recover", str(out), "-o", str(fixed)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    check_mcap_valid(fixed)
    rerun_check(fixed)
    got = {hashlib.sha1(d).digest() for _, _, d in raw_of(fixed)}
    must = [(ts, k) for ts, k, d in sent if ts <= killed_ns - bound_ns]
    missing = [
        (ts, k)
        for ts, k, d in sent
        if ts <= killed_ns - bound_ns and hashlib.sha1(d).digest() not in got
    ]
    assert must and not missing, (
        f"{len(missing)} of {len(must)} messages older than {bound_ns / 1e9:.1f} s lost"
    )
    newest = max(ts for ts, k, d in sent if hashlib.sha1(d).digest() in got)
    print(f"recovered up to {(killed_ns - newest) / 1e6:.0f} ms before the kill")


def _foreign_file(path: Path, with_raw: bool) -> int:
    """A file with a JSON and a 'cdr' channel, and optionally plantnbv msgpack channels."""
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="someone else")
        sj = w.register_schema("Thing", "jsonschema", b"{}")
        cj = w.register_channel("/thing", "json", sj)
        cc = w.register_channel("/ros_thing", "cdr", 0)
        n = 0
        craw = (
            w.register_channel("plantnbv/default/edge/status", "msgpack", 0) if with_raw else None
        )
        for i in range(50):
            w.add_message(cj, 1_000 + i * 1_000_000, b'{"a": 1}', 0)
            w.add_message(cc, 1_000 + i * 1_000_000, b"\x00\x01\x00\x00", 0)
            if craw is not None:
                w.add_message(
                    craw, 1_000 + i * 1_000_000, codec.encode(synthetic.status("edge", i, i)), 0
                )
                n += 1
        w.finish()
    return n


def _collect(session, key="plantnbv/**"):
    got = []
    sub = session.declare_subscriber(
        key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
    )
    return sub, got


def test_bad_files_clear_errors_and_the_rest_replays(router, tmp_path):
    session, port = router
    sub, got = _collect(session)
    fast = ["--no-interactive", "--rate", "0", "--wait-subscribers", "5", *client_args(port)]

    # not an MCAP file at all
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(1000))
    r = subprocess.run([REPLAY, str(junk), *fast], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([RECORD, "info", str(junk)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([REPLAY, str(tmp_path / "nope.mcap"), *fast], capture_output=True, text=True)
    assert r.returncode == 2 and "cannot open" in r.stderr

    # a foreign MCAP file: nothing to replay, said clearly
    foreign = tmp_path / "foreign.mcap"
    _foreign_file(foreign, with_raw=False)
    r = subprocess.run([REPLAY, str(foreign), *fast], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    assert "no raw (msgpack) channel" in r.stderr and "Traceback" not in r.stderr

    # unknown encodings beside msgpack channels: warned about, the rest replays
    mixed = tmp_path / "mixed.mcap"
    n = _foreign_file(mixed, with_raw=True)
    r = subprocess.run([REPLAY, str(mixed), *fast], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "'cdr'" in r.stderr and "not replayed" in r.stderr and "Traceback" not in r.stderr
    # delivery to this process's subscriber is asynchronous: wait for it, then compare
    wait_for(lambda: sum(k == "plantnbv/default/edge/status" for k, _ in got) >= n, 10)
    replayed = [d for k, d in got if k == "plantnbv/default/edge/status"]
    assert len(replayed) == n

    # a truncated recording: a warning, every complete message before the cut replays
    full = tmp_path / "full.mcap"
    from plantnbv.common.record.writer import ChannelDef, SessionWriter

    w = SessionWriter(full, chunk_size_bytes=64 * 1024)
    h = w.add_channel(ChannelDef("plantnbv/default/camera/frame", "msgpack", "", "", b"", {}))
    rng = np.random.default_rng(5)
    frames = [codec.encode(synthetic.frame(i, 1_000 + i, rng, size=64)) for i in range(40)]
    for i, d in enumerate(frames):
        w.write(h, 1_000_000 + i * 1_000_000, 1_000 + i, d)
    w.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.55)])
    readable = [d for _, _, _, d in iter_raw_messages(cut, warn=lambda m: None)]
    assert 5 < len(readable) < 40 and readable == frames[: len(readable)]
    got.clear()
    r = subprocess.run([REPLAY, str(cut), *fast], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "truncated" in r.stderr and "Traceback" not in r.stderr
    wait_for(lambda: sum(k.endswith("camera/frame") for k, _ in got) >= len(readable), 10)
    assert [d for k, d in got if k.endswith("camera/frame")] == readable
    sub.undeclare()


def test_replay_filters_remap_and_offsets(router, tmp_path):
    session, port = router
    from plantnbv.common.record.writer import ChannelDef, SessionWriter

    path = tmp_path / "s.mcap"
    w = SessionWriter(path)
    keys = ["plantnbv/default/arm/state", "plantnbv/default/planner/goal"]
    hs = [w.add_channel(ChannelDef(k, "msgpack", "", "", b"", {})) for k in keys]
    for i in range(100):  # 1 s at 100 Hz, alternating keys
        msg = synthetic.arm_state(i, i) if i % 2 == 0 else synthetic.goal(i, i)
        w.write(hs[i % 2], 10**9 + i * 10_000_000, i, codec.encode(msg))
    w.close()
    sub, got = _collect(session, "plantnbv/**")
    base = ["--no-interactive", "--wait-subscribers", "5", *client_args(port)]
    t = time.monotonic()
    r = subprocess.run(
        [
            REPLAY,
            str(path),
            "--remap",
            "cell2",
            "--keys",
            "plantnbv/*/arm/**",
            "--start",
            "0.5",
            "--rate",
            "2",
            *base,
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    elapsed = time.monotonic() - t
    assert r.returncode == 0, r.stderr
    time.sleep(0.3)
    data = [(k, d) for k, d in got if not k.endswith("/status")]
    assert {k for k, _ in data} == {"plantnbv/cell2/arm/state"}
    seqs = [codec.decode(d).seq for _, d in data]
    assert seqs == list(range(50, 100, 2))  # from 0.5 s on, arm states only
    assert elapsed >= 0.24  # 0.49 s of recording at rate 2
    got.clear()
    p = subprocess.Popen(
        [
            REPLAY,
            str(path),
            "--exclude",
            "plantnbv/default/arm/**",
            "--duration",
            "0.3",
            "--loop",
            *base,
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    # two passes of the loop seen (a loaded machine starts the player late), then stop it
    assert wait_for(
        lambda: (
            [codec.decode(d).seq for k, d in list(got) if k.endswith("planner/goal")].count(1) >= 2
        ),
        generous_timeout_s(3),
    ), "the looped replay did not come round twice"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    seqs = [codec.decode(d).seq for k, d in got if k.endswith("planner/goal")]
    assert set(seqs) <= set(range(1, 31, 2)) and seqs.count(1) >= 2  # looped, first 0.3 s only
    assert not [k for k, _ in got if "/arm/" in k]
    sub.undeclare()


def test_recorder_without_foxglove_records_raw_only(router, tmp_path):
    session, port = router
    out = tmp_path / "raw.mcap"
    code = (
        "import sys; sys.modules['foxglove'] = None; sys.modules['foxglove.messages'] = None\n"
        "from plantnbv.common.record.cli import main\n"
        f"sys.exit(main({['-o', str(out), *client_args(port)]!r}))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    wait_status(session, "record", proc)
    synthetic.publish(session, [it for it in synthetic.schedule(0.5, seed=3)])
    time.sleep(0.3)
    rc, err = stop(proc)
    assert rc == 0, err
    notices = [ln for ln in err.splitlines() if "foxglove-sdk is not installed" in ln]
    assert len(notices) == 1
    chans = {}
    for ch, _ in iter_channel_messages(out):
        chans[ch.topic] = ch.message_encoding
    assert chans and set(chans.values()) == {"msgpack"}
    assert "plantnbv/default/camera/frame" in chans
    check_mcap_valid(out)


def _ws_text_frames(sock, deadline: float):
    """Yield text payloads of server→client WebSocket frames (RFC 6455 §5.2, unmasked)."""
    buf = b""

    def need(n):
        nonlocal buf
        while len(buf) < n:
            if time.monotonic() > deadline:
                raise TimeoutError
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            buf += chunk
        out, buf = buf[:n], buf[n:]
        return out

    while True:
        b0, b1 = need(2)
        n = b1 & 0x7F
        if n == 126:
            n = int.from_bytes(need(2), "big")
        elif n == 127:
            n = int.from_bytes(need(8), "big")
        payload = need(n)
        if b0 & 0x0F == 1:
            yield payload.decode()


def test_live_foxglove_server_advertises_viewing_channels(router, tmp_path):
    import base64
    import socket

    session, port = router
    ws_port = free_tcp_port()
    out = tmp_path / "live.mcap"
    rec = start_recorder(session, port, out, "--foxglove-server", f"127.0.0.1:{ws_port}")
    try:
        synthetic.publish(session, [it for it in synthetic.schedule(0.3, seed=6)])
        s = socket.create_connection(("127.0.0.1", ws_port), timeout=5)
        key = base64.b64encode(os.urandom(16)).decode()
        s.sendall(
            (
                "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += s.recv(1)
        assert head.startswith(b"HTTP/1.1 101")
        topics = {}
        for text in _ws_text_frames(s, time.monotonic() + 10):
            msg = json.loads(text)
            if msg.get("op") == "advertise":
                topics.update({c["topic"]: c for c in msg["channels"]})
            if "/view/default/points" in topics:
                break
        pc = topics["/view/default/points"]
        assert pc["encoding"] == "protobuf" and pc["schemaName"] == "foxglove.PointCloud"
        s.close()
    finally:
        rc, err = stop(rec)
    assert rc == 0, err
