"""Three hosts as network namespaces: router | edge | planner + arm bridge (docs/deploy.md).

Each test builds its own namespaces (unique names), and tears them down in the fixture's
finalizer even when the test fails. The probe tests use small Node-based processes
(``deploy_probe.py``); the loop and fault tests use the real role processes and skip, with the
reason, only while a role's console script is missing or its ``run`` subcommand is not built.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from deploy_netns import BIN, NetnsLab, netns_unavailable, role_missing

pytestmark = [pytest.mark.netns, pytest.mark.slow]

PORT = 7447
LEASE = "transport/link/tx/lease:2000"  # detect a dead link in ~2 s instead of 10 s


@pytest.fixture
def lab(tmp_path):
    why = netns_unavailable()
    if why:
        pytest.skip(f"network namespaces unavailable: {why}")
    lab = NetnsLab(("edge", "planner"), tmp_path)
    try:
        yield lab
    finally:
        lab.close()


def session(lab: NetnsLab, host: str) -> list[str]:
    return ["--mode", "client", "--connect", f"tcp/{lab.router_ip(host)}:{PORT}", "--cfg", LEASE]


def start_router(lab: NetnsLab, name: str = "router", wait: bool = True):
    argv = [str(BIN / "plantnbv-router"), "--listen", f"tcp/0.0.0.0:{PORT}", "--cfg", LEASE]
    proc = lab.start("router", argv, name)
    deadline = time.monotonic() + 15
    while wait and tcp_connect(lab, "edge", lab.router_ip("edge")) != "ok":
        assert proc.alive() and time.monotonic() < deadline, proc.stderr_tail()
        time.sleep(0.2)
    return proc


def router_watch(lab: NetnsLab):
    """A watcher inside the router namespace, on the router's own status."""
    return lab.probe(
        "router",
        "watch",
        "--key",
        "plantnbv/*/router/status",
        "--mode",
        "client",
        "--connect",
        f"tcp/127.0.0.1:{PORT}",
        name="router-watch",
    )


def tcp_connect(lab: NetnsLab, host: str, ip: str, port: int = PORT) -> str:
    """Try a TCP connection from inside ``host``: "ok" or the error text."""
    code = (
        "import socket,sys\n"
        "try:\n"
        f"    socket.create_connection(({ip!r}, {port}), timeout=2).close(); print('ok')\n"
        "except OSError as e:\n"
        "    print(e)\n"
    )
    r = subprocess.run(
        [*lab.exec_prefix(host), sys.executable, "-c", code], capture_output=True, text=True
    )
    return r.stdout.strip() or r.stderr.strip()


def received_after(sub, n_lines: int, more: int, timeout_s: float) -> tuple[dict, float]:
    """Wait until ``sub`` reports ``more`` frames beyond its last report; returns (line, wait)."""
    t0 = time.monotonic()
    base = sub.snapshot()[-1]["received"] if sub.snapshot() else 0
    line = sub.wait_for(lambda o: o.get("received", 0) >= base + more, timeout_s, since=n_lines)
    return line, time.monotonic() - t0


def test_hosts_only_reach_the_router_and_frames_flow_through_it(lab):
    # isolation: no default route, and the edge cannot reach the planner host directly
    for host in ("edge", "planner"):
        routes = subprocess.run(
            ["ip", "-n", lab.ns(host), "route"], capture_output=True, text=True
        ).stdout
        assert "default" not in routes and routes.strip(), routes
    start_router(lab)
    time.sleep(0.5)
    assert tcp_connect(lab, "edge", lab.router_ip("edge")) == "ok"
    assert "unreachable" in tcp_connect(lab, "edge", lab.host_ip("planner")).lower()
    assert "unreachable" in tcp_connect(lab, "edge", "192.0.2.1").lower()  # anywhere else
    sub = lab.probe(
        "planner", "sub", "--all", "--report-s", "0.3", *session(lab, "planner"), name="sub"
    )
    lab.probe("edge", "pub", "--rate-hz", "30", *session(lab, "edge"), name="pub")
    line = sub.wait_for(lambda o: o.get("received", 0) >= 60, 20)
    assert line["missing"] == 0  # reliable, nothing lost in steady state
    assert line["bad_messages"] == 0


def test_router_restart_clients_reconnect_within_a_few_seconds(lab):
    router = start_router(lab)
    sub = lab.probe(
        "planner", "sub", "--all", "--report-s", "0.2", *session(lab, "planner"), name="sub"
    )
    lab.probe("edge", "pub", "--rate-hz", "30", *session(lab, "edge"), name="pub")
    sub.wait_for(lambda o: o.get("received", 0) >= 30, 20)
    assert router.stop() == 0  # clean SIGTERM exit of plantnbv-router
    time.sleep(1.0)
    n = len(sub.snapshot())
    t_restart = time.monotonic()
    start_router(lab, "router2")
    _, waited = received_after(sub, n, 15, 15)
    reconnect_s = time.monotonic() - t_restart
    assert reconnect_s < 8.0, f"clients took {reconnect_s:.1f} s to come back ({waited:.1f})"


