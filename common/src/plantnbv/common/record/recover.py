"""``plantnbv-record recover``: rewrite a recording cut short into a valid, indexed MCAP file.

A recorder killed with SIGKILL leaves a file without summary and footer, possibly with a half
written last chunk. The tolerant scanner (:mod:`.scan`) reads every complete record, including
the complete messages at the start of a truncated chunk; this module writes them to a new file
with the same channels, schemas, metadata and timestamps, and a proper summary.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from plantnbv.common.record.errors import RecordError
from plantnbv.common.record.scan import (
    ChannelRec,
    HeaderRec,
    MessageRec,
    MetadataRec,
    SchemaRec,
    scan,
)


@dataclass
class RecoverReport:
    """What :func:`recover` brought back."""

    messages: int = 0
    channels: int = 0
    metadata: int = 0
    last_log_time_ns: int | None = None
    warnings: list[str] = field(default_factory=list)


def recover(
    src: str | Path,
    dst: str | Path,
    warn: Callable[[str], None] | None = None,
    chunk_size_bytes: int = 1024 * 1024,
) -> RecoverReport:
    """Copy every readable record of ``src`` into a new, complete MCAP file ``dst``.

    Args:
        src: the damaged (or intact) recording.
        dst: the output path; must differ from ``src``.
        warn: called with each problem met in ``src``.
        chunk_size_bytes: chunk size of the output.

    Returns:
        A :class:`RecoverReport`.

    Raises:
        McapFormatError: ``src`` is not an MCAP file.
        RecordError: ``dst`` is ``src`` or cannot be written.
    """
    src, dst = Path(src), Path(dst)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise RecordError(f"output {str(dst)!r} must differ from the input")
    rep = RecoverReport()

    def _warn(msg: str) -> None:
        rep.warnings.append(msg)
        if warn:
            warn(msg)

    records = scan(src, _warn)
    first = next(records, None)  # raises McapFormatError before dst is created
    try:
        out = open(dst, "wb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise RecordError(f"cannot write {str(dst)!r}: {exc.strerror}") from None
    try:
        w = Writer(out, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD)
        profile, library = "plantnbv", "plantnbv-record recover"
        if isinstance(first, HeaderRec):
            profile = first.profile
            library = f"{first.library} (recovered)"
        w.start(profile=profile, library=library)
        schema_map: dict[int, int] = {0: 0}
        channel_map: dict[int, int] = {}
        seen_schemas: dict[tuple, int] = {}
        seen_channels: dict[tuple, int] = {}

        def handle(rec) -> None:
            if isinstance(rec, SchemaRec):
                key = (rec.name, rec.encoding, rec.data)
                if key not in seen_schemas:
                    seen_schemas[key] = w.register_schema(rec.name, rec.encoding, rec.data)
                schema_map[rec.id] = seen_schemas[key]
            elif isinstance(rec, ChannelRec):
                sid = schema_map.get(rec.schema_id, 0)
                key = (rec.topic, rec.message_encoding, sid, tuple(sorted(rec.metadata.items())))
                if key not in seen_channels:
                    seen_channels[key] = w.register_channel(
                        rec.topic, rec.message_encoding, sid, rec.metadata
                    )
                    rep.channels += 1
                channel_map[rec.id] = seen_channels[key]
            elif isinstance(rec, MessageRec):
                cid = channel_map.get(rec.channel_id)
                if cid is None:
                    return
                w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                rep.messages += 1
                if rep.last_log_time_ns is None or rec.log_time > rep.last_log_time_ns:
                    rep.last_log_time_ns = rec.log_time
            elif isinstance(rec, MetadataRec):
                w.add_metadata(rec.name, rec.metadata)
                rep.metadata += 1

        if first is not None:
            handle(first)
        for rec in records:
            handle(rec)
        w.finish()
    finally:
        out.close()
    return rep
