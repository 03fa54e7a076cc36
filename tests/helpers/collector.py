"""One message collector for the tests: decoded messages per key, and a condition to wait on."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from plantnbv.common import codec
from plantnbv.common.messages import Message


class Collector:
    """Subscribes ``session`` to some keys and keeps every decoded message, in arrival order.

    Args:
        session: an open zenoh session.
        **streams: ``name=(key, message_type)``; ``message_type`` None decodes any message.

    Attributes:
        errors: exceptions of samples that did not decode (a test usually asserts it empty).
    """

    def __init__(self, session: Any, **streams: tuple[str, type[Message] | None]) -> None:
        self.session = session
        self.errors: list[Exception] = []
        self._items: dict[str, list[tuple[float, Any]]] = {name: [] for name in streams}
        self._cond = threading.Condition()
        self._subs = [
            session.declare_subscriber(key, self._handler(name, cls))
            for name, (key, cls) in streams.items()
        ]

    def _handler(self, name: str, cls: type[Message] | None) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            t = time.monotonic()
            try:
                msg = codec.decode(sample.payload.to_bytes(), cls)
            except Exception as exc:  # kept for the test to assert on
                with self._cond:
                    self.errors.append(exc)
                    self._cond.notify_all()
                return
            with self._cond:
                self._items[name].append((t, msg))
                self._cond.notify_all()

        return on_sample

    def __getitem__(self, name: str) -> list[Any]:
        """A copy of the messages received on stream ``name``."""
        with self._cond:
            return [m for _, m in self._items[name]]

    def timed(self, name: str) -> list[tuple[float, Any]]:
        """(monotonic receive time, message) of stream ``name``."""
        with self._cond:
            return list(self._items[name])

    def count(self, name: str) -> int:
        with self._cond:
            return len(self._items[name])

    def last(self, name: str) -> Any | None:
        with self._cond:
            items = self._items[name]
            return items[-1][1] if items else None

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Block until ``predicate()`` holds (re-checked on every message) or ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.5))  # also re-check state the messages don't carry
            return True

    def wait_count(self, name: str, n: int, timeout_s: float) -> None:
        """Block until stream ``name`` holds ``n`` messages; AssertionError after ``timeout_s``."""
        if not self.wait(lambda: len(self._items[name]) >= n, timeout_s):
            raise AssertionError(f"only {self.count(name)} {name} within {timeout_s} s, not {n}")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
