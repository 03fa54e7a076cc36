"""Benchmarks of the foundation: codec vs pickle, Zenoh loopback latency and throughput.

Run: ``python bench/bench_common.py`` (writes docs/bench/common.md). The Zenoh figures are for two
separate processes on 127.0.0.1 over TCP with shared memory disabled, and again with it enabled.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import messages  # noqa: E402
from helpers.camcube import CAMCUBE_K  # noqa: E402
from plantnbv.common import codec  # noqa: E402
from plantnbv.common.messages import Frame  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "common.md"


def frame(seq: int = 0) -> Frame:
    rng = np.random.default_rng(seq)
    return messages.frame(
        rng.uniform(0.1, 1, (200, 200)).astype(np.float32),
        seq=seq,
        camera_id="camcube3",
        K=CAMCUBE_K,
        amplitude=rng.uniform(0, 1, (200, 200)).astype(np.float32),
        flags=rng.integers(0, 32, (200, 200), dtype=np.uint8),
    )


def time_it(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def bench_codec(n: int = 2000) -> list[tuple[str, float, float]]:
    f = frame()
    b = codec.encode(f)
    p = pickle.dumps(f, protocol=5)
    rows = []
    for name, fn in [
        ("plantnbv codec encode", lambda: codec.encode(f)),
        ("plantnbv codec decode (validating)", lambda: codec.decode(b, Frame)),
        ("pickle dumps (baseline)", lambda: pickle.dumps(f, protocol=5)),
        ("pickle loads (baseline, no validation)", lambda: pickle.loads(p)),
    ]:
        t = time_it(fn, n)
        rows.append((name, statistics.median(t), float(np.percentile(t, 99))))
    return rows


def _echo(port: int, shm: bool, ready) -> None:
    import zenoh

    from plantnbv.common.session import SessionConfig, open_session

    cfg = SessionConfig(connect=(f"tcp/127.0.0.1:{port}",), shared_memory=shm)
    with open_session(cfg) as s:
        pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
        sub = s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload))
        ready.set()
        time.sleep(60)
        del sub


def _sink(port: int, shm: bool, ready, result) -> None:
    from plantnbv.common.session import SessionConfig, open_session

    cfg = SessionConfig(connect=(f"tcp/127.0.0.1:{port}",), shared_memory=shm)
    stamps = []

    def on(sample) -> None:
        stamps.append((time.time_ns(), codec.decode(sample.payload.to_bytes(), Frame).stamp_ns))

    with open_session(cfg) as s:
        sub = s.declare_subscriber("bench/frames", on)
        ready.set()
        deadline = time.monotonic() + 30
        while len(stamps) < result["n"] and time.monotonic() < deadline:
            time.sleep(0.01)
        result["stamps"] = stamps
        del sub


def bench_zenoh(shm: bool, n_rt: int = 500, n_tp: int = 1500) -> dict:
    import zenoh

    from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

    port = free_tcp_port()
    ctx = mp.get_context("spawn")
    out: dict = {}
    with open_session(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",), shared_memory=shm)) as s:
        ready = ctx.Event()
        echo = ctx.Process(target=_echo, args=(port, shm, ready), daemon=True)
        echo.start()
        ready.wait(20)
        import queue

        q: queue.Queue = queue.Queue()
        sub = s.declare_subscriber("bench/pong", lambda sample: q.put(time.perf_counter()))
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
        while not pub.matching_status.matching:
            time.sleep(0.01)
        payload = codec.encode(frame())
        rtts = []
        for i in range(n_rt + 20):
            t = time.perf_counter()
            pub.put(payload)
            t_back = q.get(timeout=5)
            if i >= 20:
                rtts.append((t_back - t) * 1e3)
        echo.terminate()
        sub.undeclare()
        out["rtt_median_ms"] = statistics.median(rtts)
        out["rtt_p99_ms"] = float(np.percentile(rtts, 99))
        out["payload_bytes"] = len(payload)

        # throughput and one-way latency to a decoding subscriber in another process
        mgr = ctx.Manager()
        result = mgr.dict(n=n_tp)
        ready2 = ctx.Event()
        sink = ctx.Process(target=_sink, args=(port, shm, ready2, result), daemon=True)
        sink.start()
        ready2.wait(20)
        pub2 = s.declare_publisher("bench/frames", congestion_control=zenoh.CongestionControl.BLOCK)
        while not pub2.matching_status.matching:
            time.sleep(0.01)
        frames = [frame(i) for i in range(8)]
        t0 = time.perf_counter()
        for i in range(n_tp):
            f = frames[i % 8]
            pub2.put(codec.encode(Frame(**{**f.__dict__, "seq": i, "stamp_ns": time.time_ns()})))
        sink.join(40)
        elapsed = time.perf_counter() - t0
        stamps = list(result.get("stamps", []))
        lat = [(r - s_) / 1e6 for r, s_ in stamps]
        out["frames_received"] = len(stamps)
        out["frames_sent"] = n_tp
        out["throughput_fps"] = len(stamps) / elapsed
        out["oneway_median_ms"] = statistics.median(lat) if lat else float("nan")
        out["oneway_p99_ms"] = float(np.percentile(lat, 99)) if lat else float("nan")
    return out


def main() -> None:
    rows = bench_codec()
    z_tcp = bench_zenoh(shm=False)
    z_shm = bench_zenoh(shm=True)
    lines = [
        "## Foundation: codec and Zenoh transport",
        "",
        "`python bench/bench_common.py` — a 200×200 Frame (depth, amplitude, flags, K, pose):",
        f"{z_tcp['payload_bytes']} bytes on the wire. Targets: < 0.3 ms each way; ≥ 300 frames/s",
        "sustained and median latency < 2 ms between two processes.",
        "",
        "| operation | median ms | p99 ms |",
        "|---|---|---|",
    ]
    lines += [f"| {n} | {m:.3f} | {p:.3f} |" for n, m, p in rows]
    lines += [
        "",
        "Zenoh, two processes on 127.0.0.1 (one listens, one connects), Frame-sized payloads:",
        "",
        "| path | round trip median ms | round trip p99 ms | one-way median ms (incl. decode) | one-way p99 ms | throughput frames/s (decoded, sender encoding) | received/sent |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, z in (("TCP, shared memory off", z_tcp), ("shared memory on (same host)", z_shm)):
        lines.append(
            f"| {name} | {z['rtt_median_ms']:.2f} | {z['rtt_p99_ms']:.2f} | {z['oneway_median_ms']:.2f} | "
            f"{z['oneway_p99_ms']:.2f} | {z['throughput_fps']:.0f} | {z['frames_received']}/{z['frames_sent']} |"
        )
    lines.append("")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
