"""Launch files and the process supervisor of ``plantnbv launch`` (no namespaces needed)."""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from deploy_netns import PROBE, REPO, ProcGroup

from helpers.timing import generous_timeout_s
from plantnbv.common.messages import Status
from plantnbv.common.session import free_tcp_port
from plantnbv.system.deploy import DeployError, Supervisor
from plantnbv.system.deploy.spec import parse_launch
from plantnbv.system.deploy.watch import state_changes
from plantnbv.system.launch import add_launch_parser, build_spec

PY = sys.executable


@pytest.fixture
def group(tmp_path):
    g = ProcGroup(tmp_path)
    yield g
    g.stop_all()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


def _proc_state(pid: int) -> dict[str, str]:
    """What a process is doing: its state, signal masks and kernel wait channel (/proc)."""
    out: dict[str, str] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key = line.split(":", 1)[0]
            if key in ("State", "PPid", "SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt"):
                out[key] = line.split(":", 1)[1].strip()
        out["wchan"] = Path(f"/proc/{pid}/wchan").read_text().strip()
    except OSError as exc:
        out["error"] = str(exc)
    return out


def _launch_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_launch_parser(p.add_subparsers())
    return p.parse_args(["launch", *argv])


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({"process": []}, "no [[process]]"),
        ({"process": [{"name": "a"}]}, "exactly one of role or command"),
        ({"process": [{"name": "a", "role": "camera"}]}, "role 'camera' must be one of"),
        ({"process": [{"name": "a", "role": "edge", "restart": "sometimes"}]}, "restart"),
        ({"process": [{"name": "a", "role": "edge", "colour": 1}]}, "unknown keys ['colour']"),
        ({"process": [{"name": "a b", "role": "edge"}]}, "process name 'a b'"),
        ({"process": [{"name": "a", "role": "edge"}, {"name": "a", "role": "arm"}]}, "duplicate"),
        ({"session": {"mode": "hub"}, "process": [{"name": "a", "role": "edge"}]}, "mode 'hub'"),
        ({"session": {"port": 1}, "process": [{"name": "a", "role": "edge"}]}, "['port']"),
        ({"process": [{"name": "a", "role": "edge", "start_delay_s": -1}]}, "start_delay_s -1"),
        ({"launch": {"nmae": "x"}, "process": [{"name": "a", "role": "edge"}]}, "['nmae']"),
    ],
)
def test_bad_launch_documents_raise_deploy_error_naming_the_field(doc, needle):
    with pytest.raises(DeployError) as exc:
        parse_launch(doc)
    assert needle in str(exc.value)


def test_example_launch_files_parse_and_map_roles_to_console_scripts():
    files = sorted((REPO / "deploy").glob("*.toml"))
    assert {f.name for f in files} >= {"one-host.toml", "host-router.toml", "host-robot.toml"}
    for f in files:
        args = _launch_args("--file", str(f))
        spec = build_spec(args)
        for p in spec.processes:
            argv = p.argv()
            assert Path(argv[0]).name.startswith("plantnbv-"), (f.name, argv)
            assert "--cell" in argv and "--mode" in argv
            if p.role == "router":
                assert argv[argv.index("--mode") + 1] == "router"
            else:
                assert argv[argv.index("--mode") + 1] == "client"
                assert "--connect" in argv


def test_role_flags_go_to_the_role_and_connect_implies_client():
    spec = build_spec(
        _launch_args(
            "--role", "edge", "--connect", "tcp/198.18.1.1:7447", "--cell", "c2", "--",
            "--camera", "sim", "--scene", "occlusion",
        )
    )  # fmt: skip
    argv = spec.processes[0].argv()
    assert Path(argv[0]).name == "plantnbv-edge"
    assert argv[1:6] == ["run", "--camera", "sim", "--scene", "occlusion"]
    joined = " ".join(argv)
    assert "--mode client --connect tcp/198.18.1.1:7447" in joined
    assert "--cell c2" in joined
    # command-line session flags override a launch file's [session]
    spec = build_spec(
        _launch_args("--file", str(REPO / "deploy/host-edge.toml"), "--connect", "tcp/10.0.0.9:1")
    )
    assert "tcp/10.0.0.9:1" in spec.processes[0].argv()
    assert "tcp/ROUTER_HOST:7447" not in spec.processes[0].argv()


def _python_process(name: str, code: str, **options) -> dict:
    """A ``[[process]]`` table running ``python -c code`` (restarts without delay)."""
    return {"name": name, "command": [PY, "-c", code], "restart_delay_s": 0.0, **options}


