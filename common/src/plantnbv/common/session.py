"""Zenoh session configuration shared by every process.

The flags (``--mode``, ``--connect``, ``--listen``, ``--config``, ``--cfg KEY:VALUE``,
``--no-multicast-scouting``, ``--shm``) follow zenoh-python's examples; the config is built with
``zenoh.Config.insert_json5``. Multicast scouting is off by default: it is unreliable in
containers and CI (docs/deploy.md), so endpoints are explicit.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
from dataclasses import dataclass, field
from typing import Any

from plantnbv.common.errors import ConfigError

DEFAULT_PORT = 7447
#: where a one-host system listens (``plantnbv demo``, ``deploy/one-host.toml``) and where
#: ``plantnbv-record`` / ``plantnbv-replay`` connect when given no endpoint
LOCAL_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class SessionConfig:
    """How a process joins the Zenoh network.

    Attributes:
        mode: peer, client or router.
        connect: endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
        listen: endpoints to listen on.
        multicast_scouting: discover peers by UDP multicast (off by default).
        shared_memory: allow Zenoh's same-host shared-memory transport (None: Zenoh's default).
        config_file: a Zenoh JSON5 config file loaded first.
        overrides: ``KEY:VALUE`` pairs (VALUE is JSON5) applied last.
        connect_retry_s: how long to keep retrying when no ``connect`` endpoint answers yet
            (a client started before its router) before giving up [s].
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    shared_memory: bool | None = None
    config_file: str | None = None
    overrides: tuple[str, ...] = field(default_factory=tuple)
    connect_retry_s: float = 30.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"session mode {self.mode!r} must be one of {MODES}")
        for ep in (*self.connect, *self.listen):
            if not isinstance(ep, str) or "/" not in ep:
                raise ConfigError(f"endpoint {ep!r} must look like tcp/HOST:PORT")
        for ov in self.overrides:
            if ":" not in ov:
                raise ConfigError(f"--cfg {ov!r} must be KEY:VALUE (VALUE in JSON5)")

    @classmethod
    def from_args(cls, ns: argparse.Namespace) -> SessionConfig:
        """Build from the flags added by :func:`add_session_args`."""
        return cls(
            mode=ns.mode,
            connect=tuple(ns.connect or ()),
            listen=tuple(ns.listen or ()),
            multicast_scouting=bool(ns.multicast_scouting),
            shared_memory=ns.shm,
            config_file=ns.zenoh_config,
            overrides=tuple(ns.cfg or ()),
            connect_retry_s=getattr(ns, "connect_retry_s", 30.0),
        )

    @classmethod
    def from_args_or_local(cls, ns: argparse.Namespace) -> SessionConfig:
        """:meth:`from_args`, connecting to :data:`LOCAL_ENDPOINT` when no endpoint is given.

        A tool run next to a one-host system (``plantnbv demo``, ``plantnbv launch --file
        deploy/one-host.toml``) then joins it with no flags; as a peer it keeps trying in the
        background while nothing listens there.
        """
        cfg = cls.from_args(ns)
        if cfg.connect or cfg.listen or cfg.config_file or cfg.multicast_scouting:
            return cfg
        return dataclasses.replace(cfg, connect=(LOCAL_ENDPOINT,))

    @classmethod
    def loopback(cls, port: int, listen: bool = False, mode: str = "peer") -> SessionConfig:
        """A session on ``tcp/127.0.0.1:<port>``: listening there, or connecting to it."""
        ep = (f"tcp/127.0.0.1:{port}",)
        return cls(mode=mode, listen=ep if listen else (), connect=() if listen else ep)

    def to_args(self) -> list[str]:
        """The command-line flags that reproduce this config (to start a child process)."""
        out = ["--mode", self.mode]
        for ep in self.connect:
            out += ["--connect", ep]
        for ep in self.listen:
            out += ["--listen", ep]
        if self.multicast_scouting:
            out.append("--multicast-scouting")
        if self.shared_memory is not None:
            out.append("--shm" if self.shared_memory else "--no-shm")
        if self.config_file:
            out += ["--zenoh-config", self.config_file]
        for ov in self.overrides:
            out += ["--cfg", ov]
        if self.connect_retry_s != 30.0:
            out += ["--connect-retry-s", repr(self.connect_retry_s)]
        return out

    def to_zenoh(self) -> Any:
        """The ``zenoh.Config`` for this session."""
        import zenoh

        if self.config_file:
            if not os.path.exists(self.config_file):
                raise ConfigError(f"zenoh config file {self.config_file!r} does not exist")
            try:
                conf = zenoh.Config.from_file(self.config_file)
            except Exception as exc:
                raise ConfigError(f"zenoh config file {self.config_file!r}: {exc}") from None
        else:
            conf = zenoh.Config()
        try:
            conf.insert_json5("mode", json.dumps(self.mode))
            if self.connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            if self.listen:
                conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
            if self.shared_memory is not None:
                conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
            for ov in self.overrides:
                key, value = ov.split(":", 1)
                conf.insert_json5(key, value)
        except Exception as exc:
            raise ConfigError(f"invalid zenoh configuration: {exc}") from None
        return conf

    def as_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "connect": list(self.connect),
            "listen": list(self.listen),
            "multicast_scouting": self.multicast_scouting,
            "shared_memory": self.shared_memory,
            "config_file": self.config_file,
            "overrides": list(self.overrides),
            "connect_retry_s": self.connect_retry_s,
        }


