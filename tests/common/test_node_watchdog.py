"""The stop watchdog: a node whose main thread cannot finish stopping still exits."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from helpers.timing import generous_timeout_s

_CHILD = textwrap.dedent(
    """
    import logging, signal, threading
    from plantnbv.common import node
    node._arm_stop_watchdog(logging.getLogger("t"), grace_s={grace})
    signal.signal(signal.SIGTERM, lambda *_: None)  # the stop is asked for and never finishes
    print("ready", flush=True)
    lock = threading.Lock()
    lock.acquire()
    lock.acquire({second})
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals as on Linux")
def test_a_main_thread_stuck_after_sigterm_exits_after_the_grace():
    p = subprocess.Popen(
        [sys.executable, "-c", _CHILD.format(grace=0.5, second="")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    p.send_signal(signal.SIGTERM)
    rc = p.wait(generous_timeout_s(20))
    assert rc == 128 + signal.SIGTERM
    assert p.stderr is not None and "still stopping" in p.stderr.read()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals as on Linux")
def test_without_a_stop_signal_the_watchdog_does_nothing():
    # the same child, no signal: it ends on its own (the second acquire times out), exit code 0
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-c", _CHILD.format(grace=0.2, second="timeout=1.0")],
        capture_output=True,
        text=True,
        timeout=generous_timeout_s(30),
    )
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 >= 1.0
