"""A recorded session's frames as an edge camera source (``--camera replay --file F.mcap``).

Reads the raw Frame channels of an MCAP recording (channels whose topic ends with
``/camera/frame``; payload = the msgpack bytes of :class:`plantnbv.common.messages.Frame`, decoded
by :func:`plantnbv.common.codec.decode`) with the ``mcap`` package's streaming reader, in file
order. Timing: the original spacing of the frames' log times (``fast=False``) or as fast as the
consumer reads (``fast=True``). A damaged message is counted in :attr:`ReplayCamera.bad_messages`
and skipped; a file cut short (a killed recorder) ends the stream where it breaks.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import Frame, PixelFlag
from plantnbv.edge.camera import CameraFrame, TofCamera, distortion5
from plantnbv.edge.errors import CameraError, EndOfStreamError

log = logging.getLogger(__name__)

FRAME_TOPIC_SUFFIX = "/camera/frame"


class ReplayCamera(TofCamera):
    """Frames from an MCAP recording.

    Args:
        file: path of the ``.mcap`` recording.
        fast: ignore the recorded timing and deliver frames as fast as they are read.
        loop: start again at the end instead of raising ``EndOfStreamError``.
        topic_suffix: which channels hold frames (default ``/camera/frame``, any cell).
        rate_scale: replay speed factor when not ``fast`` (2.0 = twice as fast).
        camera_id: overrides the recorded camera id when given.
    """

    kind = "replay"

    def __init__(
        self,
        file: str | Path,
        fast: bool = False,
        loop: bool = False,
        topic_suffix: str = FRAME_TOPIC_SUFFIX,
        rate_scale: float = 1.0,
        camera_id: str | None = None,
    ) -> None:
        super().__init__()
        self.path = Path(file)
        self.fast = bool(fast)
        self.loop = bool(loop)
        self.topic_suffix = topic_suffix
        if not rate_scale > 0:
            raise CameraError(f"rate_scale must be > 0, got {rate_scale}")
        self.rate_scale = float(rate_scale)
        self.camera_id = camera_id
        self.bad_messages = 0
        self.frames_read = 0
        self._stream = None
        self._iter: Iterator[tuple[int, bytes]] | None = None
        self._t0_log: int | None = None
        self._t0_wall: float | None = None
        self._rate_est: float | None = None
        self._pending: tuple[int, Frame] | None = None  # decoded, waiting for its due time

    @property
    def rate_hz(self) -> float:
        """0 when ``fast``; else the recorded frame rate (estimated from the first frames)."""
        if self.fast:
            return 0.0
        return self._rate_est or 0.0

    def _open(self) -> None:
        from mcap.reader import NonSeekingReader

        if not self.path.is_file():
            raise CameraError(f"replay file {str(self.path)!r} does not exist")
        self._stream = open(self.path, "rb")  # noqa: SIM115 - closed in _close
        try:
            reader = NonSeekingReader(self._stream, validate_crcs=True)
            self._iter = self._messages(reader)
        except Exception as exc:
            self._stream.close()
            raise CameraError(f"{self.path} is not a readable MCAP file: {exc}") from None
        self._t0_log = self._t0_wall = None
        self._pending = None

    def _messages(self, reader) -> Iterator[tuple[int, bytes]]:
        try:
            for _schema, channel, message in reader.iter_messages():
                if channel.topic.endswith(self.topic_suffix):
                    yield int(message.log_time), bytes(message.data)
        except Exception as exc:  # truncated or damaged file: end of stream
            log.warning("replay of %s stopped at a damaged record: %s", self.path, exc)

    def _connect(self) -> None:
        self._open()
        self._estimate_rate()

    def _estimate_rate(self) -> None:
        from mcap.reader import NonSeekingReader

        times: list[int] = []
        try:
            with open(self.path, "rb") as f:
                for _s, channel, message in NonSeekingReader(f).iter_messages():
                    if channel.topic.endswith(self.topic_suffix):
                        times.append(int(message.log_time))
                        if len(times) >= 31:
                            break
        except Exception:
            pass
        if len(times) >= 2:
            dt = np.median(np.diff(times)) / 1e9
            if dt > 0:
                self._rate_est = float(self.rate_scale / dt)
        if not times:
            raise CameraError(
                f"{self.path} holds no frame channel (no topic ending in {self.topic_suffix!r})"
            )

    def _close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        self._iter = None

    def _next_message(self) -> tuple[int, bytes]:
        while True:
            assert self._iter is not None
            item = next(self._iter, None)
            if item is not None:
                return item
            if not self.loop or self.frames_read == 0:
                raise EndOfStreamError(f"end of recording {self.path} ({self.frames_read} frames)")
            self._close()
            self._open()

    def _read(self, timeout_s: float) -> CameraFrame:
        from plantnbv.edge.errors import CameraTimeoutError

        if self._pending is None:
            while True:
                log_time, data = self._next_message()
                try:
                    msg = codec.decode(data, Frame)
                except MessageError as exc:
                    self.bad_messages += 1
                    log.warning("skipping a bad frame in %s: %s", self.path, exc)
                    continue
                break
            self._pending = (log_time, msg)
        log_time, msg = self._pending
        if not self.fast and not self._wait_until(log_time, timeout_s):
            raise CameraTimeoutError(f"next recorded frame is not due within {timeout_s} s")
        self._pending = None
        self.frames_read += 1
        return frame_from_message(msg, camera_id=self.camera_id)

    def _wait_until(self, log_time: int, timeout_s: float) -> bool:
        """Sleep until the frame is due by the recorded timing; False if not due within timeout."""
        now = time.monotonic()
        if self._t0_log is None or log_time < self._t0_log:
            self._t0_log, self._t0_wall = log_time, now
            return True
        due = self._t0_wall + (log_time - self._t0_log) / 1e9 / self.rate_scale
        if due - now > timeout_s:
            time.sleep(max(0.0, timeout_s))
            return False
        if due > now:
            time.sleep(due - now)
        return True

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "file": str(self.path),
            "fast": self.fast,
            "loop": self.loop,
            "rate_hz": self.rate_hz,
        }


def frame_from_message(msg: Frame, camera_id: str | None = None) -> CameraFrame:
    """A :class:`CameraFrame` from a recorded :class:`Frame` (flags are recomputed downstream;
    the recorded SATURATED flags are kept as the saturation mask)."""
    sat = (np.asarray(msg.flags) & PixelFlag.SATURATED) > 0
    return CameraFrame(
        depth_m=np.asarray(msg.depth_m, dtype=np.float32),
        amplitude=np.asarray(msg.amplitude, dtype=np.float32),
        saturated=sat,
        K=np.asarray(msg.K, dtype=np.float64),
        distortion=distortion5(msg.distortion),
        stamp_ns=int(msg.stamp_ns),
        camera_id=camera_id or msg.camera_id,
        T_world_camera=np.asarray(msg.T_world_camera, dtype=np.float64),
        arm_settled=bool(msg.arm_settled),
        modulation_hz=float(msg.modulation_hz),
        source_seq=int(msg.seq),
    )