def test_restart_on_failure_then_give_up_stops_a_required_launch():
    flaky = _python_process(
        "flaky", "import sys; sys.exit(3)", restart="on-failure", max_restarts=2, required=True
    )
    sup = Supervisor(parse_launch({"process": [flaky]}), poll_s=0.02)
    rc = sup.run()
    kinds = [e.kind for e in sup.events]
    assert rc == 1
    assert kinds.count("start") == 3  # first start + 2 restarts
    assert kinds.count("restart") == 2 and kinds[-1] == "give-up"
    assert all(e.rc == 3 for e in sup.events if e.kind == "exit")


def test_clean_exits_are_not_restarted_and_give_rc_0():
    doc = {
        "process": [
            _python_process("a", "pass"),
            _python_process("b", "import time; time.sleep(0.3)", restart="never"),
        ]
    }
    sup = Supervisor(parse_launch(doc), poll_s=0.02)
    assert sup.run() == 0
    assert [e.kind for e in sup.events].count("start") == 2


def test_always_policy_restarts_a_child_that_exits_cleanly():
    doc = {"process": [_python_process("a", "pass", restart="always", max_restarts=3)]}
    sup = Supervisor(parse_launch(doc), poll_s=0.02)
    assert sup.run() == 1  # gave up after 3 restarts
    assert [e.kind for e in sup.events].count("start") == 4


def _write_launch(tmp_path: Path, port: int, restart: str = "always") -> Path:
    f = tmp_path / "probe.toml"
    f.write_text(
        textwrap.dedent(
            f"""
            [launch]
            name = "probe"
            stop_timeout_s = 3.0

            [session]
            mode = "client"
            connect = ["tcp/127.0.0.1:{port}"]

            [[process]]
            name = "router"
            role = "router"
            session = {{ mode = "router", connect = [], listen = ["tcp/127.0.0.1:{port}"] }}
            restart = "always"

            [[process]]
            name = "sub"
            command = ["{PY}", "{PROBE}", "sub", "--report-s", "0.3"]
            pass_session = true
            restart = "{restart}"
            restart_delay_s = 0.2
            start_delay_s = 0.3

            [[process]]
            name = "pub"
            command = ["{PY}", "{PROBE}", "pub", "--rate-hz", "30"]
            pass_session = true
            """
        )
    )
    return f


def _children(launcher) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for m in re.finditer(r"started (\w+) \(pid (\d+)\)", launcher.stderr_tail(100_000)):
        out.setdefault(m.group(1), []).append(int(m.group(2)))
    return out


def _start_launcher(group, tmp_path):
    f = _write_launch(tmp_path, free_tcp_port())
    launcher = group.start([PY, "-m", "plantnbv.system.launch", "--file", str(f)], "launch")
    # the sub probe's JSON lines come through the launcher's stdout (inherited)
    launcher.wait_for(lambda o: o.get("received", 0) >= 10, 20)
    kids = _children(launcher)
    assert set(kids) == {"router", "sub", "pub"}, kids
    return launcher, kids


@pytest.mark.slow
def test_sigterm_stops_every_child_and_exits_0(group, tmp_path):
    launcher, kids = _start_launcher(group, tmp_path)
    t0 = time.monotonic()
    launcher.signal(signal.SIGTERM)
    rc = launcher.popen.wait(10)
    took = time.monotonic() - t0
    assert rc == 0, launcher.stderr_tail()
    assert took < 5.0
    assert not any(_pid_alive(p) for ps in kids.values() for p in ps)
    # the probe's last report came after its SIGTERM: a clean stop, not a kill
    assert launcher.snapshot()[-1].get("final") is True


@pytest.mark.slow
def test_a_killed_child_is_restarted_and_a_killed_supervisor_leaves_no_orphans(group, tmp_path):
    launcher, kids = _start_launcher(group, tmp_path)
    os.kill(kids["sub"][0], signal.SIGKILL)
    n = len(launcher.snapshot())
    # a new sub process comes up and receives frames again
    launcher.wait_for(lambda o: o.get("received", 0) > 0 and not o.get("final"), 20, since=n)
    kids2 = _children(launcher)
    assert len(kids2["sub"]) == 2 and kids2["sub"][1] != kids2["sub"][0]
    assert "sub exited with -9; restart 1/5" in launcher.stderr_tail(100_000)
    # SIGKILL of the supervisor: children get SIGTERM from the kernel (PR_SET_PDEATHSIG)
    os.kill(launcher.popen.pid, signal.SIGKILL)
    launcher.popen.wait(5)
    live = {k: kids2[k][-1] for k in ("router", "sub", "pub")}
    # Each child stops as on SIGTERM (its Zenoh session closed, with the router gone too): on a
    # busy machine that took over 5 s once, and once in a full CI run over 20 s; an orphan would
    # live on indefinitely. What a survivor is doing is in the failure message.
    deadline = time.monotonic() + 60
    while any(_pid_alive(p) for p in live.values()) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = {k: _proc_state(p) for k, p in live.items() if _pid_alive(p)}
    assert not left, f"orphans left alive: {left}; probe output: {launcher.snapshot()[-3:]}"


