"""The thin Zenoh shell every plantnbv process is built on.

A :class:`Node` opens the session, holds its subscribers for its lifetime (zenoh undeclares a
subscriber whose handle is dropped), publishes a :class:`~plantnbv.common.messages.Status` at
1 Hz and on change, declares a liveliness token ``plantnbv/<cell>/alive/<node>``, decodes every
incoming sample with validation (bad ones are counted, logged and skipped, never raised), and
shuts down cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.keys import Keys, from_exact_put
from plantnbv.common.messages import Message, Status
from plantnbv.common.session import SessionConfig, open_session, undeclare_all
from plantnbv.common.timeutil import now_ns

M = TypeVar("M", bound=Message)
log = logging.getLogger(__name__)


class LatestSlot:
    """Keeps only the newest item: a consumer slower than the producer skips, never queues.

    ``put`` overwrites; ``take`` waits for an item newer than the last taken one. ``skipped``
    counts items overwritten before anyone took them.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: Any = None
        self._fresh = False
        self.skipped = 0
        self.received = 0

    def put(self, item: Any) -> None:
        with self._cond:
            if self._fresh:
                self.skipped += 1
            self._item = item
            self._fresh = True
            self.received += 1
            self._cond.notify_all()

    def take(self, timeout_s: float | None = None) -> Any | None:
        """The newest item not yet taken, or None after ``timeout_s``."""
        with self._cond:
            if not self._fresh and not self._cond.wait_for(lambda: self._fresh, timeout_s):
                return None
            self._fresh = False
            return self._item

    def peek(self) -> Any | None:
        """The newest item, taken or not (None before the first)."""
        with self._cond:
            return self._item


#: After SIGTERM/SIGINT, a process whose main thread has not finished stopping by then exits.
STOP_WATCHDOG_S = 15.0
_watchdog_armed = False


def _arm_stop_watchdog(log: logging.Logger, grace_s: float = STOP_WATCHDOG_S) -> None:
    """Exit ``grace_s`` after SIGTERM/SIGINT if the process is still alive by then.

    Python runs a signal handler only when the main thread is back in the interpreter. A main
    thread blocked inside a native call (a Zenoh query or close whose peer is gone) never gets
    there, and with the supervisor dead (``PR_SET_PDEATHSIG``) nothing else would kill it. The C
    level of the signal module writes each signal's number to the wakeup file descriptor
    (:func:`signal.set_wakeup_fd`) at once; a daemon thread reads it, and ``grace_s`` later it
    ends the process with 128 + the signal (the shell's convention). A normal stop is over long
    before. Once per process; the main thread only.
    """
    global _watchdog_armed
    if _watchdog_armed or threading.current_thread() is not threading.main_thread():
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):
        os.close(r)
        os.close(w)
        return
    _watchdog_armed = True

    def watch() -> None:
        while True:
            data = os.read(r, 16)
            stops = [b for b in data if b in (signal.SIGTERM, signal.SIGINT)]
            if stops:
                time.sleep(grace_s)
                log.error(
                    "still stopping %.0f s after %s: exiting",
                    grace_s,
                    signal.Signals(stops[0]).name,
                )
                logging.shutdown()
                os._exit(128 + stops[0])

    threading.Thread(target=watch, name="stop-watchdog", daemon=True).start()


