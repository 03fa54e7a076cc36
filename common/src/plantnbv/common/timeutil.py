"""One clock per host for message stamps."""

from __future__ import annotations

import time


def now_ns() -> int:
    """Wall-clock time in integer nanoseconds (``time.time_ns``), the stamp of every message."""
    return time.time_ns()
