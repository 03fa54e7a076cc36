"""The replay node: a recording's raw channels back onto Zenoh, exact bytes, original timing.

Each raw (``msgpack``) message is published on its channel's topic (its original key, or the
same key in another cell with ``remap``) at ``t0 + (log_time - log_time0) / rate`` of a
monotonic clock; ``rate <= 0`` publishes as fast as possible. Viewing channels are not replayed
(a recorder listening to the replay makes them again); a channel with any other encoding is
skipped with one warning, and the rest replays. A truncated file replays up to its last complete
message.

Keys out: the recorded keys; ``plantnbv/<cell>/replay/status``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import remap_cell
from plantnbv.common.node import Node
from plantnbv.common.record.errors import RecordError
from plantnbv.common.record.reader import RAW_ENCODING, iter_channel_messages
from plantnbv.common.session import SessionConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlayerConfig:
    """Configuration of ``plantnbv-replay``.

    Attributes:
        file: the MCAP recording.
        rate: playback speed factor (1 = original timing; <= 0 = as fast as possible).
        loop: start again at the end.
        start_s: skip this much of the recording from its first message [s].
        duration_s: replay only this long after the start offset [s] (None: to the end).
        keys: only these key expressions (empty: all raw channels).
        exclude: not these key expressions.
        remap: publish into this cell instead of the recorded one.
        wait_match_s: before starting, wait up to this long for subscribers of every key [s].
    """

    file: str
    rate: float = 1.0
    loop: bool = False
    start_s: float = 0.0
    duration_s: float | None = None
    keys: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    remap: str | None = None
    wait_match_s: float = 1.0

    def __post_init__(self) -> None:
        if self.start_s < 0:
            raise ConfigError(f"--start must be >= 0 s, got {self.start_s}")
        if self.duration_s is not None and self.duration_s <= 0:
            raise ConfigError(f"--duration must be > 0 s, got {self.duration_s}")
        if self.wait_match_s < 0:
            raise ConfigError(f"wait_match_s must be >= 0, got {self.wait_match_s}")
        if self.remap is not None:
            remap_cell("plantnbv/x/y", self.remap)  # validates the cell name


def _keyexpr(text: str):
    import zenoh

    try:
        return zenoh.KeyExpr(text)
    except Exception as exc:
        raise ConfigError(f"invalid key expression {text!r}: {exc}") from None


def _summary_topics(path: str) -> list[tuple[str, str, dict]] | None:
    """(topic, encoding, metadata) of every channel from the file's summary, or None without one."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None:
            return None
        return [(c.topic, c.message_encoding, dict(c.metadata)) for c in summary.channels.values()]
    except Exception:  # no or damaged summary: channels are met while playing
        return None


