"""What the supervisor hears of its roles: their Status messages, as one line per change.

A role reports its state (``ok``, ``degraded``, ``error``, ``stopping``, ...) and a message in
its :class:`~plantnbv.common.messages.Status` on ``plantnbv/<cell>/<node>/status``.
:class:`StatusWatcher` joins the launch's Zenoh network with its own session (in a background
thread: the router may be one of the children, still starting) and reports each change of a
node's state, e.g. ``arm: ok -> degraded (heartbeat lost ...)`` and ``arm: degraded -> ok``
(recovered). :func:`state_changes` is its pure core.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from typing import Any

from plantnbv.common import codec
from plantnbv.common.errors import PlantNBVError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import Status
from plantnbv.common.session import SessionConfig, open_session
from plantnbv.system.deploy.spec import LaunchSpec

log = logging.getLogger("plantnbv.launch")

#: states a role is healthy in; a change out of them is a fault, back into them a recovery
HEALTHY = ("ok", "starting")


@dataclasses.dataclass(frozen=True)
class StateChange:
    """A node's state changed."""

    node: str
    old: str | None  # None: first status seen
    new: str
    message: str

    @property
    def recovered(self) -> bool:
        return self.old is not None and self.old not in HEALTHY and self.new in HEALTHY

    @property
    def faulted(self) -> bool:
        return self.new not in HEALTHY and self.new != "stopping"

    def describe(self) -> str:
        what = " (recovered)" if self.recovered else ""
        text = f": {self.message}" if self.message and (self.faulted or self.recovered) else ""
        return f"{self.node}: {self.old or 'up'} -> {self.new}{what}{text}"


def state_changes(last: dict[str, str], status: Status) -> StateChange | None:
    """The change ``status`` makes to the states in ``last`` (updated), or None."""
    old = last.get(status.node)
    if old == status.state:
        return None
    last[status.node] = status.state
    return StateChange(status.node, old, status.state, status.message)


def watcher_session(spec: LaunchSpec) -> SessionConfig | None:
    """How a supervisor of ``spec`` joins its network: the roles' endpoints (None: no way)."""
    procs = [p for p in spec.processes if p.role != "router"] or list(spec.processes)
    if not procs:
        return None
    base = procs[0].session
    connect = base.connect
    if not connect:
        routers = [p for p in spec.processes if p.role == "router"]
        listen = [ep for p in (routers or procs[:1]) for ep in p.session.listen]
        connect = tuple(ep.replace("0.0.0.0", "127.0.0.1") for ep in listen)
    if not connect:
        return None  # a peer without endpoints: only multicast scouting would find it
    return dataclasses.replace(
        base, mode="client" if base.mode == "client" else "peer", connect=connect, listen=()
    )


class StatusWatcher:
    """Reports the state changes of the roles of a launch.

    Args:
        spec: the launch.
        report: called with each change (default: a log line; warnings for faults).
    """

    def __init__(self, spec: LaunchSpec, report: Callable[[StateChange], None] | None = None):
        self.spec = spec
        self.report = report or self._log
        self.changes: list[StateChange] = []
        self._last: dict[str, str] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._session: Any = None
        self._subs: list[Any] = []
        self._thread: threading.Thread | None = None

    @staticmethod
    def _log(change: StateChange) -> None:
        level = logging.WARNING if change.faulted else logging.INFO
        log.log(level, "status %s", change.describe())

    def _on_status(self, sample: Any) -> None:
        try:
            st = codec.decode(sample.payload.to_bytes(), Status)
        except PlantNBVError:
            return
        with self._lock:
            change = state_changes(self._last, st)
            if change is not None:
                self.changes.append(change)
        if change is not None:
            self.report(change)

    def _run(self, cfg: SessionConfig) -> None:
        try:
            session = open_session(dataclasses.replace(cfg, connect_retry_s=60.0))
        except PlantNBVError as exc:
            log.warning("cannot watch the roles' status: %s", exc)
            return
        if self._stop.is_set():
            session.close()
            return
        self._session = session
        cells = {p.cell for p in self.spec.processes}
        self._subs = [
            session.declare_subscriber(Keys(c).all_status, self._on_status) for c in cells
        ]

    def start(self) -> bool:
        """Join in the background; False when the launch gives no endpoint to join."""
        cfg = watcher_session(self.spec)
        if cfg is None:
            return False
        self._thread = threading.Thread(target=self._run, args=(cfg,), daemon=True)
        self._thread.start()
        return True

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._session is not None:
            self._session.close()
            self._session = None
