"""``plantnbv-record info``: channels, counts, duration, rates and metadata of a recording."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from plantnbv.common.record.reader import SessionEvents, iter_channel_messages


def session_info(path: str | Path, warn: Callable[[str], None] | None = None) -> dict:
    """Summarise a recording by reading it sequentially (works on files cut short too).

    Returns:
        A JSON-able dict: ``file``, ``size_bytes``, ``complete`` (False when the scan met a
        truncation or damage), ``message_count``, ``start_ns``, ``end_ns``, ``duration_s``,
        ``channels`` (per topic: ``message_encoding``, ``schema``, ``count``, ``bytes``,
        ``rate_hz``, ``first_ns``, ``last_ns``, ``metadata``), ``metadata`` (name → last record
        of that name), ``warnings``.

    Raises:
        McapFormatError: not an MCAP file.
    """
    ev = SessionEvents()
    per: dict[int, dict] = {}
    start = end = None
    total = 0
    for ch, msg in iter_channel_messages(path, ev, warn=warn or (lambda _m: None)):
        st = per.get(ch.id)
        if st is None:
            st = per[ch.id] = {
                "count": 0,
                "bytes": 0,
                "first_ns": msg.log_time,
                "last_ns": msg.log_time,
            }
        st["count"] += 1
        st["bytes"] += len(msg.data)
        st["first_ns"] = min(st["first_ns"], msg.log_time)
        st["last_ns"] = max(st["last_ns"], msg.log_time)
        start = msg.log_time if start is None else min(start, msg.log_time)
        end = msg.log_time if end is None else max(end, msg.log_time)
        total += 1
    channels = []
    for cid, ch in sorted(ev.channels.items(), key=lambda kv: kv[1].topic):
        st = per.get(cid, {"count": 0, "bytes": 0, "first_ns": None, "last_ns": None})
        span = (st["last_ns"] - st["first_ns"]) / 1e9 if st["count"] > 1 else 0.0
        schema = ev.schemas.get(ch.schema_id)
        channels.append(
            {
                "topic": ch.topic,
                "message_encoding": ch.message_encoding,
                "schema": schema.name if schema else "",
                "count": st["count"],
                "bytes": st["bytes"],
                "rate_hz": (st["count"] - 1) / span if span > 0 else 0.0,
                "first_ns": st["first_ns"],
                "last_ns": st["last_ns"],
                "metadata": dict(ch.metadata),
            }
        )
    complete = not any(
        w
        for w in ev.warnings
        if "truncat" in w
        or "damaged" in w
        or "without a footer" in w
        or "CRC" in w
        or "skipped" in w
    )
    return {
        "file": str(path),
        "size_bytes": Path(path).stat().st_size,
        "complete": complete,
        "message_count": total,
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) / 1e9 if start is not None else 0.0,
        "channels": channels,
        "metadata": {m.name: dict(m.metadata) for m in ev.metadata},
        "warnings": list(ev.warnings),
    }


def format_info(info: dict) -> str:
    """A human-readable table of :func:`session_info`."""
    lines = [
        f"file:      {info['file']} ({info['size_bytes'] / 1e6:.2f} MB)"
        + ("" if info["complete"] else "  [INCOMPLETE: see warnings; `plantnbv-record recover`]"),
        f"messages:  {info['message_count']}",
        f"duration:  {info['duration_s']:.3f} s",
        "channels:",
    ]
    w = max([len(c["topic"]) for c in info["channels"]] + [10])
    for c in info["channels"]:
        lines.append(
            f"  {c['topic']:<{w}}  {c['count']:>7} msgs  {c['rate_hz']:>8.2f} Hz  "
            f"{c['bytes'] / 1e6:>9.2f} MB  {c['message_encoding']:<8}  {c['schema']}"
        )
    if info["metadata"]:
        lines.append("metadata:")
        for name, md in info["metadata"].items():
            shown = {
                k: (v if len(v) <= 80 else v[:77] + "...")
                for k, v in md.items()
                if not k.startswith("config.")
            }
            lines.append(f"  {name}: {json.dumps(shown, ensure_ascii=False)}")
    for wmsg in info["warnings"]:
        lines.append(f"warning: {wmsg}")
    return "\n".join(lines)
