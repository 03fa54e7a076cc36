"""Start, watch, restart and stop the processes of one host.

Behaviour (docs/deploy.md):

- Children start in the launch order, each in its own process group (a terminal's Ctrl-C goes
  to the supervisor only, which then stops everyone in order), with ``PR_SET_PDEATHSIG`` so a
  supervisor killed with SIGKILL does not leave orphans behind (Linux).
- A child that exits is restarted according to its policy (``never``, ``on-failure``,
  ``always``) after ``restart_delay_s``; more than ``max_restarts`` restarts inside
  ``restart_window_s`` and it is given up. A ``required`` child that is given up (or ends
  without a restart) stops the whole launch with exit code 1.
- With ``watch_status``, each role's state changes (fault, degraded, recovered) are reported
  from the roles' Status messages.
- SIGINT/SIGTERM: every child gets SIGTERM in reverse order, then SIGKILL after its
  ``stop_timeout_s``. The launch ends when no child is running or pending a restart; the exit
  code is 0 when the stop was requested or every child ended with 0, else 1.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from plantnbv.system.deploy.process import ChildProcess
from plantnbv.system.deploy.spec import LaunchSpec, ProcessSpec
from plantnbv.system.deploy.watch import StatusWatcher

log = logging.getLogger("plantnbv.launch")


@dataclass
class _Child:
    spec: ProcessSpec
    proc: ChildProcess | None = None
    restarts: deque[float] = field(default_factory=deque)  # monotonic times of restarts
    next_start: float | None = None  # monotonic time of a pending (re)start
    given_up: bool = False
    last_rc: int | None = None
    starts: int = 0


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
        watch_status: report the roles' state changes from their Status messages
            (:class:`~plantnbv.system.deploy.watch.StatusWatcher`).
    """

    def __init__(self, spec: LaunchSpec, poll_s: float = 0.1, watch_status: bool = False) -> None:
        self.spec = spec
        self.watcher = StatusWatcher(spec) if watch_status else None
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
        c.proc = ChildProcess(
            argv, c.spec.name, env=dict(c.spec.env), log_path=c.spec.log_file, append_log=True
        )
        c.starts += 1
        c.next_start = None
        self._event(c.spec.name, "start", c.proc.pid)
        log.info("started %s (pid %d): %s", c.spec.name, c.proc.pid, " ".join(argv))

    def _on_exit(self, c: _Child, rc: int) -> None:
        c.last_rc = rc
        pid = c.proc.pid if c.proc else None
        if c.proc is not None:
            c.proc.close_log()
        c.proc = None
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

    def stop_all(self) -> None:
        """SIGTERM every running child in reverse order; SIGKILL after its grace period."""
        self.stop_event.set()
        for c in reversed(self.children):
            c.next_start = None
            if c.proc is None:
                continue
            c.proc.signal(signal.SIGTERM)
            self._event(c.spec.name, "stop", c.proc.pid)
        for c in reversed(self.children):
            if c.proc is None:
                continue
            try:
                rc = c.proc.wait(timeout_s=c.spec.stop_timeout_s)
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s ignored SIGTERM for %.1f s: SIGKILL", c.spec.name, c.spec.stop_timeout_s
                )
                rc = c.proc.stop(timeout_s=0.0)
                self._event(c.spec.name, "killed", c.proc.pid, rc)
            self._on_exit(c, rc)

    # --- public --------------------------------------------------------------------------------

    def pid(self, name: str) -> int | None:
        """The running pid of child ``name`` (None when not running)."""
        for c in self.children:
            if c.spec.name == name and c.proc is not None and c.proc.alive():
                return c.proc.pid
        return None

    def install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum: int, _frame: object) -> None:
            log.info("received %s: stopping all children", signal.Signals(signum).name)
            self.stop_event.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self) -> int:
        """Start everything, supervise until stopped or done; returns the exit code."""
        self.install_signal_handlers()
        if self.watcher is not None:
            self.watcher.start()
        try:
            for c in self.children:
                if self.stop_event.wait(c.spec.start_delay_s):
                    break
                self._start(c)
            while not self.stop_event.is_set():
                now = time.monotonic()
                active = False
                for c in self.children:
                    if c.proc is not None:
                        rc = c.proc.poll()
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
            if self.watcher is not None:
                self.watcher.close()
        if self._failed_required is not None:
            return 1
        if requested:
            return 0
        return 0 if all(c.last_rc in (0, None) and not c.given_up for c in self.children) else 1
