"""A slow planner drops frames instead of queueing them, and its memory stays flat (docs/deploy.md)."""

from __future__ import annotations

import pytest
from deploy_netns import BIN, ProcGroup

from plantnbv.common.session import free_tcp_port

pytestmark = pytest.mark.slow


def test_slow_subscriber_skips_frames_with_flat_memory_and_fresh_frames(tmp_path):
    group = ProcGroup(tmp_path)
    port = free_tcp_port()
    try:
        group.start(
            [str(BIN / "plantnbv-router"),
             "--listen", f"tcp/127.0.0.1:{port}"],
            "router",
        )  # fmt: skip
        sess = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-shm"]
        # 200 ms of "planning" per frame against a 30 fps camera: 5 of every 6 frames must go
        slow = group.probe("sub", "--work-s", "0.2", "--report-s", "0.5", *sess, name="slow")
        group.probe("pub", "--rate-hz", "30", *sess, name="pub")
        first = slow.wait_for(lambda o: o["received"] >= 45, 20)
        last = slow.wait_for(lambda o: o["received"] >= first["received"] + 120, 20)
        assert slow.alive()
        d_recv = last["received"] - first["received"]
        d_proc = last["processed"] - first["processed"]
        d_skip = last["skipped"] - first["skipped"]
        assert d_skip >= 0.6 * d_recv, last  # dropped, not queued
        assert d_proc <= 0.3 * d_recv, last
        # every processed frame is fresh: a queue would make the latency grow without bound
        assert last["lat_p99_ms"] < 400, last
        assert last["rss_mb"] - first["rss_mb"] < 5.0, (first, last)  # memory flat
    finally:
        group.stop_all()
