"""One fixed-rate loop helper for every periodic thread (state publishers, setpoint streamers, sims).

A :class:`Rate` keeps an absolute schedule ``t0 + k·period``: a tick that runs late does not push
the later ticks back (no drift), and a loop that falls more than ``max_lag_s`` behind (a loaded
machine, a debugger) skips the missed ticks and restarts its schedule from now instead of running
a burst of catch-up ticks. The clock and the wait are injectable, so a loop is tested on a fake
clock without sleeping.

Typical use::

    rate = Rate(100.0, stop_event=node.stop_event)
    while rate.sleep():
        publish_state()

or :func:`run_at_rate` for the same loop around one callable.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from plantnbv.common.errors import ConfigError


class Rate:
    """Paces a loop at a fixed rate on an absolute schedule.

    Args:
        rate_hz: ticks per second (> 0, finite).
        stop_event: when set, :meth:`sleep` returns False at once (also wakes a sleep early).
        clock: monotonic clock in seconds (injectable for tests).
        wait: ``wait(delay_s) -> bool`` blocks up to ``delay_s`` and returns True when the loop
            must stop; default ``stop_event.wait`` (or ``time.sleep`` without an event). A fake
            clock's ``wait`` advances the clock instead of sleeping.
        max_lag_s: when a tick is due more than this long ago, the schedule restarts from now
            (counted in :attr:`resyncs`) [s].

    Attributes:
        ticks: number of completed :meth:`sleep` calls that returned True.
        resyncs: times the schedule was restarted after falling behind.
        max_late_s: the largest lateness of a tick seen so far [s].
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        stop_event: threading.Event | None = None,
        clock: Callable[[], float] = time.monotonic,
        wait: Callable[[float], bool] | None = None,
        max_lag_s: float = 0.1,
    ) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"rate_hz must be a finite number > 0 [Hz], got {rate_hz!r}")
        if not (isinstance(max_lag_s, int | float) and max_lag_s >= 0):
            raise ConfigError(f"max_lag_s must be >= 0 [s], got {max_lag_s!r}")
        self.period_s = 1.0 / float(rate_hz)
        self.stop_event = stop_event
        self.clock = clock
        self.max_lag_s = float(max_lag_s)
        self._wait = wait if wait is not None else self._default_wait
        self._next = clock() + self.period_s
        self.ticks = 0
        self.resyncs = 0
        self.max_late_s = 0.0

    def _default_wait(self, delay_s: float) -> bool:
        if self.stop_event is not None:
            return self.stop_event.wait(delay_s)
        time.sleep(delay_s)
        return False

    def _stopped(self) -> bool:
        return self.stop_event is not None and self.stop_event.is_set()

    def reset(self) -> None:
        """Restart the schedule: the next tick is one period from now."""
        self._next = self.clock() + self.period_s

    @property
    def next_tick_s(self) -> float:
        """Clock time of the next scheduled tick [s]."""
        return self._next

    def sleep(self) -> bool:
        """Block until the next tick.

        Returns:
            True when the loop should run its next iteration, False when it must stop.
        """
        if self._stopped():
            return False
        now = self.clock()
        delay = self._next - now
        if delay > 0:
            if self._wait(delay) or self._stopped():
                return False
        else:
            late = -delay
            self.max_late_s = max(self.max_late_s, late)
            if late > self.max_lag_s:
                self.resyncs += 1
                self._next = now
        self._next += self.period_s
        self.ticks += 1
        return True


def run_at_rate(
    step: Callable[[], None],
    rate_hz: float,
    stop_event: threading.Event,
    *,
    on_error: Callable[[Exception], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    wait: Callable[[float], bool] | None = None,
    max_lag_s: float = 0.1,
) -> Rate:
    """Call ``step()`` once per tick until ``stop_event`` is set.

    The first call happens at once, then one per period on an absolute schedule (see
    :class:`Rate`).

    Args:
        step: the loop body.
        rate_hz: calls per second.
        stop_event: stops the loop.
        on_error: called with an exception ``step`` raised; the loop goes on. Without it the
            exception propagates and ends the loop.
        clock, wait, max_lag_s: as for :class:`Rate`.

    Returns:
        The :class:`Rate` (its counters), once the loop has stopped.
    """
    rate = Rate(rate_hz, stop_event=stop_event, clock=clock, wait=wait, max_lag_s=max_lag_s)
    while not stop_event.is_set():
        try:
            step()
        except Exception as exc:
            if on_error is None:
                raise
            on_error(exc)
        if not rate.sleep():
            break
    return rate


class Worker:
    """One restartable daemon thread and its stop event (drivers' loops and watchdogs).

    Args:
        target: the loop; it runs until :attr:`stop_event` is set (it must watch it).
        name: the thread's name.
    """

    def __init__(self, target: Callable[[], None], name: str) -> None:
        self.target = target
        self.name = name
        self.stop_event = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        """Start the thread (nothing when it runs already)."""
        if self._thread is not None:
            return
        self.stop_event.clear()
        self._thread = threading.Thread(target=self.target, name=self.name, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Set the stop event and join the thread (up to ``timeout_s``)."""
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None
