"""Keyboard control of the player when stdin is a terminal: space, ``s``, ``q``.

* space — pause / resume (the schedule resumes where it stopped, no burst of late messages);
* ``s`` — while paused, publish exactly one more message;
* ``q`` — quit.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import threading
import time


class KeyControl:
    """Reads single keys from a TTY on a daemon thread; the player calls :meth:`gate`."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdin
        self._cond = threading.Condition()
        self.paused = False
        self.quit = False
        self._steps = 0
        self._saved = None
        self._thread: threading.Thread | None = None
        self._stop = False

    @staticmethod
    def available(stream=None) -> bool:
        s = stream or sys.stdin
        try:
            return s is not None and s.isatty()
        except (ValueError, AttributeError):
            return False

    def start(self) -> KeyControl:
        import termios
        import tty

        fd = self.stream.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._read, name="keys", daemon=True)
        self._thread.start()
        print(
            "replay keys: space = pause/resume, s = step (when paused), q = quit", file=sys.stderr
        )
        return self

    def _read(self) -> None:
        fd = self.stream.fileno()
        while not self._stop:
            r, _, _ = select.select([fd], [], [], 0.2)
            if not r:
                continue
            ch = os.read(fd, 1).decode(errors="ignore")
            self.press(ch)

    def press(self, ch: str) -> None:
        """Handle one key (also used by tests)."""
        with self._cond:
            if ch == " ":
                self.paused = not self.paused
                print("paused" if self.paused else "resumed", file=sys.stderr)
            elif ch in ("s", "S") and self.paused:
                self._steps += 1
            elif ch in ("q", "Q"):
                self.quit = True
            self._cond.notify_all()

    def gate(self, stop_event: threading.Event) -> float:
        """Block while paused (until resume, a step, quit or stop); returns seconds spent."""
        t0 = time.monotonic()
        with self._cond:
            while self.paused and not self.quit and not stop_event.is_set():
                if self._steps > 0:
                    self._steps -= 1
                    break
                self._cond.wait(0.1)
        return time.monotonic() - t0

    def close(self) -> None:
        self._stop = True
        if self._saved is not None:
            import termios

            with contextlib.suppress(Exception):
                termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None
