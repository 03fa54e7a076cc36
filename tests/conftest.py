"""Shared fixtures: loopback Zenoh endpoints and subprocess helpers for node tests."""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

import pytest
from hypothesis import settings

from plantnbv.system.deploy.process import ChildProcess

# `make test` (the README's command, and CI's) runs the property tests on a fixed seed so a red
# run reproduces; `HYPOTHESIS_PROFILE=explore make test` draws new examples to keep searching.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the planner's kernels once (or load them from the disk cache) before any test:
    the node processes the tests start then load them instead of compiling on a deadline."""
    from plantnbv.planner import kernels

    kernels.warm()


REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def console_script(name: str) -> str:
    """Path of an installed console script (next to the running interpreter)."""
    path = BIN / name
    if path.exists():
        return str(path)
    found = shutil.which(name)
    if not found:
        pytest.fail(f"console script {name!r} is not installed; run `make dev`")
    return found


@pytest.fixture
def free_port() -> int:
    from plantnbv.common.session import free_tcp_port

    return free_tcp_port()


class Proc(ChildProcess):
    """A child process whose output goes to a log file; terminated at teardown."""

    def __init__(self, args: list[str], log_path: Path, env: dict | None = None) -> None:
        super().__init__(args, Path(args[0]).name, env=env, log_path=log_path)
        self.args = args


@pytest.fixture
def spawn(tmp_path):
    """Start console scripts as separate processes; all are stopped at teardown."""
    procs: list[Proc] = []

    def _spawn(*args: str, name: str | None = None, env: dict | None = None) -> Proc:
        exe = console_script(args[0])
        log = tmp_path / f"{name or Path(args[0]).name}-{len(procs)}.log"
        p = Proc([exe, *args[1:]], log, env)
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()


def wait_for(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


class FakeTime:
    """A stand-in for the ``time`` module whose clock moves only when code sleeps.

    Timing logic (pacers, replay schedules) is tested against it deterministically, so that the
    tests assert the schedule a component asks for, not how loaded the machine is. ``work(s)``
    models time spent computing between calls. Anything else falls through to ``time``.
    """

    def __init__(self, start_s: float = 1000.0) -> None:
        self.now_s = start_s
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.now_s

    def perf_counter(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("sleep length must be non-negative")
        self.sleeps.append(seconds)
        self.now_s += seconds

    def work(self, seconds: float) -> None:
        self.now_s += seconds

    def __getattr__(self, name: str):
        return getattr(time, name)


@pytest.fixture
def fake_time(monkeypatch):
    """``fake_time(module, ...)`` replaces those modules' ``time`` with one :class:`FakeTime`."""

    def _install(*modules) -> FakeTime:
        ft = FakeTime()
        for m in modules:
            monkeypatch.setattr(m, "time", ft)
        return ft

    return _install
