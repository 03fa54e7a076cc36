"""Load through one router: several cells of 30 fps 200×200 frames (docs/benchmarks.md, "Load").

Scenarios, measured in one run, each with separate processes on loopback TCP (shared memory
off, so the bytes really cross the router's sockets):

- ``p2p 1 cell``: publisher ↔ subscriber peer to peer, no router (baseline);
- ``router 1 cell``: the same through ``plantnbv-router`` (both clients);
- ``router 4 cells``: cells c1..c4, four publishers and four subscribers through one router.

Publishers are ``tests/system/deploy_probe.py pub`` (real :class:`Frame` messages, 200×200,
≈ 360 KB encoded, re-stamped per send); subscribers are ``deploy_probe.py sub --all``
(a callback per frame). Figures per scenario: sustained receive rate per cell, frames missing
(sent but never received, from the seq gaps), end-to-end latency p50/p99 (``stamp_ns`` at
the publisher → receive time; one host clock), CPU (% of one core, from /proc utime+stime) and
RSS of the router and of the probes. Writes ``docs/bench/load.md``.

Run: ``.venv/bin/python bench/bench_load.py [--duration-s 8]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROBE = REPO / "tests/system/deploy_probe.py"
BIN = Path(sys.executable).parent
OUT = REPO / "docs/bench/load.md"
CLK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    def __init__(self, argv: list[str]) -> None:
        self.p = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
        )  # fmt: skip
        self.lines: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self.p.stdout:  # type: ignore[union-attr]
            with contextlib.suppress(ValueError):
                self.lines.append(json.loads(raw))

    def cpu_s(self) -> float:
        f = Path(f"/proc/{self.p.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK

    def rss_mb(self) -> float:
        pages = int(Path(f"/proc/{self.p.pid}/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        time.sleep(0.1)


def scenario(name: str, cells: int, router: bool, duration_s: float, rate_hz: float) -> dict:
    port = free_port()
    procs: list[Proc] = []
    r = None
    try:
        if router:
            r = Proc([str(BIN / "plantnbv-router"), "--listen", f"tcp/127.0.0.1:{port}",
                      "--no-shm"])  # fmt: skip
            procs.append(r)
            time.sleep(1.0)
            pub_sess = sub_sess = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"]
        else:
            pub_sess = ["--mode", "peer", "--listen", f"tcp/127.0.0.1:{port}"]
            sub_sess = ["--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}"]
        subs, pubs = [], []
        for i in range(1, cells + 1):
            cell = ["--cell", f"c{i}", "--no-shm", "--log-level", "warning"]
            if not router and i > 1:
                raise ValueError("p2p baseline is one cell")
            subs.append(Proc([sys.executable, str(PROBE), "sub", "--all", "--report-s", "1",
                              *sub_sess, *cell]))  # fmt: skip
        time.sleep(1.0)
        for i in range(1, cells + 1):
            cell = ["--cell", f"c{i}", "--no-shm", "--log-level", "warning"]
            pubs.append(Proc([sys.executable, str(PROBE), "pub", "--rate-hz", str(rate_hz),
                              *pub_sess, *cell]))  # fmt: skip
        procs += subs + pubs
        time.sleep(2.0)  # warm-up
        n0 = [len(s.lines) for s in subs]
        rec0 = [s.lines[-1]["received"] if s.lines else 0 for s in subs]
        cpu0 = {id(p): p.cpu_s() for p in procs}
        rss0 = {id(p): p.rss_mb() for p in procs}
        t0 = time.monotonic()
        time.sleep(duration_s)
        dt = time.monotonic() - t0
        cpu = {id(p): 100 * (p.cpu_s() - cpu0[id(p)]) / dt for p in procs}
        rss1 = {id(p): p.rss_mb() for p in procs}
        per_cell = []
        for s, n, rec in zip(subs, n0, rec0, strict=True):
            window = s.lines[n:]
            last = window[-1]
            per_cell.append(
                {
                    "rate_hz": (last["received"] - rec) / dt,
                    "missing": last.get("missing", 0),
                    "received": last["received"],
                    "p50_ms": last["lat_p50_ms"],
                    "p99_ms": last["lat_p99_ms"],
                }
            )
        res = {
            "name": name,
            "cells": cells,
            "rate_hz_mean": sum(c["rate_hz"] for c in per_cell) / cells,
            "rate_hz_min": min(c["rate_hz"] for c in per_cell),
            "missing": sum(c["missing"] for c in per_cell),
            "received": sum(c["received"] for c in per_cell),
            "p50_ms": max(c["p50_ms"] for c in per_cell),
            "p99_ms": max(c["p99_ms"] for c in per_cell),
            "router_cpu_pct": cpu[id(r)] if r else None,
            "router_rss_mb": rss1[id(r)] if r else None,
            "router_rss_growth_mb": (rss1[id(r)] - rss0[id(r)]) if r else None,
            "pub_cpu_pct": sum(cpu[id(p)] for p in pubs) / cells,
            "sub_cpu_pct": sum(cpu[id(p)] for p in subs) / cells,
            "sub_rss_mb": max(rss1[id(p)] for p in subs),
        }
        return res
    finally:
        for p in reversed(procs):
            p.stop()


def fmt(v, spec: str = ".1f") -> str:
    return "–" if v is None else format(v, spec)


def frame_kb() -> float:
    sys.path.insert(0, str(PROBE.parent))
    import numpy as np
    from deploy_probe import make_frame

    from plantnbv.common import codec

    return len(codec.encode(make_frame(0, "c1", np.random.default_rng(0)))) / 1e3


def write_md(results: list[dict], duration_s: float, rate_hz: float) -> str:
    kb = frame_kb()
    lines = [
        "## Load: several cells through one router",
        "",
        f"`bench/bench_load.py`: {rate_hz:g} fps of 200×200 `Frame` messages per cell "
        f"({kb:.0f} KB encoded, {rate_hz * kb / 1e3:.1f} MB/s per cell), separate processes on "
        f"loopback TCP with shared memory off, {duration_s:g} s measured after a 2 s warm-up, "
        "on this 2-core machine. Latency is the frame's `stamp_ns` at the publisher to the "
        "subscriber's callback (one clock). CPU is % of one core. The publishers are synthetic "
        "(`deploy_probe.py pub`), not the simulator: 4 simulated ToF renders at 30 fps would "
        "need more than the 2 cores alone. Read CPU figures as indicative (±10 %). `missing` counts frames never received "
        "since the subscriber started (the publishers drop under congestion, by design).",
        "",
        "| scenario | cells | rate per cell (mean / min) [Hz] | missing frames | latency p50 / p99 [ms]"
        " | router CPU [%] | router RSS [MB] (growth) | CPU per publisher / subscriber [%] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['name']} | {r['cells']} | {r['rate_hz_mean']:.1f} / {r['rate_hz_min']:.1f} "
            f"| {r['missing']} of {r['received'] + r['missing']} "
            f"| {r['p50_ms']:.2f} / {r['p99_ms']:.2f} "
            f"| {fmt(r['router_cpu_pct'])} | {fmt(r['router_rss_mb'])} "
            f"({fmt(r['router_rss_growth_mb'], '+.1f')}) "
            f"| {r['pub_cpu_pct']:.0f} / {r['sub_cpu_pct']:.0f} |"
        )
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=8.0)
    ap.add_argument("--rate-hz", type=float, default=30.0)
    args = ap.parse_args(argv)
    results = [
        scenario("p2p (baseline)", 1, False, args.duration_s, args.rate_hz),
        scenario("router", 1, True, args.duration_s, args.rate_hz),
        scenario("router", 4, True, args.duration_s, args.rate_hz),
    ]
    md = write_md(results, args.duration_s, args.rate_hz)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(md)
    print(md)
    print(json.dumps(results, indent=1), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
