"""Time limits for tests that must pass on a busy machine (load far above the core count)."""

from __future__ import annotations

import os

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


def load_factor() -> float:
    """How many runnable tasks share each core now (1-min load average / cores), at least 1."""
    return max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))


def hang_timeout_s(idle_s: float) -> float:
    """A hang check for work that takes at most ``idle_s`` on an idle machine, stretched by the load.

    Args:
        idle_s: the generous bound on an idle machine [s].
    """
    return idle_s * load_factor()
