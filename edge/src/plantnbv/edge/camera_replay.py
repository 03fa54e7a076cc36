"""A recorded session's frames as an edge camera source (``--camera replay --file F.mcap``).

Reads the raw Frame channels of an MCAP recording (channels whose topic ends with
``/camera/frame``; payload = the msgpack bytes of :class:`plantnbv.common.messages.Frame`, decoded
by :func:`plantnbv.common.codec.decode`) with the ``mcap`` package's streaming reader, in file
order. Timing: the original spacing of the frames' log times (``fast=False``) or as fast as the
consumer reads (``fast=True``). A damaged message is counted in :attr:`ReplayCamera.bad_messages`
and skipped; a file cut short (a killed recorder) ends the stream where it breaks.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import Frame, PixelFlag
from plantnbv.common.record.reader import iter_messages
from plantnbv.common.timeutil import now_ns
from plantnbv.edge.camera import CAMERAS, CameraFrame, TofCamera, distortion5
from plantnbv.edge.errors import CameraError, CameraTimeoutError, EndOfStreamError

log = logging.getLogger(__name__)

FRAME_TOPIC_SUFFIX = "/camera/frame"


@CAMERAS.register("replay")
class ReplayCamera(TofCamera):
    """Frames from an MCAP recording.

    Args:
        file: path of the ``.mcap`` recording.
        fast: ignore the recorded timing and deliver frames as fast as they are read.
        loop: start again at the end instead of raising ``EndOfStreamError``.
        topic_suffix: which channels hold frames (default ``/camera/frame``, any cell).
        rate_scale: replay speed factor when not ``fast`` (2.0 = twice as fast).
        camera_id: overrides the recorded camera id when given.
        restamp: stamp frames with the time they are read, not the recorded time.
    """

    config_fields = ("file", "fast", "loop", "restamp")
    described = ("fast", "loop")

    def __init__(
        self,
        file: str | Path,
        fast: bool = False,
        loop: bool = False,
        topic_suffix: str = FRAME_TOPIC_SUFFIX,
        rate_scale: float = 1.0,
        camera_id: str | None = None,
        restamp: bool = False,
    ) -> None:
        super().__init__()
        self.path = Path(file)
        self.restamp = bool(restamp)
        self.fast = bool(fast)
        self.loop = bool(loop)
        self.topic_suffix = topic_suffix
        if not rate_scale > 0:
            raise CameraError(f"rate_scale must be > 0, got {rate_scale}")
        self.rate_scale = float(rate_scale)
        self.camera_id = camera_id
        self.bad_messages = 0
        self.frames_read = 0
        self._iter: Generator[tuple[int, bytes], None, None] | None = None
        self._t0_log: int | None = None
        self._t0_wall: float | None = None
        self._rate_est: float | None = None
        self._pending: tuple[int, Frame] | None = None  # decoded, waiting for its due time

    def counters(self) -> dict[str, float]:
        return {"bad_recorded_frames": self.bad_messages}

    @property
    def rate_hz(self) -> float:
        """0 when ``fast``; else the recorded frame rate (estimated from the first frames)."""
        if self.fast:
            return 0.0
        return self._rate_est or 0.0

    def _open(self) -> None:
        if not self.path.is_file():
            raise CameraError(f"replay file {str(self.path)!r} does not exist")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise CameraError(f"{str(self.path)!r} is not an MCAP file (starts with {magic!r})")
        self._iter = self._messages()
        self._t0_log = self._t0_wall = None
        self._pending = None

    def _messages(self) -> Generator[tuple[int, bytes], None, None]:
        """(log_time_ns, payload) of the frame channels, in file order, to where the file breaks.

        Uses the recorder's tolerant reader (:mod:`plantnbv.common.record.reader`), which also
        recovers the complete messages of a truncated last chunk.
        """
        suffix = self.topic_suffix
        try:
            for _topic, log_time, _pub, data in iter_messages(
                self.path, lambda t: t.endswith(suffix), warn=log.warning
            ):
                yield int(log_time), bytes(data)
        except Exception as exc:  # truncated or damaged file: end of stream
            log.warning("replay of %s stopped at a damaged record: %s", self.path, exc)

    def _connect(self) -> None:
        self._open()
        self._estimate_rate()

    def _estimate_rate(self) -> None:
        times: list[int] = []
        for log_time, _data in self._messages():
            times.append(log_time)
            if len(times) >= 31:
                break
        if not times:
            raise CameraError(
                f"{self.path} holds no frame channel (no topic ending in {self.topic_suffix!r})"
            )
        if len(times) >= 2:
            dt = float(np.median(np.diff(times))) / 1e9
            if dt > 0:
                self._rate_est = self.rate_scale / dt

    def _close(self) -> None:
        if self._iter is not None:
            self._iter.close()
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
        while self._pending is None:
            t_log, data = self._next_message()
            try:
                self._pending = (t_log, codec.decode(data, Frame))
            except MessageError as exc:
                self.bad_messages += 1
                log.warning("skipping a bad frame in %s: %s", self.path, exc)
        log_time, msg = self._pending
        if not self.fast and not self._wait_until(log_time, timeout_s):
            raise CameraTimeoutError(f"next recorded frame is not due within {timeout_s} s")
        self._pending = None
        self.frames_read += 1
        cf = frame_from_message(msg, camera_id=self.camera_id)
        return dataclasses.replace(cf, stamp_ns=now_ns()) if self.restamp else cf

    def _wait_until(self, log_time: int, timeout_s: float) -> bool:
        """Sleep until the frame is due by the recorded timing; False if not due within timeout."""
        now = time.monotonic()
        if self._t0_log is None or log_time < self._t0_log:
            self._t0_log, self._t0_wall = log_time, now
            return True
        assert self._t0_wall is not None
        due = self._t0_wall + (log_time - self._t0_log) / 1e9 / self.rate_scale
        if due - now > timeout_s:
            time.sleep(max(0.0, timeout_s))
            return False
        if due > now:
            time.sleep(due - now)
        return True

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "file": str(self.path)}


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


def write_frames_mcap(
    path: str | Path,
    frames,
    rate_hz: float = 30.0,
    topic: str = "plantnbv/default/camera/frame",
    start_ns: int | None = None,
    chunk_size: int = 1024 * 1024,
) -> int:
    """Write Frame messages to an MCAP file as the recorder's raw channel would hold them.

    For tests and benchmarks of the replay source when no recording exists: one msgpack channel,
    log times ``1/rate_hz`` apart. Returns the number of frames written.
    """
    from mcap.writer import Writer

    t0 = int(start_ns if start_ns is not None else time.time_ns())
    n = 0
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start(profile="", library="plantnbv-edge")
        schema = w.register_schema(name=Frame.SCHEMA, encoding="jsonschema", data=b"{}")
        ch = w.register_channel(
            topic=topic,
            message_encoding="msgpack",
            schema_id=schema,
            metadata={"schema_version": str(Frame.VERSION)},
        )
        for i, msg in enumerate(frames):
            t = t0 + int(round(i * 1e9 / rate_hz))
            data = msg if isinstance(msg, (bytes, bytearray)) else codec.encode(msg)
            w.add_message(ch, log_time=t, data=bytes(data), publish_time=t, sequence=i)
            n += 1
        w.finish()
    return n
