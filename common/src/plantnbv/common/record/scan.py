"""A sequential MCAP scanner that tolerates a missing summary, a truncated tail and bad chunks.

The ``mcap`` library's seeking reader needs the footer and summary, which a killed recorder never
wrote; its stream reader stops at the first damaged record. This scanner walks the data section
record by record (MCAP specification, https://mcap.dev/spec: ``opcode u8, length u64, content``)
and yields schemas, channels, messages and metadata as it finds them:

* a truncated last record ends the scan with a warning; a truncated last *chunk* is decompressed
  as far as its bytes go and every complete message in it is still yielded;
* a chunk whose CRC or decompression fails is skipped with a warning, and the scan goes on with
  the next record (the record length is known);
* the summary section (after ``DataEnd``) is not needed and is not read.

Only the record layouts of the specification are parsed here; the code is ours.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from plantnbv.common.record.errors import McapFormatError

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")

Warn = Callable[[str], None]


@dataclass(frozen=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class MessageRec:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class MetadataRec:
    name: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class HeaderRec:
    profile: str
    library: str


Record = SchemaRec | ChannelRec | MessageRec | MetadataRec | HeaderRec


class _Buf:
    """Cursor over a record's content; raises :class:`McapFormatError` on overrun."""

    __slots__ = ("b", "i")

    def __init__(self, b: bytes | memoryview) -> None:
        self.b = b
        self.i = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.i + n > len(self.b):
            raise McapFormatError(f"field of {n} bytes runs past the record end")
        out = bytes(self.b[self.i : self.i + n])
        self.i += n
        return out

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def strmap(self) -> dict[str, str]:
        end = self.u32() + self.i
        out: dict[str, str] = {}
        while self.i < end:
            k = self.string()
            out[k] = self.string()
        if self.i != end:
            raise McapFormatError("map length does not match its entries")
        return out


def _parse(op: int, content: bytes | memoryview) -> Record | None:
    b = _Buf(content)
    if op == OP_MESSAGE:
        if len(content) < _MSG.size:
            raise McapFormatError("message record shorter than its fixed fields")
        ch, seq, lt, pt = _MSG.unpack_from(content, 0)
        return MessageRec(ch, seq, lt, pt, bytes(content[_MSG.size :]))
    if op == OP_SCHEMA:
        sid = b.u16()
        name = b.string()
        enc = b.string()
        data = b.take(b.u32())
        return SchemaRec(sid, name, enc, data)
    if op == OP_CHANNEL:
        cid = b.u16()
        sid = b.u16()
        topic = b.string()
        enc = b.string()
        meta = b.strmap()
        return ChannelRec(cid, sid, topic, enc, meta)
    if op == OP_METADATA:
        name = b.string()
        return MetadataRec(name, b.strmap())
    if op == OP_HEADER:
        return HeaderRec(b.string(), b.string())
    return None


def _parse_or_warn(op: int, content: bytes | memoryview, warn: Warn, damaged: str) -> Record | None:
    """:func:`_parse`, or None after warning ``"{damaged}: {error}; skipped"`` on a damaged record."""
    try:
        return _parse(op, content)
    except (McapFormatError, UnicodeDecodeError, struct.error) as exc:
        warn(f"{damaged}: {exc}; skipped")
        return None


def _decompress(compression: str, data: bytes, size: int, partial: bool) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        if partial:  # a chunk cut short: take what the frame yields so far
            dobj = zstandard.ZstdDecompressor().decompressobj()
            try:
                return dobj.decompress(data)
            except zstandard.ZstdError:
                return b""
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        if partial:
            try:
                d = lz4.frame.LZ4FrameDecompressor()
                return d.decompress(data)
            except RuntimeError:
                return b""
        return lz4.frame.decompress(data)
    raise McapFormatError(f"unknown chunk compression {compression!r} (expected zstd, lz4 or none)")


def _chunk_records(content: bytes, warn: Warn, where: str, truncated: bool) -> Iterator[Record]:
    if len(content) < _CHUNK_HEAD.size + 4:
        warn(f"{where}: chunk header cut short; skipped")
        return
    _start, _end, size, crc = _CHUNK_HEAD.unpack_from(content, 0)
    b = _Buf(content)
    b.i = _CHUNK_HEAD.size
    try:
        compression = b.string()
        declared = b.u64()
    except (McapFormatError, UnicodeDecodeError):
        warn(f"{where}: chunk header damaged; skipped")
        return
    data = content[b.i : b.i + declared]
    partial = truncated or len(data) < declared
    try:
        raw = _decompress(compression, bytes(data), size, partial)
    except Exception as exc:  # zstd/lz4 raise their own types
        warn(f"{where}: chunk does not decompress ({exc}); skipped")
        return
    if not partial and crc and zlib.crc32(raw) != crc:
        warn(f"{where}: chunk CRC mismatch; skipped")
        return
    i, n = 0, len(raw)
    while i + _REC.size <= n:
        op, length = _REC.unpack_from(raw, i)
        if i + _REC.size + length > n:
            if not partial:
                warn(f"{where}: record in chunk runs past the chunk end; rest of chunk skipped")
            return
        body = memoryview(raw)[i + _REC.size : i + _REC.size + length]
        i += _REC.size + length
        rec = _parse_or_warn(
            op, body, warn, f"{where}: damaged record (opcode 0x{op:02x}) in chunk"
        )
        if rec is not None:
            yield rec


def scan(source: str | Path | BinaryIO, warn: Warn | None = None) -> Iterator[Record]:
    """Yield the data-section records of an MCAP file, tolerating damage (see module doc).

    Args:
        source: a path or a binary file object positioned at the start of the file.
        warn: called with a one-line description of each problem skipped (default: ignore).

    Yields:
        :class:`HeaderRec`, :class:`SchemaRec`, :class:`ChannelRec`, :class:`MessageRec` and
        :class:`MetadataRec` in file order (chunk contents expanded in place).

    Raises:
        McapFormatError: the file does not exist or does not start with the MCAP magic.
    """
    warn = warn or (lambda _m: None)
    if isinstance(source, (str, Path)):
        name = str(source)
        try:
            f: BinaryIO = open(source, "rb")  # noqa: SIM115 (closed in finally)
        except OSError as exc:
            raise McapFormatError(f"cannot open {name!r}: {exc.strerror}") from None
        own = True
    else:
        f, name, own = source, getattr(source, "name", "<stream>"), False
    try:
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            raise McapFormatError(
                f"{name!r} is not an MCAP file (starts with {magic[:8]!r}, expected {MAGIC!r})"
            )
        offset = len(MAGIC)
        while True:
            head = f.read(_REC.size)
            if not head:
                warn(f"{name}: file ends without a footer (recorder stopped early?)")
                return
            if len(head) < _REC.size:
                warn(f"{name}: truncated record header at byte {offset}; scan stopped")
                return
            op, length = _REC.unpack(head)
            content = f.read(length) if length < (1 << 40) else b""
            where = f"{name} @{offset}"
            truncated = len(content) < length
            offset += _REC.size + length
            if op == OP_CHUNK:
                if truncated:
                    warn(f"{where}: last chunk truncated; recovering its complete messages")
                yield from _chunk_records(content, warn, where, truncated)
                if truncated:
                    return
                continue
            if truncated:
                warn(f"{where}: truncated record (opcode 0x{op:02x}); scan stopped")
                return
            if op in (OP_DATA_END, OP_FOOTER):
                return
            rec = _parse_or_warn(op, content, warn, f"{where}: damaged record (opcode 0x{op:02x})")
            if rec is not None:
                yield rec
    finally:
        if own:
            f.close()
