"""Helpers of the deployment tests: network-namespace labs and child processes with JSON output.

A :class:`NetnsLab` builds one router namespace and one namespace per host, each host joined to
the router namespace by its own veth pair (host ``i``: ``198.18.i.2/24`` ↔ router side
``198.18.i.1/24``, from the 198.18.0.0/15 benchmarking range of RFC 2544/RFC 5735), with no
default route anywhere: hosts reach nothing but the router's address on their own link, so all
Zenoh traffic goes through the router and no packet can leave the lab.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from helpers.timing import hang_timeout_s
from plantnbv.system.deploy.process import terminate

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
PROBE = str(Path(__file__).with_name("deploy_probe.py"))
ROLE_SCRIPTS = {
    "edge": "plantnbv-edge",
    "planner": "plantnbv-planner",
    "arm": "plantnbv-arm",
    "record": "plantnbv-record",
}


def role_missing(role: str) -> str | None:
    """Why a role's process cannot be used in a test (None: it can).

    A role is usable when its console script exists and ``SCRIPT run --help`` (``--help`` for
    record) exits 0, i.e. the role's ``run`` subcommand has been built.
    """
    script = ROLE_SCRIPTS[role]
    path = BIN / script
    if not path.exists():
        return f"console script {script} is not installed in {BIN}"
    cmd = [str(path), "--help"] if role == "record" else [str(path), "run", "--help"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        return f"`{' '.join(cmd[1:]) or '--help'}` of {script} fails (role not built yet): {last}"
    return None


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is missing"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    name = f"pnbvprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {r.stderr.strip()}")


class JsonProc:
    """A child process whose stdout JSON lines are collected in :attr:`lines` by a thread."""

    def __init__(self, argv: list[str], name: str, log_dir: Path, env: dict | None = None):
        self.name = name
        self.argv = argv
        self.lines: list[dict] = []
        self.cond = threading.Condition()
        self.stderr_path = log_dir / f"{name}-{uuid.uuid4().hex[:6]}.stderr"
        self._err = open(self.stderr_path, "wb")  # noqa: SIM115
        self.popen = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=self._err,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            start_new_session=True,
        )
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for raw in self.popen.stdout:
            try:
                obj = json.loads(raw)
            except ValueError:
                continue
            with self.cond:
                self.lines.append(obj)
                self.cond.notify_all()

    def wait_for(self, pred: Callable[[dict], bool], timeout_s: float, since: int = 0) -> dict:
        """The first line (from index ``since``) matching ``pred``; AssertionError on timeout.

        ``timeout_s`` is the bound on an idle machine; it stretches with the load (a hang check).
        """
        timeout_s = hang_timeout_s(timeout_s)
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                for obj in self.lines[since:]:
                    if pred(obj):
                        return obj
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"{self.name}: no matching line in {timeout_s} s; last lines "
                        f"{self.lines[-3:]}; stderr tail: {self.stderr_tail()}"
                    )
                self.cond.wait(min(left, 0.2))

    def snapshot(self) -> list[dict]:
        with self.cond:
            return list(self.lines)

    def stderr_tail(self, n: int = 1500) -> str:
        with contextlib.suppress(Exception):
            self._err.flush()
            return self.stderr_path.read_text(errors="replace")[-n:]
        return ""

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
        terminate(self.popen, self.signal, timeout_s, kill_wait_s=5)
        self._t.join(2)
        with contextlib.suppress(Exception):
            self._err.close()
        return self.popen.returncode


class ProcGroup:
    """Children of one test, all stopped at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[JsonProc] = []

    def start(self, argv: list[str], name: str, env: dict | None = None) -> JsonProc:
        p = JsonProc(argv, name, self.log_dir, env)
        self.procs.append(p)
        return p

    def probe(self, *args: str, name: str, prefix: list[str] | None = None) -> JsonProc:
        return self.start([*(prefix or []), sys.executable, PROBE, *args], name)

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            with contextlib.suppress(Exception):
                p.stop(3.0)


class NetnsLab:
    """Router namespace + one namespace per host, joined by veth pairs (see module doc)."""

    def __init__(self, hosts: tuple[str, ...], log_dir: Path) -> None:
        tag = f"{os.getpid() % 100000}{uuid.uuid4().hex[:4]}"
        self.prefix = f"pnbv{tag}"
        self.router = f"{self.prefix}-router"
        self.hosts = {h: f"{self.prefix}-{h}" for h in hosts}
        self.index = {h: i + 1 for i, h in enumerate(hosts)}
        self.group = ProcGroup(log_dir)
        self._made: list[str] = []
        try:
            self._build()
        except Exception:
            self.close()
            raise

    def _build(self) -> None:
        for ns in (self.router, *self.hosts.values()):
            _ip("netns", "add", ns)
            self._made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for h, ns in self.hosts.items():
            i = self.index[h]
            r_if = self.router_if(h)
            _ip(
                "-n",
                self.router,
                "link",
                "add",
                r_if,
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                ns,
            )
            _ip("-n", self.router, "addr", "add", f"198.18.{i}.1/24", "dev", r_if)
            _ip("-n", ns, "addr", "add", f"198.18.{i}.2/24", "dev", "eth0")
            _ip("-n", self.router, "link", "set", r_if, "up")
            _ip("-n", ns, "link", "set", "eth0", "up")

    def router_if(self, host: str) -> str:
        return f"r{self.index[host]}"

    def router_ip(self, host: str) -> str:
        """The router's address as seen from ``host``."""
        return f"198.18.{self.index[host]}.1"

    def host_ip(self, host: str) -> str:
        return f"198.18.{self.index[host]}.2"

    def ns(self, host: str) -> str:
        return self.router if host == "router" else self.hosts[host]

    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host)]

    def start(self, host: str, argv: list[str], name: str) -> JsonProc:
        return self.group.start([*self.exec_prefix(host), *argv], name)

    def probe(self, host: str, *args: str, name: str) -> JsonProc:
        return self.group.probe(*args, name=name, prefix=self.exec_prefix(host))

    def link(self, host: str, up: bool) -> None:
        """Cut (``up=False``) or restore the link between ``host`` and the router."""
        state = "up" if up else "down"
        _ip("-n", self.router, "link", "set", self.router_if(host), state)
        _ip("-n", self.ns(host), "link", "set", "eth0", state)

    def close(self) -> None:
        self.group.stop_all()
        for ns in reversed(self._made):
            r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            for pid in r.stdout.split():
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._made.clear()
