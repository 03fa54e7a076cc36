"""Every role starts as a separate process (its console script), publishes its status and a
liveliness token, and exits cleanly within 2 s of SIGTERM (on an idle machine)."""

from __future__ import annotations

import signal
import time

import pytest

from helpers.timing import generous_timeout_s, load_factor
from plantnbv.common.messages import Status
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig

ROLES = {
    "router": ("plantnbv-router", [], "router"),
    "edge": (
        "plantnbv-edge",
        ["run", "--camera", "sim", "--scene", "single_leaf", "--rate", "5"],
        "edge",
    ),
    "planner": ("plantnbv-planner", ["run"], "planner"),
    "arm": ("plantnbv-arm", ["run", "--arm", "sim"], "arm"),
    "wam-sim": ("plantnbv-arm", ["wam-sim"], "wam_sim"),
}


@pytest.mark.parametrize("role", sorted(ROLES))
def test_role_process_status_liveliness_and_clean_sigterm(role, spawn, free_port):
    script, args, node_name = ROLES[role]
    watcher = Node("watch", SessionConfig.loopback(free_port, listen=True))
    try:
        statuses: list[Status] = []
        watcher.subscribe(watcher.keys.all_status, Status, lambda m, _s: statuses.append(m))
        mode = ["--mode", "client"] if role != "router" else []
        proc = spawn(script, *args, "--connect", f"tcp/127.0.0.1:{free_port}", *mode, name=role)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(
            s.node == node_name and s.state == "ok" for s in statuses
        ):
            assert proc.popen.poll() is None, proc.output()
            time.sleep(0.1)
        nodes = {s.node for s in statuses}
        assert node_name in nodes, f"no ok status from {node_name}; saw {nodes}\n{proc.output()}"
        replies = watcher.session.liveliness().get(watcher.keys.all_alive, timeout=2.0)
        tokens = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        assert watcher.keys.alive(node_name) in tokens
        t0 = time.monotonic()
        proc.popen.send_signal(signal.SIGTERM)
        rc = proc.popen.wait(generous_timeout_s(2.0))
        elapsed = time.monotonic() - t0
        assert rc == 0, proc.output()
        # 2 s on an idle machine (docs/deploy.md); a loaded one stretches every process's time
        load = load_factor()
        assert elapsed < 2.0 * load, f"{role} took {elapsed:.2f} s to stop (load x{load:.1f})"
        assert any(s.node == node_name and s.state == "stopping" for s in statuses)
    finally:
        watcher.close()
