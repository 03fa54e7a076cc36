"""Start, watch, restart and stop the processes of one host.

Behaviour (docs/deploy.md):

- Children start in the launch order, each in its own process group (a terminal's Ctrl-C goes
  to the supervisor only, which then stops everyone in order), with ``PR_SET_PDEATHSIG`` so a
  supervisor killed with SIGKILL does not leave orphans behind (Linux).
- A child that exits is restarted according to its policy (``never``, ``on-failure``,
  ``always``) after ``restart_delay_s``; more than ``max_restarts`` restarts inside
  ``restart_window_s`` and it is given up. A ``required`` child that is given up (or ends
  without a restart) stops the whole launch with exit code 1.
- SIGINT/SIGTERM: every child gets SIGTERM in reverse order, then SIGKILL after its
  ``stop_timeout_s``. The launch ends when no child is running or pending a restart; the exit
  code is 0 when the stop was requested or every child ended with 0, else 1.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from plantnbv.system.deploy.errors import DeployError
from plantnbv.system.deploy.spec import LaunchSpec, ProcessSpec

log = logging.getLogger("plantnbv.launch")
_PR_SET_PDEATHSIG = 1


def _child_setup() -> None:  # runs in the child between fork and exec
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class _Child:
    spec: ProcessSpec
    popen: subprocess.Popen | None = None
    restarts: deque = field(default_factory=deque)  # monotonic times of restarts
    next_start: float | None = None  # monotonic time of a pending (re)start
    given_up: bool = False
    last_rc: int | None = None
    starts: int = 0
    log_handle: object | None = None


@dataclass(frozen=True)
class Event:
    """Something that happened to a child: start, exit, restart, give-up, stop."""

    t_monotonic: float
    name: str
    kind: str
    pid: int | None = None
    rc: int | None = None


class Supervisor:
    """Runs a :class:`LaunchSpec` until stopped.

    Args:
        spec: the processes to run.
        poll_s: how often children are checked [s].
    """

    def __init__(self, spec: LaunchSpec, poll_s: float = 0.1) -> None:
        self.spec = spec
        self.poll_s = poll_s
        self.children = [_Child(p) for p in spec.processes]
        self.stop_event = threading.Event()
        self.events: list[Event] = []
        self._failed_required: str | None = None

    # --- child management ------------------------------------------------------------------

    def _event(self, name: str, kind: str, pid: int | None = None, rc: int | None = None) -> None:
        self.events.append(Event(time.monotonic(), name, kind, pid, rc))

    def _start(self, c: _Child) -> None:
        argv = c.spec.argv()
        env = {**os.environ, **c.spec.env}
        out = None
        if c.spec.log_file:
            os.makedirs(os.path.dirname(os.path.abspath(c.spec.log_file)), exist_ok=True)
            c.log_handle = open(c.spec.log_file, "ab")  # noqa: SIM115 (closed at stop)
            out = c.log_handle
        try:
            c.popen = subprocess.Popen(
                argv,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT if out is not None else None,
                start_new_session=True,
                preexec_fn=_child_setup,
            )
        except OSError as exc:
            raise DeployError(f"process {c.spec.name!r}: cannot start {argv[0]!r}: {exc}") from None
        c.starts += 1
        c.next_start = None
        self._event(c.spec.name, "start", c.popen.pid)
        log.info("started %s (pid %d): %s", c.spec.name, c.popen.pid, " ".join(argv))

    def _on_exit(self, c: _Child, rc: int) -> None:
        c.last_rc = rc
        pid = c.popen.pid if c.popen else None
        c.popen = None
        self._event(c.spec.name, "exit", pid, rc)
        if self.stop_event.is_set():
            return
        policy = c.spec.restart
        want = policy == "always" or (policy == "on-failure" and rc != 0)
        now = time.monotonic()
        while c.restarts and now - c.restarts[0] > c.spec.restart_window_s:
            c.restarts.popleft()
        if want and len(c.restarts) < c.spec.max_restarts:
            c.restarts.append(now)
            c.next_start = now + c.spec.restart_delay_s
            self._event(c.spec.name, "restart", pid, rc)
            log.warning(
                "%s exited with %d; restart %d/%d in %.1f s",
                c.spec.name,
                rc,
                len(c.restarts),
                c.spec.max_restarts,
                c.spec.restart_delay_s,
            )
            return
        if want:
            c.given_up = True
            self._event(c.spec.name, "give-up", pid, rc)
            log.error("%s exited with %d too often; giving up", c.spec.name, rc)
        else:
            log.info("%s exited with %d", c.spec.name, rc)
        if c.spec.required and (c.given_up or rc != 0 or policy != "never"):
            self._failed_required = c.spec.name
            log.error("required process %s ended: stopping the launch", c.spec.name)
            self.stop_event.set()

    def _signal_child(self, c: _Child, sig: int) -> None:
        if c.popen is None or c.popen.poll() is not None:
            return
        try:
            os.killpg(c.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            with contextlib.suppress(ProcessLookupError):
                c.popen.send_signal(sig)

    def stop_all(self) -> None:
        """SIGTERM every running child in reverse order; SIGKILL after its grace period."""
        self.stop_event.set()
        for c in reversed(self.children):
            c.next_start = None
            if c.popen is None:
                continue
            self._signal_child(c, signal.SIGTERM)
            self._event(c.spec.name, "stop", c.popen.pid)
        for c in reversed(self.children):
            if c.popen is None:
                continue
            try:
                rc = c.popen.wait(timeout=c.spec.stop_timeout_s)
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s ignored SIGTERM for %.1f s: SIGKILL", c.spec.name, c.spec.stop_timeout_s
                )
                self._signal_child(c, signal.SIGKILL)
                rc = c.popen.wait()
                self._event(c.spec.name, "killed", c.popen.pid, rc)
            self._on_exit(c, rc)
        # a child's own children in its process group (e.g. a shell wrapper)
        for c in self.children:
            if c.log_handle is not None:
                with contextlib.suppress(Exception):
                    c.log_handle.close()  # type: ignore[attr-defined]
                c.log_handle = None

    # --- public --------------------------------------------------------------------------------

    def pid(self, name: str) -> int | None:
        """The running pid of child ``name`` (None when not running)."""
        for c in self.children:
            if c.spec.name == name and c.popen is not None and c.popen.poll() is None:
                return c.popen.pid
        return None

    def install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, _frame) -> None:
            log.info("received %s: stopping all children", signal.Signals(signum).name)
            self.stop_event.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self) -> int:
        """Start everything, supervise until stopped or done; returns the exit code."""
        self.install_signal_handlers()
        try:
            for c in self.children:
                if self.stop_event.wait(c.spec.start_delay_s):
                    break
                self._start(c)
            while not self.stop_event.is_set():
                now = time.monotonic()
                active = False
                for c in self.children:
                    if c.popen is not None:
                        rc = c.popen.poll()
                        if rc is None:
                            active = True
                            continue
                        self._on_exit(c, rc)
                    if c.next_start is not None and not self.stop_event.is_set():
                        active = True
                        if now >= c.next_start:
                            self._start(c)
                if not active:
                    break
                self.stop_event.wait(self.poll_s)
        finally:
            requested = self.stop_event.is_set() and self._failed_required is None
            self.stop_all()
        if self._failed_required is not None:
            return 1
        if requested:
            return 0
        return 0 if all(c.last_rc in (0, None) and not c.given_up for c in self.children) else 1