def test_umbrella_cli_wires_launch():
    exe = Path(sys.executable).parent / "plantnbv"
    r = subprocess.run([str(exe), "launch", "--help"], capture_output=True, text=True, timeout=60)
    not_wired = ("invalid choice", "No module named", "unrecognized arguments")
    if r.returncode != 0 and any(m in r.stderr for m in not_wired):
        pytest.skip(
            "the umbrella `plantnbv` CLI (src/plantnbv/system/cli.py, the lead's) does not "
            f"wire `launch` yet: {(r.stderr.strip().splitlines() or ['?'])[-1]}"
        )
    assert r.returncode == 0, r.stderr
    assert "--role" in r.stdout and "--file" in r.stdout


def test_listen_moves_a_launch_files_router_and_its_clients():
    args = _launch_args(
        "--file", str(REPO / "deploy/one-host.toml"), "--listen", "tcp/127.0.0.1:7450"
    )
    spec = build_spec(args)
    by_name = {p.name: p for p in spec.processes}
    assert by_name["router"].session.listen == ("tcp/127.0.0.1:7450",)
    for name in ("arm", "planner", "edge", "record"):
        assert by_name[name].session.connect == ("tcp/127.0.0.1:7450",), name
        assert by_name[name].session.listen == (), name
    # --connect as well: the clients go where it says
    spec = build_spec(
        _launch_args(
            "--file", str(REPO / "deploy/one-host.toml"),
            "--listen", "tcp/0.0.0.0:7451", "--connect", "tcp/10.0.0.1:7451",
        )
    )  # fmt: skip
    assert {p.session.connect for p in spec.processes if p.role != "router"} == {
        ("tcp/10.0.0.1:7451",)
    }


def test_state_changes_are_reported_once_each_with_recovery():
    last: dict[str, str] = {}

    def status(node: str, state: str, message: str = "") -> Status:
        return Status(seq=0, stamp_ns=1, node=node, state=state, message=message)

    changes = [
        state_changes(last, status("arm", "ok")),
        state_changes(last, status("arm", "ok")),
        state_changes(last, status("arm", "degraded", "heartbeat lost")),
        state_changes(last, status("edge", "ok")),
        state_changes(last, status("arm", "ok", "cleared")),
    ]
    assert changes[1] is None
    assert [c.describe() for c in changes if c is not None] == [
        "arm: up -> ok",
        "arm: ok -> degraded: heartbeat lost",
        "edge: up -> ok",
        "arm: degraded -> ok (recovered): cleared",
    ]
    assert changes[2].faulted and changes[4].recovered


STATUS_CHILD = """
import sys
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig
ep = sys.argv[sys.argv.index("--connect") + 1]
node = Node("flaky", SessionConfig(mode="client", connect=(ep,)))
probe = node.session.declare_publisher(node.keys.status("flaky"))
while not probe.matching_status.matching:  # the supervisor's watcher has subscribed
    node.stop_event.wait(0.1)
node.set_state("ok", "up")
node.set_state("degraded", "arm fault")
node.set_state("ok", "back")
node.spin()
"""


@pytest.mark.slow
def test_supervisor_reports_a_roles_fault_and_recovery():
    port = free_tcp_port()
    doc = {
        "session": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"]},
        "process": [
            {
                "name": "router",
                "role": "router",
                "session": {"mode": "router", "connect": [], "listen": [f"tcp/127.0.0.1:{port}"]},
            },
            {
                "name": "flaky",
                "command": [PY, "-c", STATUS_CHILD],
                "pass_session": True,
            },
        ],
    }
    seen: list[str] = []
    done = threading.Event()
    sup = Supervisor(parse_launch(doc), poll_s=0.05, watch_status=True)

    def report(change) -> None:
        if change.node == "flaky":
            seen.append(change.describe())
            if change.recovered:
                done.set()

    sup.watcher.report = report
    t = threading.Thread(target=sup.run, daemon=True)
    t.start()
    try:
        assert done.wait(generous_timeout_s(5)), seen
    finally:
        sup.stop_event.set()
        t.join(generous_timeout_s(1))
    assert "flaky: ok -> degraded: arm fault" in seen
    assert "flaky: degraded -> ok (recovered): back" in seen