def add_session_args(parser: argparse.ArgumentParser, default_mode: str = "peer") -> None:
    """Add the shared Zenoh flags to a parser (``default_mode``: the mode without ``--mode``)."""
    g = parser.add_argument_group("zenoh session")
    g.add_argument(
        "--mode",
        choices=MODES,
        default=default_mode,
        help=f"zenoh session mode (default: {default_mode})",
    )
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable)",
    )
    g.add_argument(
        "--multicast-scouting",
        action="store_true",
        help="enable UDP multicast peer discovery (off by default)",
    )
    shm = g.add_mutually_exclusive_group()
    shm.add_argument(
        "--shm",
        dest="shm",
        action="store_true",
        default=None,
        help="enable shared-memory transport",
    )
    shm.add_argument(
        "--no-shm", dest="shm", action="store_false", help="disable shared-memory transport"
    )
    g.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh JSON5 configuration file")
    g.add_argument(
        "--connect-retry-s",
        type=float,
        default=30.0,
        metavar="S",
        help="keep retrying unreachable --connect endpoints this long at start (default 30)",
    )
    g.add_argument(
        "--cfg",
        action="append",
        metavar="KEY:VALUE",
        help="zenoh config override, VALUE in JSON5 (repeatable)",
    )


def open_session(cfg: SessionConfig) -> Any:
    """Open a Zenoh session; use as a context manager or close it in ``finally``."""
    import time

    import zenoh

    deadline = time.monotonic() + max(0.0, cfg.connect_retry_s)
    delay_s = 0.1
    while True:
        try:
            return zenoh.open(cfg.to_zenoh())
        except ConfigError:
            raise
        except Exception as exc:
            # The configuration was valid (to_zenoh checked it), so with connect endpoints the
            # cause is that they are not up yet: wait for them, as a process started before its
            # router must. Without connect endpoints (a listener) it fails at once.
            if cfg.connect and time.monotonic() < deadline:
                time.sleep(delay_s)
                delay_s = min(1.0, delay_s * 2)
                continue
            raise ConfigError(f"could not open zenoh session ({cfg.as_dict()}): {exc}") from None


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and the demo)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def undeclare_all(*handles: Any) -> None:
    """Undeclare Zenoh entities (publishers, subscribers, tokens, queryables) in order, ignoring
    the ones that fail (already undeclared, or their session is closing)."""
    for h in handles:
        with contextlib.suppress(Exception):
            h.undeclare()
