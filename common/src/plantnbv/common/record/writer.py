"""The MCAP file side of the recorder: channels, chunking, periodic flush, splitting.

One :class:`SessionWriter` owns the open file(s); it is not thread-safe and is used from the
recorder's single writer thread. Raw (msgpack) and viewing (protobuf) channels go into the same
file through the ``mcap`` library's writer; the protobuf bytes and their FileDescriptorSet
schemas come from ``foxglove-sdk`` (see docs/recording.md for why one writer, one file).

Crash safety: a chunk is closed and the stream flushed to the OS when it reaches
``chunk_size_bytes`` or when ``flush_interval_s`` has passed since the last flush, whichever
comes first, so a SIGKILL loses at most the open chunk (the OS keeps what was written).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from plantnbv.common.record.errors import RecordError

PROFILE = "plantnbv"


@dataclass(frozen=True)
class ChannelDef:
    """A channel as declared in every (split) file that uses it."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)


def split_path(base: Path, index: int) -> Path:
    """The name of split file ``index`` of ``base``: ``session_000.mcap``, ``session_001.mcap``."""
    return base.with_name(f"{base.stem}_{index:03d}{base.suffix or '.mcap'}")


class SessionWriter:
    """Writes one recording, possibly split into several files.

    Args:
        path: output file; with splitting, files are named by :func:`split_path`.
        chunk_size_bytes: target uncompressed size of a chunk.
        flush_interval_s: close the open chunk and flush at least this often.
        compression: "zstd", "lz4" or "none".
        split_size_bytes: start a new file when the current one reaches this size (None: never).
        split_duration_s: start a new file after this much log time (None: never).
        library: the library string of the MCAP header.
        overwrite: replace existing files.
    """

    def __init__(
        self,
        path: str | Path,
        chunk_size_bytes: int = 256 * 1024,
        flush_interval_s: float = 0.5,
        compression: str = "zstd",
        split_size_bytes: int | None = None,
        split_duration_s: float | None = None,
        library: str = "plantnbv-record",
        overwrite: bool = True,
    ) -> None:
        self.base = Path(path)
        if chunk_size_bytes <= 0 or flush_interval_s <= 0:
            raise RecordError(
                f"chunk size ({chunk_size_bytes} B) and flush interval ({flush_interval_s} s) "
                "must be positive"
            )
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in comp:
            raise RecordError(f"compression {compression!r} must be one of {sorted(comp)}")
        self._compression = comp[compression]
        self.chunk_size_bytes = chunk_size_bytes
        self.flush_interval_s = flush_interval_s
        self.split_size_bytes = split_size_bytes
        self.split_duration_ns = int(split_duration_s * 1e9) if split_duration_s else None
        self.splitting = bool(split_size_bytes or split_duration_s)
        self.library = library
        self.overwrite = overwrite
        self._defs: list[ChannelDef] = []
        self._file_ids: dict[int, int] = {}  # logical channel → id in the current file
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self.files: list[Path] = []
        self.messages_written = 0
        self.bytes_in = 0
        self._writer: Writer | None = None
        self._stream = None
        self._file_start_ns: int | None = None
        self._last_flush = time.monotonic()
        self._open_next()

    # --- files ---------------------------------------------------------------------------------

    def _open_next(self) -> None:
        path = split_path(self.base, len(self.files)) if self.splitting else self.base
        if path.exists() and not self.overwrite:
            raise RecordError(f"{str(path)!r} exists (pass overwrite to replace it)")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._stream = open(path, "wb")  # noqa: SIM115 (closed in _finish_file)
        except OSError as exc:
            raise RecordError(f"cannot write {str(path)!r}: {exc.strerror}") from None
        self._writer = Writer(
            self._stream,
            chunk_size=self.chunk_size_bytes,
            compression=self._compression,
        )
        self._writer.start(profile=PROFILE, library=self.library)
        self._stream.flush()
        self.files.append(path)
        self._file_ids = {}
        self._schema_ids = {}
        self._file_start_ns = None
        for name, data in self._metadata:
            self._writer.add_metadata(name, data)

    def _finish_file(self) -> None:
        if self._writer is None:
            return
        try:
            self._writer.finish()
        finally:
            self._stream.close()
            self._writer = None

    def _maybe_split(self, log_time_ns: int) -> None:
        if not self.splitting:
            return
        if self._file_start_ns is None:
            self._file_start_ns = log_time_ns
            return
        too_big = self.split_size_bytes and self._stream.tell() >= self.split_size_bytes
        too_long = (
            self.split_duration_ns and log_time_ns - self._file_start_ns >= self.split_duration_ns
        )
        if too_big or too_long:
            self._finish_file()
            self._open_next()
            self._file_start_ns = log_time_ns

    # --- channels and messages -----------------------------------------------------------------

    def add_channel(self, cdef: ChannelDef) -> int:
        """Declare a channel; returns its handle for :meth:`write`."""
        self._defs.append(cdef)
        return len(self._defs) - 1

    def _file_channel(self, handle: int) -> int:
        cid = self._file_ids.get(handle)
        if cid is None:
            d = self._defs[handle]
            skey = (d.schema_name, d.schema_encoding, d.schema_data)
            sid = self._schema_ids.get(skey)
            if sid is None:
                sid = (
                    self._writer.register_schema(d.schema_name, d.schema_encoding, d.schema_data)
                    if d.schema_name
                    else 0
                )
                self._schema_ids[skey] = sid
            cid = self._writer.register_channel(d.topic, d.message_encoding, sid, d.metadata)
            self._file_ids[handle] = cid
        return cid

    def write(self, handle: int, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        """Append one message; closes a chunk and flushes when due."""
        self._maybe_split(log_time_ns)
        cid = self._file_channel(handle)
        self._writer.add_message(cid, log_time_ns, data, publish_time_ns)
        self.messages_written += 1
        self.bytes_in += len(data)
        self.maybe_flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record now (and into every later split file)."""
        clean = {str(k): str(v) for k, v in data.items()}
        self._metadata.append((name, clean))
        self._writer.add_metadata(name, clean)

    def maybe_flush(self) -> bool:
        """Flush when ``flush_interval_s`` has passed; returns True if it flushed."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and hand everything written to the OS."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer of the current file and close it."""
        self._finish_file()

    @property
    def current_path(self) -> Path:
        return self.files[-1]