def test_network_cut_between_namespaces_and_back(lab):
    start_router(lab)
    watch = router_watch(lab)
    sub = lab.probe(
        "planner", "sub", "--all", "--report-s", "0.2", *session(lab, "planner"), name="sub"
    )
    pub = lab.probe("edge", "pub", "--rate-hz", "30", *session(lab, "edge"), name="pub")
    sub.wait_for(lambda o: o.get("received", 0) >= 30, 20)
    opened0 = watch.wait_for(lambda o: "counters" in o, 5)["counters"]["transport_opened"]
    lab.link("edge", up=False)
    time.sleep(1.0)
    before = sub.snapshot()[-1]["received"]
    time.sleep(3.0)  # longer than the 2 s lease: the router drops the edge's session
    during = sub.snapshot()[-1]["received"]
    assert during - before <= 2, "frames arrived over a cut link"
    closed = watch.wait_for(lambda o: o.get("counters", {}).get("transport_closed", 0) >= 1, 5)
    assert closed["counters"]["transport_closed"] >= 1
    n = len(sub.snapshot())
    lab.link("edge", up=True)
    _, waited = received_after(sub, n, 15, 20)
    assert waited < 10.0
    # the edge's client session was re-established (a new transport at the router)
    w = watch.wait_for(lambda o: o.get("counters", {}).get("transport_opened", 0) > opened0, 5)
    assert w["counters"]["transport_opened"] > opened0
    assert pub.alive() and sub.alive()


# --- with the real roles ---------------------------------------------------------------------


def need_roles(*roles: str) -> None:
    for r in roles:
        why = role_missing(r)
        if why:
            pytest.skip(f"role {r}: {why}")


def occlusion_start() -> tuple[list, list]:
    """The occlusion scene's start view (the paper's initial placement, 15–20 cm from the leaves)
    as a camera pose and as the WAM configuration that reaches it."""
    from plantnbv.arm_bridge.ik import solve_ik_world
    from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
    from plantnbv.edge.sim import make_scene

    T0 = make_scene("occlusion", seed=0).plants[0].start_pose_world_camera
    q0 = solve_ik_world(WamModel(), T0, DEFAULT_START_Q_RAD, rng=np.random.default_rng(0)).q
    return T0.tolist(), [float(x) for x in q0]


def start_loop(lab: NetnsLab, arm_mode: str = "sim"):
    """Router, edge (sim camera, occlusion scene), arm bridge and planner; a watcher.

    The arm starts at the scene's start view: without it the edge renders from the arm's own
    default pose, which does not look at the occluded leaf.
    """
    T0, q0 = occlusion_start()
    procs = {"router": start_router(lab)}
    watch = lab.probe(
        "planner",
        "watch",
        "--key",
        "plantnbv/default/arm/state",
        "--key",
        "plantnbv/default/planner/goal",
        "--key",
        "plantnbv/default/arm/trajectory",
        "--key",
        "plantnbv/default/*/status",
        "--key",
        "plantnbv/default/arm/joint_state",
        *session(lab, "planner"),
        name="watch",
    )
    procs["watch"] = watch
    watch.wait_for(lambda o: "watching" in o, 10)
    time.sleep(0.5)  # the watcher's subscriptions reach the router before anyone publishes
    if arm_mode == "zenoh":
        procs["wam"] = lab.start(
            "planner",
            [
                str(BIN / "plantnbv-arm"),
                "wam-sim",
                "--start-q",
                *[repr(x) for x in q0],
                *session(lab, "planner"),
            ],
            "wam-sim",
        )
    start = ["--start-camera-pose", json.dumps(T0)] if arm_mode == "sim" else []
    procs["arm"] = start_role(lab, "planner", "arm", ["run", "--arm", arm_mode, *start])
    procs["planner"] = start_role(lab, "planner", "planner", ["run"])
    procs["edge"] = start_role(
        lab, "edge", "edge", ["run", "--camera", "sim", "--scene", "occlusion", "--rate", "10"]
    )
    return procs, watch


def start_role(lab: NetnsLab, host: str, role: str, args: list[str], name: str | None = None):
    script = {"arm": "plantnbv-arm", "planner": "plantnbv-planner", "edge": "plantnbv-edge"}
    return lab.start(host, [str(BIN / script[role]), *args, *session(lab, host)], name or role)


def arm_states(watch) -> list[dict]:
    return [o for o in watch.snapshot() if o.get("schema") == "plantnbv.ArmState"]


