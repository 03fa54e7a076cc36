"""Reading plantnbv recordings: messages in file order, tolerant of truncation and damage.

``iter_messages`` is the reusable entry point (the edge's replay camera uses it); it works on a
file written to the end as well as on one cut short by a killed recorder.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from plantnbv.common.record.scan import (
    ChannelRec,
    MessageRec,
    MetadataRec,
    SchemaRec,
    scan,
)

log = logging.getLogger(__name__)

RAW_ENCODING = "msgpack"


@dataclass
class SessionEvents:
    """What a scan found besides messages (filled while iterating)."""

    schemas: dict[int, SchemaRec] = field(default_factory=dict)
    channels: dict[int, ChannelRec] = field(default_factory=dict)
    metadata: list[MetadataRec] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    orphans: int = 0  # messages whose channel record was never seen


def iter_channel_messages(
    path: str | Path,
    events: SessionEvents | None = None,
    warn: Callable[[str], None] | None = None,
) -> Iterator[tuple[ChannelRec, MessageRec]]:
    """Yield ``(channel, message)`` for every message of a file, in file order.

    Args:
        path: the MCAP file.
        events: filled with schemas, channels, metadata and warnings as they are met.
        warn: called with each problem skipped (default: logged as a warning).

    Raises:
        McapFormatError: the file cannot be opened or is not an MCAP file.
    """
    ev = events if events is not None else SessionEvents()

    def _warn(msg: str) -> None:
        ev.warnings.append(msg)
        (warn or log.warning)(msg)

    for rec in scan(path, _warn):
        if isinstance(rec, MessageRec):
            ch = ev.channels.get(rec.channel_id)
            if ch is None:
                ev.orphans += 1
                if ev.orphans == 1:
                    _warn(f"{path}: message on unknown channel id {rec.channel_id}; skipped")
                continue
            yield ch, rec
        elif isinstance(rec, ChannelRec):
            ev.channels[rec.id] = rec
        elif isinstance(rec, SchemaRec):
            ev.schemas[rec.id] = rec
        elif isinstance(rec, MetadataRec):
            ev.metadata.append(rec)


def iter_messages(
    path: str | Path,
    topics: Iterable[str] | Callable[[str], bool] | None = None,
    warn: Callable[[str], None] | None = None,
) -> Iterator[tuple[str, int, int, bytes]]:
    """Yield ``(topic, log_time_ns, publish_time_ns, data)`` for the messages of a recording.

    Messages come in file order (the order the recorder received them). A truncated or damaged
    file yields everything that can still be read, with a warning for what was skipped.

    Args:
        path: the MCAP file.
        topics: only these topics (an iterable of names or a predicate); None = all topics.
        warn: called with each problem skipped (default: logged as a warning).

    Raises:
        McapFormatError: the file cannot be opened or is not an MCAP file.

    Example:
        >>> for topic, t_log, t_pub, data in iter_messages("s.mcap", ["plantnbv/default/camera/frame"]):
        ...     frame = codec.decode(data)  # doctest: +SKIP
    """
    if topics is None:
        keep: Callable[[str], bool] = lambda _t: True  # noqa: E731
    elif callable(topics):
        keep = topics
    else:
        wanted = set(topics)
        keep = wanted.__contains__
    for ch, msg in iter_channel_messages(path, warn=warn):
        if keep(ch.topic):
            yield ch.topic, msg.log_time, msg.publish_time, msg.data


def iter_raw_messages(
    path: str | Path, warn: Callable[[str], None] | None = None
) -> Iterator[tuple[str, int, int, bytes]]:
    """Like :func:`iter_messages` for the raw (msgpack) channels only, the ones replay publishes."""
    for ch, msg in iter_channel_messages(path, warn=warn):
        if ch.message_encoding == RAW_ENCODING:
            yield ch.topic, msg.log_time, msg.publish_time, msg.data
