"""Benchmarks of record/replay (docs/recording.md) → docs/bench/record.md.

Measured side by side in one run, all on loopback Zenoh (a router in this process publishing
synthetic traffic: 200×200 frames at 30 fps, ArmState / JointState / JointCommand at 100 Hz each,
segmentation at 2 Hz, goals, trajectories, status at 1 Hz per node):

* recorder sustained rate, CPU share of one core and file size per minute: raw channels only,
  with the viewing channels, and a baseline subscriber that only appends payloads to a file;
* replay unthrottled throughput (frames/s received by a subscriber), against reading the file
  without publishing (our tolerant scanner and the ``mcap`` library's reader);
* replay timing error (record → replay → record, each message against its original);
* what a SIGKILL loses, with the periodic flush and without it (low-rate traffic).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OUT = ROOT / "docs" / "bench" / "record.md"

sys.path.insert(0, str(ROOT / "tests"))
from helpers import record_synthetic as synthetic  # noqa: E402
from helpers.bench_doc import write_bench_doc  # noqa: E402
from plantnbv.common.record.reader import iter_raw_messages  # noqa: E402
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session  # noqa: E402

BASELINE = r"""
import sys, time, signal, zenoh, threading
from plantnbv.common.session import SessionConfig, open_session
port, out = int(sys.argv[1]), sys.argv[2]
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *a: stop.set())
s = open_session(SessionConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
f = open(out, "wb")
def cb(sample):
    if str(sample.key_expr) == "plantnbv/default/record/status":
        return
    d = sample.payload.to_bytes()
    f.write(len(d).to_bytes(4, "little")); f.write(d)
sub = s.declare_subscriber("plantnbv/**", cb)
st = s.declare_publisher("plantnbv/default/record/status")
while not stop.is_set():
    st.put(b"x"); stop.wait(0.2)
sub.undeclare(); f.close(); s.close()
"""


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        parts = fh.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def client(port: int) -> list[str]:
    return ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "warning"]


def wait_status(session, proc, node="record", timeout=30.0) -> None:
    got = []
    sub = session.declare_subscriber(f"plantnbv/default/{node}/status", lambda s: got.append(1))
    t = time.monotonic()
    while not got:
        if proc.poll() is not None:
            raise RuntimeError(proc.communicate())
        if time.monotonic() - t > timeout:
            raise RuntimeError("no status")
        time.sleep(0.02)
    sub.undeclare()


def bench_recorder(session, port, tmp: Path, items, duration_s: float) -> list[dict]:
    rows = []
    n_sent = len(items)
    for name, cmd in [
        ("baseline: subscriber appending payloads to a file", None),
        ("plantnbv-record --no-viewing (raw channels)", ["--no-viewing"]),
        ("plantnbv-record (raw + viewing channels)", []),
        ("plantnbv-record --view-max-rate 5", ["--view-max-rate", "5"]),
    ]:
        out = tmp / f"rec_{len(rows)}.mcap"
        if cmd is None:
            proc = subprocess.Popen([sys.executable, "-c", BASELINE, str(port), str(out)])
        else:
            proc = subprocess.Popen(
                [str(BIN / "plantnbv-record"), "-o", str(out), *client(port), *cmd]
            )
        wait_status(session, proc)
        c0, w0 = cpu_s(proc.pid), time.monotonic()
        synthetic.publish(session, items)
        time.sleep(0.3)
        c1, w1 = cpu_s(proc.pid), time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        size = out.stat().st_size
        if cmd is None:
            got = 0
            with open(out, "rb") as fh:
                while True:
                    h = fh.read(4)
                    if not h:
                        break
                    fh.seek(int.from_bytes(h, "little"), 1)
                    got += 1
        else:
            got = sum(1 for t, *_ in iter_raw_messages(out) if not t.endswith("record/status"))
        rows.append(
            {
                "name": name,
                "sent": n_sent,
                "recorded": got,
                "rate": got / duration_s,
                "cpu": (c1 - c0) / (w1 - w0),
                "mb_min": size / 1e6 * 60.0 / duration_s,
            }
        )
        print(rows[-1], flush=True)
    return rows


def bench_replay(session, port, tmp: Path) -> list[dict]:
    path = tmp / "frames.mcap"
    from plantnbv.common import codec
    from plantnbv.common.record.writer import ChannelDef, SessionWriter

    rng = np.random.default_rng(0)
    proto = synthetic.frame(0, 0, rng)
    n = 600
    w = SessionWriter(path)
    h = w.add_channel(ChannelDef("plantnbv/default/camera/frame", "msgpack", "", "", b"", {}))
    for i in range(n):
        d = codec.encode(synthetic._restamp(proto, i, 10**18 + i * 33_333_333))
        w.write(h, 10**18 + i * 33_333_333, 10**18 + i * 33_333_333, d)
    w.close()
    rows = []
    from mcap.reader import make_reader

    def scanner() -> int:
        return sum(1 for _ in iter_raw_messages(path))

    def library() -> int:
        with open(path, "rb") as fh:
            return sum(1 for _ in make_reader(fh).iter_messages())

    for name, fn in [
        ("read only: tolerant scanner (iter_messages)", scanner),
        ("read only: mcap library reader", library),
    ]:
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            k = fn()
            best = min(best, time.perf_counter() - t)
        rows.append({"name": name + ", best of 3", "fps": k / best})
    got = []
    first_last = []

    def cb(s):
        now = time.monotonic()
        if not first_last:
            first_last.append(now)
        got.append(now)

    sub = session.declare_subscriber("plantnbv/default/camera/frame", cb)
    t = time.monotonic()
    proc = subprocess.run(
        [str(BIN / "plantnbv-replay"), str(path), "--rate", "0", "--no-interactive", *client(port)],
        capture_output=True,
        text=True,
    )
    wall = time.monotonic() - t
    time.sleep(0.5)
    sub.undeclare()
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    span = got[-1] - got[0] if len(got) > 1 else float("nan")
    rows.append(
        {
            "name": "plantnbv-replay --rate 0 → subscriber",
            "fps": (len(got) - 1) / span,
            "received": len(got),
            "n": n,
        }
    )
    rows.append(
        {"name": "plantnbv-replay --rate 0, whole process (start-up included)", "fps": n / wall}
    )
    print(rows, flush=True)
    return rows


def bench_timing(session, port, tmp: Path, items) -> dict:
    f1, f2 = tmp / "t1.mcap", tmp / "t2.mcap"
    rec = subprocess.Popen(
        [str(BIN / "plantnbv-record"), "-o", str(f1), "--no-viewing", *client(port)]
    )
    wait_status(session, rec)
    synthetic.publish(session, items)
    time.sleep(0.3)
    rec.send_signal(signal.SIGINT)
    rec.wait()
    rec = subprocess.Popen(
        [str(BIN / "plantnbv-record"), "-o", str(f2), "--no-viewing", *client(port)]
    )
    wait_status(session, rec)
    subprocess.run(
        [
            str(BIN / "plantnbv-replay"),
            str(f1),
            "--no-interactive",
            "--wait-subscribers",
            "10",
            *client(port),
        ],
        check=True,
        capture_output=True,
    )
    time.sleep(0.3)
    rec.send_signal(signal.SIGINT)
    rec.wait()
    skip = ("plantnbv/default/replay/status",)
    a = np.array([lt for t, lt, _, _ in iter_raw_messages(f1) if t not in skip])
    b = np.array([lt for t, lt, _, _ in iter_raw_messages(f2) if t not in skip])
    d = b - a
    e = np.abs(d - np.median(d)) / 1e6
    out = {
        "n": len(a),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "p99": float(np.percentile(e, 99)),
        "max": float(e.max()),
    }
    print(out, flush=True)
    return out


def bench_crash(session, port, tmp: Path) -> list[dict]:
    """Low-rate traffic (no frames): what a SIGKILL loses with and without the periodic flush."""
    rows = []
    items = [it for it in synthetic.schedule(6.0, seed=4) if not it[1].endswith("camera/frame")]
    kill_at = 5.0
    for name, extra in [
        ("--flush-interval 0.5 (default), 1 MiB chunks", []),
        ("no periodic flush (1 MiB chunks only)", ["--flush-interval", "1e9"]),
    ]:
        out = tmp / f"kill_{len(rows)}.mcap"
        proc = subprocess.Popen(
            [str(BIN / "plantnbv-record"), "-o", str(out), *client(port), *extra]
        )
        wait_status(session, proc)
        sent, killed = synthetic.publish(
            session, items, kill=proc, kill_at_s=kill_at, stop_at_kill=True
        )
        proc.wait()
        fixed = tmp / f"kill_{len(rows)}_fixed.mcap"
        subprocess.run(
            [str(BIN / "plantnbv-record"), "recover", str(out), "-o", str(fixed)],
            capture_output=True,
        )
        got = {hashlib.sha1(d).digest() for _, _, _, d in iter_raw_messages(fixed)}
        lost = [ts for ts, _k, d in sent if hashlib.sha1(d).digest() not in got]
        window = (killed - min(lost)) / 1e6 if lost else 0.0
        rows.append(
            {
                "name": name,
                "sent": len(sent),
                "recovered": len(sent) - len(lost),
                "lost_window_ms": window,
            }
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    duration_s = 10.0
    items = synthetic.schedule(duration_s, seed=0)
    port = free_tcp_port()
    session = open_session(SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    load = os.getloadavg()[0]
    try:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            rec = bench_recorder(session, port, tmp, items, duration_s)
            rep = bench_replay(session, port, tmp)
            timing = bench_timing(session, port, tmp, synthetic.schedule(3.0, seed=5))
            crash = bench_crash(session, port, tmp)
    finally:
        session.close()
    per_s = len(items) / duration_s
    low = [it for it in synthetic.schedule(6.0, seed=4) if not it[1].endswith("camera/frame")]
    low_kb_s = sum(len(d) for _, _, d in low) / 6.0 / 1e3
    low_msg_s = len(low) / 6.0
    lines = [
        "## Record and replay (bench/bench_record.py)",
        "",
        f"Loopback Zenoh, TCP (router in the bench process, recorder/player as separate processes), "
        f"2-core machine, load average {load:.1f} at start (with a load above ~2, the figures are "
        "upper bounds of the cost). "
        f"Traffic: {duration_s:.0f} s of synthetic plantnbv messages, {per_s:.0f} msg/s: 200×200 "
        "frames at 30 fps (≈360 KB each), ArmState, JointState and JointCommand at 100 Hz each, "
        "segmentation at 2 Hz, goals + trajectories every 2 s, status of 3 nodes at 1 Hz.",
        "",
        "### Recorder: sustained rate, CPU, file size",
        "",
        "| recorder | recorded / sent | msg/s | CPU (share of one core) | file size per minute |",
        "|---|---|---|---|---|",
    ]
    for r in rec:
        lines.append(
            f"| {r['name']} | {r['recorded']} / {r['sent']} | {r['rate']:.0f} | {r['cpu'] * 100:.0f} % | "
            f"{r['mb_min']:.0f} MB |"
        )
    lines += [
        "",
        "### Replay: unthrottled throughput",
        "",
        "600 frames (200×200, ≈360 KB each) in one file.",
        "",
        "| reader | frames/s |",
        "|---|---|",
    ]
    for r in rep:
        extra = f" ({r['received']}/{r['n']} received)" if "received" in r else ""
        lines.append(f"| {r['name']}{extra} | {r['fps']:.0f} |")
    lines += [
        "",
        "### Replay timing",
        "",
        f"Record → replay → record of 3 s of the same traffic ({timing['n']} messages); each "
        "message's receive time in the second recording against the first, after removing the "
        "constant offset (median).",
        "",
        "| median | p95 | p99 | max |",
        "|---|---|---|---|",
        f"| {timing['median']:.2f} ms | {timing['p95']:.2f} ms | {timing['p99']:.2f} ms | {timing['max']:.2f} ms |",
        "",
        f"### Crash safety: SIGKILL after 5 s of traffic without frames ({low_msg_s:.0f} msg/s, "
        f"{low_kb_s:.0f} KB/s: the 1 MiB chunk fills slowly)",
        "",
        "| recorder | sent before the kill | recovered | lost window before the kill |",
        "|---|---|---|---|",
    ]
    for r in crash:
        lines.append(
            f"| {r['name']} | {r['sent']} | {r['recovered']} | {r['lost_window_ms']:.0f} ms |"
        )
    lines.append("")
    write_bench_doc(OUT, lines)


if __name__ == "__main__":
    main()