def test_multihost_loop_runs_and_reaches_a_goal(lab):
    need_roles("edge", "planner", "arm")
    procs, watch = start_loop(lab)
    goal = watch.wait_for(lambda o: o.get("schema") == "plantnbv.NBVGoal", 40)
    try:
        reached = watch.wait_for(
            lambda o: (
                o.get("schema") == "plantnbv.ArmState"
                and o.get("status") == "reached"
                and o.get("goal_seq") == goal["seq"]
            ),
            60,
        )
    except AssertionError as exc:  # say where the goal stopped: each role's last status and log
        raise AssertionError(f"{exc}\n{_roles_report(procs, watch)}") from None
    assert reached["goal_seq"] == goal["seq"]
    for name in ("router", "edge", "planner", "arm"):
        assert procs[name].alive(), f"{name} died: {procs[name].stderr_tail()}"


def _roles_report(procs, watch) -> str:
    """Each role's newest status message and stderr tail, for a failure message."""
    lines = watch.snapshot()
    out = []
    for name, proc in procs.items():
        if name == "watch":
            continue
        status = [o for o in lines if o.get("node") == name and "counters" in o][-1:]
        out.append(f"--- {name}: status {status}\n{proc.stderr_tail(800)}")
    return "\n".join(out)


def _executed_goal_seqs(watch) -> list[int]:
    return [
        o["goal_seq"] for o in watch.snapshot() if o.get("schema") == "plantnbv.JointTrajectory"
    ]


def test_planner_killed_and_restarted_mid_session(lab):
    need_roles("edge", "planner", "arm")
    procs, watch = start_loop(lab)
    watch.wait_for(lambda o: o.get("schema") == "plantnbv.NBVGoal", 40)
    procs["planner"].signal(signal.SIGKILL)
    procs["planner"].popen.wait(5)
    n = len(watch.snapshot())
    # the edge keeps publishing while the planner is down (its status counters keep rising)
    e1 = watch.wait_for(lambda o: o.get("node") == "edge" and "counters" in o, 5, since=n)
    time.sleep(2.0)
    n2 = len(watch.snapshot())
    e2 = watch.wait_for(lambda o: o.get("node") == "edge" and "counters" in o, 5, since=n2)
    assert e2["seq"] > e1["seq"] and procs["edge"].alive()
    t_restart = time.time_ns()
    procs["planner2"] = start_role(lab, "planner", "planner", ["run"], name="planner2")
    # The restarted planner resumes: it plans from the arm's current (already moved) view. A new
    # goal is not required — the first NBV may have uncovered the leaf — but planning is.
    watch.wait_for(
        lambda o: (
            o.get("node") == "planner"
            and o.get("stamp_ns", 0) > t_restart
            and o.get("counters", {}).get("frames_planned", 0) > 0
        ),
        40,
        since=n2,
    )
    time.sleep(3.0)
    goals = [o for o in watch.snapshot() if o.get("schema") == "plantnbv.NBVGoal"]
    distinct = {}
    for g in goals:
        distinct.setdefault(g["seq"], set()).add((g.get("planner_id"), g.get("stamp_ns")))
    executed = _executed_goal_seqs(watch)
    for seq in set(executed):
        assert executed.count(seq) <= len(distinct.get(seq, ())), (
            f"goal seq {seq} executed {executed.count(seq)}× for "
            f"{len(distinct.get(seq, ()))} goal message(s)"
        )


def test_arm_bridge_killed_while_moving_robot_stops_with_fault(lab):
    need_roles("edge", "planner", "arm")
    procs, watch = start_loop(lab, arm_mode="zenoh")
    moving = watch.wait_for(
        lambda o: o.get("schema") == "plantnbv.JointState" and o.get("status") == "moving", 40
    )
    assert moving
    procs["arm"].signal(signal.SIGKILL)
    procs["arm"].popen.wait(5)
    procs["planner"].signal(signal.SIGTERM)  # no new goals: only a stale trajectory could move it
    n = len(watch.snapshot())
    watch.wait_for(
        lambda o: o.get("schema") == "plantnbv.JointState" and o.get("status") == "fault", 3,
        since=n,
    )  # fmt: skip
    procs["arm2"] = start_role(lab, "planner", "arm", ["run", "--arm", "zenoh"], name="arm2")
    time.sleep(3.0)
    states = [
        o
        for o in watch.snapshot()[n:]
        if o.get("schema") == "plantnbv.JointState" and o.get("t_ns")
    ]
    first_fault = next(i for i, o in enumerate(states) if o["status"] == "fault")
    later = states[first_fault:]  # before the fault the arm is still braking on its heartbeat
    assert later and all(o["status"] != "moving" for o in later), "a stale trajectory resumed"
    assert procs["wam"].alive()
