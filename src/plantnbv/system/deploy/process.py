"""One child process, the way every plantnbv supervisor runs one (launch, demo, tests).

A :class:`ChildProcess` starts in its own process group (a terminal's Ctrl-C goes to the
supervisor only, which then stops its children in order) with ``PR_SET_PDEATHSIG`` (Linux: a
supervisor killed with SIGKILL takes its children with it), writes its output to a log file or
inherits the supervisor's, and stops with SIGTERM to its group, a grace period, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from plantnbv.system.deploy.errors import DeployError

_PR_SET_PDEATHSIG = 1


def _libc_prctl() -> Callable[..., int] | None:
    """``prctl`` from the C library, resolved in the supervisor, not in a forked child: between
    fork and exec only the forking thread exists, and loading a library there (``dlopen``) can
    find a lock held by another thread of the supervisor (Zenoh's, the status watcher's)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl()


def _child_setup(parent_pid: int) -> None:  # runs in the child between fork and exec
    if _PRCTL is None:
        return
    with contextlib.suppress(Exception):
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent_pid:  # the supervisor died before the request took effect
        os._exit(1)


def terminate(
    popen: subprocess.Popen[Any],
    send: Callable[[int], None],
    timeout_s: float,
    kill_wait_s: float | None = None,
) -> bool:
    """SIGTERM through ``send``, up to ``timeout_s`` of grace, then SIGKILL.

    Args:
        popen: the child.
        send: sends a signal to the child (or its process group).
        timeout_s: grace after SIGTERM [s].
        kill_wait_s: how long to wait after SIGKILL [s] (None: until it exits).

    Returns:
        True when the child had to be killed.
    """
    if popen.poll() is not None:
        return False
    send(signal.SIGTERM)
    try:
        popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        send(signal.SIGKILL)
        popen.wait(kill_wait_s)
        return True
    return False


class ChildProcess:
    """A started child process.

    Args:
        argv: the command line.
        name: what the process is called in messages.
        env: variables added to the supervisor's environment.
        log_path: where its stdout and stderr go (None: the supervisor's own).
        append_log: append to ``log_path`` instead of truncating it (a restarted process).

    Raises:
        DeployError: the program cannot be started.
    """

    def __init__(
        self,
        argv: list[str],
        name: str,
        env: dict[str, str] | None = None,
        log_path: str | Path | None = None,
        append_log: bool = False,
    ) -> None:
        self.argv = list(argv)
        self.name = name
        self.log_path = Path(log_path) if log_path is not None else None
        self.killed = False  # stop() had to SIGKILL it
        self._log: IO[bytes] | None = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "ab" if append_log else "wb")  # noqa: SIM115 - closed in stop()
        try:
            self.popen = subprocess.Popen(
                self.argv,
                env={**os.environ, **(env or {})},
                stdout=self._log,
                stderr=subprocess.STDOUT if self._log is not None else None,
                start_new_session=True,
                preexec_fn=functools.partial(_child_setup, os.getpid()),
            )
        except OSError as exc:
            self.close_log()
            raise DeployError(f"process {name!r}: cannot start {self.argv[0]!r}: {exc}") from None

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    def poll(self) -> int | None:
        """The exit code, or None while it runs."""
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (to the child alone if that fails)."""
        if self.popen.poll() is not None:
            return
        try:
            os.killpg(self.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(sig)

    def wait(self, timeout_s: float | None = None) -> int:
        """Wait for the exit code (``subprocess.TimeoutExpired`` after ``timeout_s``)."""
        return self.popen.wait(timeout_s)

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, up to ``timeout_s`` of grace, then SIGKILL (:attr:`killed`); closes the log.

        Returns:
            The exit code.
        """
        if terminate(self.popen, self.signal, timeout_s):
            self.killed = True
        self.close_log()
        return int(self.popen.returncode)

    def close_log(self) -> None:
        if self._log is not None:
            with contextlib.suppress(OSError):
                self._log.close()
            self._log = None

    def output(self) -> str:
        """Everything it wrote to its log so far ("" without a log file)."""
        if self.log_path is None:
            return ""
        if self._log is not None:
            with contextlib.suppress(OSError, ValueError):
                self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 15, prefix: str = "    | ") -> str:
        """The last ``n`` lines of its log, indented."""
        return "\n".join(prefix + ln for ln in self.output().splitlines()[-n:])