class Player(Node):
    """The ``replay`` node (see module docstring).

    Args:
        config: what to replay and how.
        session: how to join the Zenoh network.
        cell: the cell of this node's status key (the remap cell when remapping).
        controls: an optional keyboard controller (:class:`.keyboard.KeyControl`).
    """

    def __init__(
        self, config: PlayerConfig, session: SessionConfig, cell: str = "default", controls=None
    ):
        super().__init__("replay", session, cell=config.remap or cell, config=dict(config.__dict__))
        self.cfg = config
        self.controls = controls
        self._keys = [_keyexpr(k) for k in config.keys]
        self._exclude = [_keyexpr(k) for k in config.exclude]
        self._pubs: dict[str, object] = {}
        self._topic_ok: dict[str, str | None] = {}  # topic → output key (None: not replayed)
        self._warned: set[str] = set()
        self.published = 0
        self.passes = 0

    # --- filtering -----------------------------------------------------------------------------

    def _route(self, topic: str, encoding: str, metadata: dict[str, str]) -> str | None:
        out = self._topic_ok.get(topic, "?")
        if out != "?":
            return out
        out = None
        if encoding != RAW_ENCODING:
            if metadata.get("viewing") != "true" and topic not in self._warned:
                self._warned.add(topic)
                self.log.warning(
                    "channel %s has message encoding %r, not %r: not replayed",
                    topic,
                    encoding,
                    RAW_ENCODING,
                )
        else:
            try:
                kx = _keyexpr(topic)
            except ConfigError as exc:
                self.log.warning(
                    "channel %r is not a valid key expression (%s): not replayed", topic, exc
                )
                kx = None
            wanted = kx is not None and (
                not self._keys or any(k.intersects(kx) for k in self._keys)
            )
            if wanted and not any(e.intersects(kx) for e in self._exclude):
                out = topic
                if self.cfg.remap:
                    try:
                        out = remap_cell(topic, self.cfg.remap)
                    except ConfigError:
                        self.log.warning(
                            "channel %s has no cell to remap: replayed unchanged", topic
                        )
        self._topic_ok[topic] = out
        return out

    def _publisher(self, key: str):
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.publisher(key, drop=False)
        return pub

    def prepare(self) -> None:
        """Declare the publishers known from the summary and wait for their subscribers."""
        topics = _summary_topics(self.cfg.file)
        if not topics:
            return
        keys = [k for k in (self._route(t, e, md) for t, e, md in topics) if k]
        for k in keys:
            self._publisher(k)
        deadline = time.monotonic() + self.cfg.wait_match_s
        while time.monotonic() < deadline and not self.stop_event.is_set():
            try:
                if all(p.matching_status.matching for p in self._pubs.values()):
                    break
            except Exception:
                break
            time.sleep(0.01)

    # --- playback ------------------------------------------------------------------------------

    def _wait_until(self, target: float) -> bool:
        """Sleep until monotonic ``target``; False if stopped. Handles pause (shifts nothing)."""
        while True:
            if self.stop_event.is_set():
                return False
            now = time.monotonic()
            if now >= self._next_status:
                self.publish_status()
                self._next_status = now + self.status_period_s
            left = target - now
            if left <= 0:
                return True
            time.sleep(min(left - 0.0005, 0.05) if left > 0.0015 else 0)

    def _one_pass(self) -> int:
        cfg = self.cfg
        n = 0
        t0_log = None
        start_ns = end_ns = None
        first_pub_log = None
        wall0 = 0.0
        for ch, msg in iter_channel_messages(cfg.file, warn=self.log.warning):
            if self.stop_event.is_set():
                break
            if t0_log is None:
                t0_log = msg.log_time
                start_ns = t0_log + int(cfg.start_s * 1e9)
                end_ns = (
                    start_ns + int(cfg.duration_s * 1e9) if cfg.duration_s is not None else None
                )
            if msg.log_time < start_ns:
                continue
            if end_ns is not None and msg.log_time > end_ns:
                break
            key = self._route(ch.topic, ch.message_encoding, ch.metadata)
            if key is None:
                continue
            first = first_pub_log is None
            if first:
                first_pub_log = msg.log_time
                wall0 = time.monotonic()
            if self.controls is not None:
                shift = self.controls.gate(self.stop_event)
                wall0 += shift
                if self.controls.quit:
                    self.stop_event.set()
                    break
            if cfg.rate > 0:
                target = wall0 + (msg.log_time - first_pub_log) / 1e9 / cfg.rate
                if not self._wait_until(target):
                    break
            self._publisher(key).put(msg.data)
            if first:
                # the first put on a link can take tens of ms (zenoh sets up its batch buffers);
                # the schedule starts when it has gone out, so that the rest keep their spacing
                wall0 = time.monotonic()
            n += 1
            self.published += 1
            if self.published % 256 == 0:
                self.set_counter("published", self.published)
        self.set_counter("published", self.published)
        return n

    def run(self) -> int:
        """Replay (looping if configured) until the end, ``q`` or SIGINT/SIGTERM.

        Returns:
            The number of messages published.

        Raises:
            RecordError: the file holds no raw channel to replay.
            McapFormatError: not an MCAP file.
        """
        self.install_signal_handlers()
        self.set_state("ok")
        self._next_status = 0.0
        self.prepare()
        while not self.stop_event.is_set():
            n = self._one_pass()
            self.passes += 1
            if n == 0 and self.passes == 1 and not self.stop_event.is_set():
                if any(v is not None for v in self._topic_ok.values()):
                    self.log.warning("nothing to replay in the selected range of %s", self.cfg.file)
                    break
                raise RecordError(
                    f"{self.cfg.file}: no raw ({RAW_ENCODING}) channel to replay"
                    + (" with the selected keys" if self._keys or self._exclude else "")
                    + f"; channels seen: {sorted(self._topic_ok) or 'none'}"
                )
            if not self.cfg.loop or n == 0:
                break
        self.log.info("published %d messages (%d pass(es))", self.published, self.passes)
        return self.published
