"""The recorder node: every matching Zenoh sample into an MCAP file, bytes unchanged.

Threads (so that nothing slows down raw recording):

* zenoh's callback thread: takes the payload bytes and the receive time, appends them to the
  writer queue, and drops a reference into the latest-only viewing slots; no decoding.
* the writer thread: owns the :class:`~plantnbv.common.record.writer.SessionWriter`; registers a
  channel per key on first sight (schema peeked from the msgpack header), sets
  ``publish_time = stamp_ns``, closes chunks and flushes at least every ``flush_interval_s``.
* the viewing thread: decodes the newest sample of each viewable key, builds the Foxglove views
  (:mod:`.viewing`), hands them to the writer queue and to the live WebSocket server; when it
  falls behind it skips to the newest sample (counted as ``view_skipped``).

Keys in: ``plantnbv/**`` (configurable). Keys out: ``plantnbv/<cell>/record/status``.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import platform
import queue
import socket
import threading
import time
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path

import msgpack

from plantnbv.common import codec
from plantnbv.common.errors import ConfigError, MessageError
from plantnbv.common.keys import ALL_CELLS, cell_of
from plantnbv.common.messages import BY_SCHEMA, Status
from plantnbv.common.node import Node
from plantnbv.common.record import viewing
from plantnbv.common.record.reader import RAW_ENCODING
from plantnbv.common.record.schemas import message_jsonschema
from plantnbv.common.record.writer import ChannelDef, SessionWriter
from plantnbv.common.session import SessionConfig
from plantnbv.common.timeutil import now_ns

log = logging.getLogger(__name__)

# last key segments whose samples feed the viewing channels, and how many to queue per key
_VIEW_DEPTH = {
    "camera/frame": 1,
    "arm/state": 1,
    "arm/joint_state": 1,
    "planner/segmentation": 4,
    "planner/goal": 8,
}
_STATUS_DEPTH = 4


@dataclass(frozen=True)
class RecorderConfig:
    """Configuration of ``plantnbv-record``.

    Attributes:
        output: the MCAP file (with splitting: ``<stem>_000.mcap``, ...).
        keys: key expressions to record.
        exclude: key expressions not to record (matched with zenoh's ``intersects``).
        viewing: also write the Foxglove viewing channels (needs foxglove-sdk).
        chunk_size_kb: target uncompressed chunk size [KiB].
        flush_interval_s: close the chunk and flush at least this often [s] (crash-loss bound).
        compression: zstd, lz4 or none.
        split_size_mb: start a new file at this size [MB] (None: never).
        split_duration_s: start a new file after this much time [s] (None: never).
        duration_s: stop after this long [s] (None: until SIGINT/SIGTERM).
        metadata: user KEY=VALUE pairs written to the file (e.g. scene=occlusion seed=3).
        foxglove_server: HOST:PORT to serve the viewing channels live (None: off).
        queue_limit_mb: memory the writer queue may hold before samples are dropped [MB].
        record_own_status: also record this recorder's own status key.
        view_max_rate_hz: at most this many frame views per second (0: every frame).
    """

    output: str
    keys: tuple[str, ...] = (ALL_CELLS,)
    exclude: tuple[str, ...] = ()
    viewing: bool = True
    chunk_size_kb: int = 1024
    flush_interval_s: float = 0.5
    compression: str = "zstd"
    split_size_mb: float | None = None
    split_duration_s: float | None = None
    duration_s: float | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    foxglove_server: str | None = None
    queue_limit_mb: float = 512.0
    record_own_status: bool = False
    view_max_rate_hz: float = 0.0

    def __post_init__(self) -> None:
        if not self.output:
            raise ConfigError("output file must be given (-o session.mcap)")
        if not self.keys:
            raise ConfigError("at least one key expression must be recorded")
        for name in ("chunk_size_kb", "flush_interval_s", "queue_limit_mb"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.view_max_rate_hz < 0:
            raise ConfigError(f"view_max_rate_hz must be >= 0, got {self.view_max_rate_hz}")
        for name in ("split_size_mb", "split_duration_s", "duration_s"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ConfigError(f"{name} must be > 0 when given, got {v}")
        if self.foxglove_server is not None:
            parse_host_port(self.foxglove_server)

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["keys"], d["exclude"] = list(self.keys), list(self.exclude)
        return d


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port); raises ConfigError naming the bad value."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--foxglove-server {text!r} must be HOST:PORT, e.g. 127.0.0.1:8765")
    return host, int(port)


def peek_header(data: bytes) -> tuple[str | None, int | None, int | None]:
    """``(schema, version, stamp_ns)`` from msgpack bytes without decoding the arrays.

    Skips every other value with ``Unpacker.skip``; returns Nones for bytes that are not a
    plantnbv message.
    """
    try:
        up = msgpack.Unpacker(raw=False, max_buffer_size=max(len(data), 1 << 20))
        up.feed(data)
        n = up.read_map_header()
        schema = version = stamp = None
        for _ in range(n):
            k = up.unpack()
            if k == "schema":
                schema = up.unpack()
            elif k == "version":
                version = up.unpack()
            elif k == "stamp_ns":
                stamp = up.unpack()
            else:
                up.skip()
            if schema is not None and version is not None and stamp is not None:
                break
        return (
            schema if isinstance(schema, str) else None,
            version if isinstance(version, int) else None,
            stamp if isinstance(stamp, int) and not isinstance(stamp, bool) else None,
        )
    except Exception:  # anything msgpack raises on foreign bytes
        return None, None, None


def versions() -> dict[str, str]:
    """Versions of the plantnbv distributions and the libraries a recording depends on."""
    out = {"python": platform.python_version()}
    for dist in (
        "plantnbv",
        "plantnbv-common",
        "plantnbv-edge",
        "plantnbv-planner",
        "plantnbv-arm-bridge",
        "eclipse-zenoh",
        "mcap",
        "foxglove-sdk",
        "msgpack",
        "numpy",
    ):
        with contextlib.suppress(importlib_metadata.PackageNotFoundError):
            out[dist] = importlib_metadata.version(dist)
    return out


def _flatten(d: dict, prefix: str = "", out: dict | None = None, limit: int = 200) -> dict:
    out = {} if out is None else out
    for k, v in d.items():
        if len(out) >= limit:
            break
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            _flatten(v, name + ".", out, limit)
        else:
            out[name] = json.dumps(v) if not isinstance(v, str) else v
    return out


def _find_key(obj, names: tuple[str, ...], depth: int = 0) -> dict:
    found = {}
    if depth > 4 or not isinstance(obj, dict):
        return found
    for k, v in obj.items():
        if k in names and not isinstance(v, dict):
            found.setdefault(k, v)
        elif isinstance(v, dict):
            for kk, vv in _find_key(v, names, depth + 1).items():
                found.setdefault(kk, vv)
    return found


class LiveServer:
    """The viewing channels served over Foxglove's WebSocket protocol (``foxglove.start_server``)."""

    def __init__(self, host: str, port: int) -> None:
        import foxglove

        self._fg = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(
            name="plantnbv-record", host=host, port=port, context=self.context
        )
        self.port = self.server.port if hasattr(self.server, "port") else port
        self._channels: dict[str, object] = {}

    def log(self, view: viewing.View, log_time_ns: int) -> None:
        ch = self._channels.get(view.topic)
        if ch is None:
            ch = self._fg.Channel(
                view.topic,
                schema=viewing.foxglove_schema(view.schema),
                message_encoding="protobuf",
                context=self.context,
            )
            self._channels[view.topic] = ch
        ch.log(view.data, log_time=log_time_ns)

    def stop(self) -> None:
        try:
            self.server.stop()
        except Exception as exc:  # shutting down anyway
            log.debug("foxglove server stop: %s", exc)


_RAW, _VIEW, _META, _STOP = 0, 1, 2, 3


class Recorder(Node):
    """The ``record`` node (see module docstring).

    Args:
        config: what to record and how.
        session: how to join the Zenoh network.
        cell: the cell of this node's own status key.
    """

    def __init__(self, config: RecorderConfig, session: SessionConfig, cell: str = "default"):
        super().__init__("record", session, cell=cell, config=config.as_dict())
        self.cfg = config
        self.own_status_key = self.keys.status(self.name)
        self._exclude = [self._keyexpr(k) for k in config.exclude]
        self.viewing = config.viewing and viewing.HAVE_FOXGLOVE
        if config.viewing and not viewing.HAVE_FOXGLOVE:
            self.log.warning(viewing.FOXGLOVE_MISSING)
            self.message = "raw channels only (foxglove-sdk not installed)"
        self.live: LiveServer | None = None
        if config.foxglove_server:
            if not viewing.HAVE_FOXGLOVE:
                raise ConfigError(
                    "--foxglove-server needs foxglove-sdk: " + viewing.FOXGLOVE_MISSING
                )
            host, port = parse_host_port(config.foxglove_server)
            self.live = LiveServer(host, port)
            self.log.info("serving viewing channels on ws://%s:%d", host, self.live.port)
        self.writer = SessionWriter(
            config.output,
            chunk_size_bytes=int(config.chunk_size_kb * 1024),
            flush_interval_s=config.flush_interval_s,
            compression=config.compression,
            split_size_bytes=int(config.split_size_mb * 1e6) if config.split_size_mb else None,
            split_duration_s=config.split_duration_s,
            library=f"plantnbv-record {versions().get('plantnbv-common', '?')}",
        )
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._q_bytes = 0
        self._q_limit = int(config.queue_limit_mb * 1e6)
        self._q_lock = threading.Lock()
        self._raw_handles: dict[str, int] = {}
        self._view_handles: dict[str, int] = {}
        self._view_lock = threading.Condition()
        self._view_pending: dict[str, collections.deque] = {}
        self._configs: dict[str, str] = {}
        self._builder = (
            viewing.ViewBuilder(
                frame_period_s=1.0 / config.view_max_rate_hz if config.view_max_rate_hz > 0 else 0.0
            )
            if self.viewing
            else None
        )
        self._subs: list = []
        self._writer_error: Exception | None = None
        self._start_ns = now_ns()
        self._write_session_metadata()
        self._writer_thread = threading.Thread(
            target=self._writer_loop, name="mcap-writer", daemon=True
        )
        # the viewing thread also turns status configs into file metadata: it always runs
        self._view_thread = threading.Thread(target=self._view_loop, name="viewing", daemon=True)

    # --- setup ---------------------------------------------------------------------------------

    @staticmethod
    def _keyexpr(text: str):
        import zenoh

        try:
            return zenoh.KeyExpr(text)
        except Exception as exc:
            raise ConfigError(f"invalid key expression {text!r}: {exc}") from None

    def _write_session_metadata(self) -> None:
        info = {
            "start_time_ns": str(self._start_ns),
            "hostname": socket.gethostname(),
            "keys": json.dumps(list(self.cfg.keys)),
            "exclude": json.dumps(list(self.cfg.exclude)),
            "viewing": str(self.viewing).lower(),
            "recorder_config": json.dumps(self.cfg.as_dict(), default=str),
        }
        self.writer.add_metadata("plantnbv.session", info)
        self.writer.add_metadata("plantnbv.versions", versions())
        if self.cfg.metadata:
            self.writer.add_metadata("plantnbv.user", dict(self.cfg.metadata))
            scene = {k: v for k, v in self.cfg.metadata.items() if k in ("scene", "seed")}
            if scene:
                self.writer.add_metadata("plantnbv.scene", {**scene, "source": "--metadata"})

    def start(self) -> None:
        """Start the threads and declare the subscribers."""
        self._writer_thread.start()
        self._view_thread.start()
        for k in self.cfg.keys:
            self._keyexpr(k)
            sub = self.session.declare_subscriber(k, self._on_sample)
            self._subs.append(self.hold(sub))
        self.log.info(
            "recording %s%s to %s (viewing channels: %s)",
            ", ".join(self.cfg.keys),
            f" except {', '.join(self.cfg.exclude)}" if self.cfg.exclude else "",
            self.writer.current_path,
            "on" if self.viewing else "off",
        )

    # --- zenoh callback thread -----------------------------------------------------------------

    def _on_sample(self, sample) -> None:
        recv = time.time_ns()
        key = str(sample.key_expr)
        if key == self.own_status_key and not self.cfg.record_own_status:
            return
        if self._exclude and any(e.intersects(sample.key_expr) for e in self._exclude):
            return
        data = sample.payload.to_bytes()
        with self._q_lock:
            if self._q_bytes + len(data) > self._q_limit:
                dropped = True
            else:
                dropped = False
                self._q_bytes += len(data)
        if dropped:
            self.count("dropped")
            return
        self._q.put((_RAW, key, recv, data, str(sample.encoding)))
        tail = key.split("/", 2)[-1] if key.count("/") >= 2 else key
        depth = _VIEW_DEPTH.get(tail) if self.viewing else None
        if depth is None and key.endswith("/status"):
            depth = _STATUS_DEPTH
        if depth is not None:
            with self._view_lock:
                dq = self._view_pending.get(key)
                if dq is None:
                    dq = self._view_pending[key] = collections.deque(maxlen=depth)
                if len(dq) == depth:
                    self.count("view_skipped")
                dq.append((recv, data))
                self._view_lock.notify()

    # --- writer thread -------------------------------------------------------------------------

    def _raw_handle(self, key: str, data: bytes, zenoh_encoding: str) -> int:
        schema, version, _ = peek_header(data)
        known = schema in BY_SCHEMA
        meta = {
            "key": key,
            "encoding": RAW_ENCODING,
            "schema_name": schema or "",
            "schema_version": str(version) if version is not None else "",
            "zenoh_encoding": zenoh_encoding,
        }
        h = self.writer.add_channel(
            ChannelDef(
                topic=key,
                message_encoding=RAW_ENCODING,
                schema_name=schema if known else "",
                schema_encoding="jsonschema" if known else "",
                schema_data=message_jsonschema(schema) if known else b"",
                metadata=meta,
            )
        )
        self._raw_handles[key] = h
        return h

    def _view_handle(self, view: viewing.View) -> int:
        s = viewing.foxglove_schema(view.schema)
        h = self.writer.add_channel(
            ChannelDef(
                topic=view.topic,
                message_encoding="protobuf",
                schema_name=s.name,
                schema_encoding=s.encoding,
                schema_data=bytes(s.data),
                metadata={"viewing": "true", "source": "plantnbv-record"},
            )
        )
        self._view_handles[view.topic] = h
        return h

    def _writer_loop(self) -> None:
        w = self.writer
        timeout = max(0.01, self.cfg.flush_interval_s / 4)
        n_raw = 0
        try:
            while True:
                try:
                    item = self._q.get(timeout=timeout)
                except queue.Empty:
                    w.maybe_flush()
                    continue
                kind = item[0]
                if kind == _RAW:
                    _, key, recv, data, zenc = item
                    with self._q_lock:
                        self._q_bytes -= len(data)
                    h = self._raw_handles.get(key)
                    if h is None:
                        h = self._raw_handle(key, data, zenc)
                    _, _, stamp = peek_header(data)
                    w.write(h, recv, stamp if stamp is not None else recv, data)
                    n_raw += 1
                    self.set_counter("messages", n_raw)
                    self.set_counter("bytes", w.bytes_in)
                elif kind == _VIEW:
                    _, view, log_time = item
                    h = self._view_handles.get(view.topic)
                    if h is None:
                        h = self._view_handle(view)
                    w.write(h, log_time, view.stamp_ns, view.data)
                    self.count("view_messages")
                elif kind == _META:
                    w.add_metadata(item[1], item[2])
                else:
                    break
                self.set_counter("files", len(w.files))
        except Exception as exc:  # disk full, permission lost: report, stop recording
            self._writer_error = exc
            self.log.error("writing %s failed: %s", w.current_path, exc)
            self.set_state("error", f"write failed: {exc}")
            self.stop_event.set()

    # --- viewing thread ------------------------------------------------------------------------

    def _view_loop(self) -> None:
        while True:
            with self._view_lock:
                while not any(self._view_pending.values()) and not self._view_stop:
                    self._view_lock.wait(0.2)
                if self._view_stop and not any(self._view_pending.values()):
                    return
                batch = []
                for key, dq in self._view_pending.items():
                    while dq:
                        batch.append((key, *dq.popleft()))
            batch.sort(key=lambda t: t[1])
            for key, recv, data in batch:
                self._view_one(key, recv, data)

    _view_stop = False

    def _view_one(self, key: str, recv: int, data: bytes) -> None:
        try:
            msg = codec.decode(data)
        except MessageError as exc:
            self._bad(key, exc)
            return
        if isinstance(msg, Status):
            self._learn_status(msg, recv)
            return
        if self._builder is None:
            return
        try:
            views = list(self._builder.build(cell_of(key) or "default", msg))
        except Exception as exc:  # a view must never stop recording
            self.count("view_errors")
            self.log.warning("viewing channel for %s failed: %s", key, exc)
            return
        for v in views:
            log_time = time.time_ns()
            self._q.put((_VIEW, v, log_time))
            if self.live is not None:
                try:
                    self.live.log(v, log_time)
                except Exception as exc:
                    self.count("live_errors")
                    self.log.debug("live view failed: %s", exc)

    def _learn_status(self, st: Status, recv: int) -> None:
        if self._builder is not None:
            self._builder.learn_status(st)
        cfg = json.dumps(st.config, sort_keys=True, default=str)
        if self._configs.get(st.node) == cfg:
            return
        self._configs[st.node] = cfg
        meta = {"node": st.node, "seen_ns": str(recv), "config": cfg}
        meta.update({f"config.{k}": v for k, v in _flatten(st.config).items()})
        self._q.put((_META, f"plantnbv.process.{st.node}", meta))
        scene = _find_key(st.config, ("scene", "seed", "scene_file"))
        if scene:
            self._q.put(
                (
                    _META,
                    "plantnbv.scene",
                    {**{k: str(v) for k, v in scene.items()}, "source": f"{st.node} status"},
                )
            )

    # --- lifecycle -----------------------------------------------------------------------------

    def run(self) -> None:
        """Record until SIGINT/SIGTERM, ``duration_s`` or a write error; then finish the file."""
        self.start()
        deadline = (
            time.monotonic() + self.cfg.duration_s if self.cfg.duration_s is not None else None
        )

        def step() -> None:
            if deadline is not None and time.monotonic() >= deadline:
                self.stop_event.set()
            self.stop_event.wait(0.05)

        try:
            self.spin(step)
        finally:
            self.finish()

    def finish(self) -> None:
        """Stop receiving, drain the queues, write the summary and close the file(s)."""
        for s in self._subs:
            try:
                s.undeclare()
            except Exception as exc:
                self.log.debug("undeclare: %s", exc)
        self._subs.clear()
        if self._view_thread.is_alive():
            with self._view_lock:
                self._view_stop = True
                self._view_lock.notify_all()
            self._view_thread.join(timeout=5)
        if self._writer_thread.is_alive():
            self._q.put((_STOP,))
            self._writer_thread.join(timeout=30)
        stats = {k: str(v) for k, v in self.counters.items()}
        stats["stop_time_ns"] = str(now_ns())
        try:
            if self._writer_error is None:
                self.writer.add_metadata("plantnbv.recorder_stats", stats)
        except Exception as exc:
            self.log.warning("could not write recorder stats: %s", exc)
        self.writer.close()
        if self.live is not None:
            self.live.stop()
        self.log.info(
            "wrote %d messages (%d raw) to %s",
            self.writer.messages_written,
            int(self.counters.get("messages", 0)),
            ", ".join(str(p) for p in self.writer.files),
        )

    @property
    def files(self) -> list[Path]:
        return list(self.writer.files)
