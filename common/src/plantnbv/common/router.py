"""``plantnbv-router``: a Zenoh session in router mode that routes between hosts.

No ``zenohd`` ships on PyPI; a Python session opened with ``mode: "router"`` routes between
the client (and peer) sessions connected to it (docs/deploy.md), so this small process is the
hub of a multi-host deployment (docs/deploy.md).

Keys out: ``plantnbv/<cell>/<name>/status`` (Status, 1 Hz) with counters ``uptime_s``,
``transports`` (sessions connected to this router), ``peers``, ``routers``, ``alive_nodes``
(liveliness tokens ``plantnbv/*/alive/*`` it can see, all cells), ``transport_opened`` and
``transport_closed`` (events since start); liveliness token ``plantnbv/<cell>/alive/<name>``.

Usage::

    plantnbv-router                                  # listens on tcp/0.0.0.0:7447
    plantnbv-router --listen tcp/198.18.0.1:7447 --zenoh-config deploy/zenoh/router-tls.json5
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from typing import Any

from plantnbv.common.cli_util import add_common_args, run_main, setup_logging
from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import check_segment
from plantnbv.common.node import Node
from plantnbv.common.session import DEFAULT_PORT, SessionConfig

DEFAULT_LISTEN = f"tcp/0.0.0.0:{DEFAULT_PORT}"


@dataclasses.dataclass(frozen=True)
class RouterConfig:
    """Configuration of the router process.

    Attributes:
        name: node name in the status/liveliness keys.
        status_period_s: status publication period [s].
        count_alive: count the plantnbv liveliness tokens seen (one liveliness query per status).
    """

    name: str = "router"
    status_period_s: float = 1.0
    count_alive: bool = True

    def __post_init__(self) -> None:
        check_segment(self.name, "router name")
        if not self.status_period_s > 0:
            raise ConfigError(f"status_period_s {self.status_period_s!r} must be > 0")


class RouterNode(Node):
    """A router-mode session with the plantnbv status and liveliness conventions."""

    def __init__(self, session: SessionConfig, cell: str, cfg: RouterConfig) -> None:
        if session.mode != "router":
            raise ConfigError(f"plantnbv-router needs --mode router, got {session.mode!r}")
        super().__init__(
            cfg.name,
            session,
            cell=cell,
            config={"router": dataclasses.asdict(cfg), "session": session.as_dict()},
            status_period_s=cfg.status_period_s,
        )
        self.cfg = cfg
        self._t0 = time.monotonic()
        self._next_poll = 0.0
        self.counters.update({"transport_opened": 0, "transport_closed": 0})
        self._events = None
        with contextlib.suppress(Exception):  # listener API is recent; counting is optional
            self._events = self.hold(
                self.session.info.declare_transport_events_listener(self._on_transport_event)
            )
        self.log.info("router %s listening on %s", self.session.zid(), list(session.listen))

    def _on_transport_event(self, event: Any) -> None:
        kind = str(getattr(event, "kind", "")).lower()
        if "put" in kind or "open" in kind:
            self.count("transport_opened")
        elif "delete" in kind or "close" in kind:
            self.count("transport_closed")

    def _poll(self) -> None:
        """One status refresh, after blocking until it is due (the router idles in between)."""
        if self.stop_event.wait(max(0.0, self._next_poll - time.monotonic())):
            return
        now = time.monotonic()
        self._next_poll = now + self.status_period_s
        self.set_counter("uptime_s", round(now - self._t0, 1))
        info = self.session.info
        with contextlib.suppress(Exception):
            self.set_counter("peers", len(list(info.peers_zid())))
            self.set_counter("routers", len(list(info.routers_zid())))
        with contextlib.suppress(Exception):
            self.set_counter("transports", len(list(info.transports())))
        if self.cfg.count_alive:
            try:
                replies = self.session.liveliness().get("plantnbv/*/alive/*", timeout=0.5)
                self.set_counter("alive_nodes", sum(1 for r in replies if r.ok is not None))
            except Exception as exc:  # never let a status detail stop the router
                self.log.debug("liveliness query failed: %s", exc)

    def run(self) -> None:
        """Route until SIGINT/SIGTERM; the status is refreshed once per ``status_period_s``."""
        self.spin(self._poll, period_s=0.1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plantnbv-router",
        description="Zenoh router for a multi-host plantnbv deployment (docs/deploy.md).",
    )
    add_common_args(p, default_mode="router")
    p.add_argument("--name", default="router", help="node name in status keys (default: router)")
    p.add_argument(
        "--status-period-s", type=float, default=1.0, help="status period [s] (default: 1)"
    )
    p.add_argument(
        "--no-count-alive",
        action="store_true",
        help="do not count liveliness tokens in the status",
    )
    return p


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    if not args.listen and not args.zenoh_config:
        args.listen = [DEFAULT_LISTEN]
    session = SessionConfig.from_args(args)
    cfg = RouterConfig(
        name=args.name,
        status_period_s=args.status_period_s,
        count_alive=not args.no_count_alive,
    )
    node = RouterNode(session, args.cell, cfg)
    try:
        node.run()
    finally:
        node.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console entry point of ``plantnbv-router``."""
    return run_main(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
