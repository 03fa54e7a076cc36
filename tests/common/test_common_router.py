"""``plantnbv-router`` idles: with nothing to route it sleeps between its status refreshes."""

from __future__ import annotations

import os
import time

from conftest import wait_for
from plantnbv.common.messages import Status
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig


def process_cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far [s] (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    # fields[11], fields[12]: utime, stime (fields 14 and 15 of proc(5), counted from the state)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_idle_router_uses_almost_no_cpu(spawn, free_port):
    proc = spawn("plantnbv-router", "--listen", f"tcp/127.0.0.1:{free_port}", name="router")
    watcher = Node("watch", SessionConfig.loopback(free_port, mode="client"))
    try:
        statuses: list[Status] = []
        watcher.subscribe(watcher.keys.all_status, Status, lambda m, _s: statuses.append(m))
        assert wait_for(lambda: any(s.node == "router" for s in statuses), 60), proc.output()
        cpu0, t0 = process_cpu_s(proc.popen.pid), time.monotonic()
        n0 = sum(s.node == "router" for s in statuses)
        # Measure over at least four status periods of the router (its only work when idle).
        assert wait_for(lambda: sum(s.node == "router" for s in statuses) >= n0 + 4, 60)
        cpu_s = process_cpu_s(proc.popen.pid) - cpu0
        wall_s = time.monotonic() - t0
        # A spinning loop takes a whole core idle and still ~20 % on a loaded machine; an idle
        # router a few per cent at most. The bound is a defect check, not a benchmark.
        assert cpu_s < 0.1 * wall_s, f"router used {cpu_s:.2f} s CPU in {wall_s:.1f} s idle"
        assert proc.popen.poll() is None, proc.output()
    finally:
        watcher.close()
