"""Time limits for tests that must pass on a busy machine (load far above the core count)."""

from __future__ import annotations

#: how much slower than on an idle machine a test's work may run before it counts as hung
SLOWDOWN = 30.0
#: interpreter and import start-up of a child process, loaded [s]
STARTUP_S = 60.0


def generous_timeout_s(expected_s: float) -> float:
    """A timeout for work taking ``expected_s`` on an idle machine: a hang check, not a speed test.

    Args:
        expected_s: the work's duration on an idle machine [s].
    """
    return STARTUP_S + SLOWDOWN * expected_s