class Node:
    """Base of every plantnbv process.

    Args:
        name: node name, used in its status and liveliness keys (``edge``, ``planner``, ...).
        session: how to join the Zenoh network.
        cell: the cell prefix of every key.
        config: the node's configuration in force, published in its status.
        status_period_s: how often the status is published.
    """

    def __init__(
        self,
        name: str,
        session: SessionConfig,
        cell: str = "default",
        config: dict[str, Any] | None = None,
        status_period_s: float = 1.0,
    ) -> None:
        self.name = name
        self.keys = Keys(cell)
        self.session_config = session
        self.config = dict(config or {})
        self.status_period_s = status_period_s
        self.counters: dict[str, float] = {"bad_messages": 0}
        self.state = "starting"
        self.message = ""
        self.stop_event = threading.Event()
        self._lock = threading.Lock()
        self._handles: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._status_seq = 0
        self._last_bad_log = 0.0
        self.log = logging.getLogger(f"plantnbv.{name}")
        self.session = open_session(session)
        self._status_pub = self.session.declare_publisher(self.keys.status(name))
        self._token = self.session.liveliness().declare_token(self.keys.alive(name))

    # --- publishing ----------------------------------------------------------------------------

    def publisher(self, key: str, drop: bool = True, express: bool = False) -> Any:
        """A held publisher for ``key``. ``drop``: drop under congestion instead of blocking."""
        import zenoh

        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.DROP
                if drop
                else zenoh.CongestionControl.BLOCK,
                express=express,
            )
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, msg: Message, drop: bool = True) -> None:
        """Encode and publish ``msg`` on ``key``."""
        self.publisher(key, drop=drop).put(codec.encode(msg))

    # --- subscribing ---------------------------------------------------------------------------

    def _bad(self, key: str, exc: Exception) -> None:
        with self._lock:
            self.counters["bad_messages"] = self.counters.get("bad_messages", 0) + 1
            self.message = f"bad message on {key}: {exc}"
        now = time.monotonic()
        if now - self._last_bad_log > 1.0:  # at most one log line per second under a flood
            self._last_bad_log = now
            self.log.warning("dropped bad message on %s: %s", key, exc)

    def subscribe(
        self, key: str, msg_type: type[M] | None, callback: Callable[[M, Any], None]
    ) -> Any:
        """Subscribe with decoding: ``callback(message, sample)`` runs on zenoh's thread.

        Samples that fail to decode (or are of another type than ``msg_type``) are counted in
        ``bad_messages`` and skipped; an exception in ``callback`` is logged and counted too.
        On an exact ``key``, samples put on a wildcard key expression that covers it are
        dropped and counted in ``wildcard_puts`` (:func:`~plantnbv.common.keys.from_exact_put`).
        """

        def on_sample(sample: Any) -> None:
            k = str(sample.key_expr)
            if not from_exact_put(k, key):
                self._bad(k, MessageError(f"put on a wildcard key expression, not {key}"))
                self.count("wildcard_puts")
                return
            try:
                msg = codec.decode(sample.payload.to_bytes(), msg_type)
            except MessageError as exc:
                self._bad(k, exc)
                return
            try:
                callback(msg, sample)
            except Exception as exc:  # a node must survive its own handler's bugs
                self.count("callback_errors")
                self.log.exception("handler for %s failed: %s", k, exc)

        sub = self.session.declare_subscriber(key, on_sample)
        self._handles.append(sub)
        return sub

    def subscribe_latest(self, key: str, msg_type: type[M] | None) -> LatestSlot:
        """Subscribe keeping only the newest decoded message (``slot.take(timeout)``)."""
        slot = LatestSlot()
        self.subscribe(key, msg_type, lambda msg, _sample: slot.put(msg))
        return slot

    def hold(self, handle: Any) -> Any:
        """Keep a zenoh entity (queryable, subscriber, ...) alive for the node's lifetime."""
        self._handles.append(handle)
        return handle

    # --- status --------------------------------------------------------------------------------

    def count(self, name: str, n: float = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def set_counter(self, name: str, value: float) -> None:
        with self._lock:
            self.counters[name] = value

    def set_state(self, state: str, message: str = "", publish: bool = True) -> None:
        changed = state != self.state
        self.state, self.message = state, message or self.message
        if publish and changed:
            self.publish_status()

    def publish_status(self) -> None:
        with self._lock:
            msg = Status(
                seq=self._status_seq,
                stamp_ns=now_ns(),
                node=self.name,
                state=self.state,
                message=self.message,
                counters={k: float(v) for k, v in self.counters.items()},
                config=self.config,
            )
            self._status_seq += 1
        try:
            self._status_pub.put(codec.encode(msg))
        except Exception as exc:
            self.log.debug("status publish failed: %s", exc)

    # --- lifecycle -----------------------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM set :attr:`stop_event` (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum: int, _frame: object) -> None:
            self.log.info("received %s, stopping", signal.Signals(signum).name)
            self.stop_event.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        _arm_stop_watchdog(self.log)

    def spin(self, step: Callable[[], None] | None = None, period_s: float = 0.05) -> None:
        """Run until stopped, publishing the status every ``status_period_s``.

        Args:
            step: called back to back; it must pace itself by blocking (e.g. on
                :meth:`LatestSlot.take` with a timeout, or a camera read), since ``spin`` adds no
                wait between successful calls. After a step that raises, ``spin`` waits
                ``period_s`` before the next call.
            period_s: without ``step``, how often to wake up; with it, the back-off after an error.
        """
        self.install_signal_handlers()
        if self.state == "starting":
            self.set_state("ok")
        next_status = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now >= next_status:
                self.publish_status()
                next_status = now + self.status_period_s
            if step is not None:
                try:
                    step()
                except Exception as exc:
                    self.count("step_errors")
                    self.message = f"step failed: {exc}"
                    self.log.exception("step failed")
                    self.stop_event.wait(period_s)
            else:
                self.stop_event.wait(min(period_s, max(0.0, next_status - time.monotonic())))

    def close(self) -> None:
        """Publish a last status, undeclare everything and close the session."""
        self.stop_event.set()
        try:
            self.state = "stopping"
            self.publish_status()
        finally:
            undeclare_all(*self._handles, self._token)
            self._handles.clear()
            with contextlib.suppress(Exception):
                self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
