"""Launch specifications: which processes to start on this host, with which flags.

A launch file is TOML (docs/deploy.md has the full reference)::

    [launch]
    name = "one-host"
    cell = "default"          # --cell of every process (per-process override: cell = ...)
    log_level = "info"
    stop_timeout_s = 5.0      # SIGTERM → SIGKILL grace per process [s]

    [session]                 # Zenoh session flags of every role process
    mode = "client"
    connect = ["tcp/127.0.0.1:7447"]

    [[process]]
    name = "router"
    role = "router"           # edge | planner | arm | wam-sim | record | router
    session = { mode = "router", listen = ["tcp/127.0.0.1:7447"], connect = [] }
    restart = "always"        # never | on-failure | always

    [[process]]
    name = "edge"
    role = "edge"
    args = ["--camera", "sim", "--scene", "occlusion"]
    start_delay_s = 0.5

A process has either a ``role`` (a plantnbv console script; the session flags, ``--cell`` and
``--log-level`` are appended to its ``args``) or a raw ``command`` (a list, started as is;
``pass_session = true`` appends the same flags).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import check_segment
from plantnbv.common.session import SessionConfig
from plantnbv.system.deploy.errors import DeployError

#: role → (console script, leading subcommand arguments)
ROLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "edge": ("plantnbv-edge", ("run",)),
    "planner": ("plantnbv-planner", ("run",)),
    "arm": ("plantnbv-arm", ("run",)),
    "wam-sim": ("plantnbv-arm", ("wam-sim",)),
    "record": ("plantnbv-record", ()),
    "router": ("plantnbv-router", ()),
}
RESTART_POLICIES = ("never", "on-failure", "always")
LOG_LEVELS = ("debug", "info", "warning", "error")
_SESSION_KEYS = {
    "mode",
    "connect",
    "listen",
    "zenoh_config",
    "cfg",
    "multicast_scouting",
    "shm",
}


def script_path(script: str) -> str:
    """The console script next to the running interpreter (a venv), else on ``PATH``.

    Raises:
        DeployError: the script is nowhere to be found.
    """
    import shutil

    local = Path(sys.executable).parent / script
    if local.exists():
        return str(local)
    found = shutil.which(script)
    if found is None:
        raise DeployError(
            f"console script {script!r} not found next to {sys.executable} nor on PATH; "
            "install the package of that role (see docs/deploy.md)"
        )
    return found


def session_from_table(
    table: dict[str, Any], base: SessionConfig | None = None, where: str = "session"
) -> SessionConfig:
    """A :class:`SessionConfig` from a ``[session]`` table merged over ``base``.

    Raises:
        DeployError: unknown key or bad value, naming ``where``.
    """
    unknown = sorted(set(table) - _SESSION_KEYS)
    if unknown:
        raise DeployError(f"{where}: unknown keys {unknown}; known: {sorted(_SESSION_KEYS)}")
    b = base or SessionConfig()
    try:
        return SessionConfig(
            mode=table.get("mode", b.mode),
            connect=tuple(table.get("connect", b.connect)),
            listen=tuple(table.get("listen", b.listen)),
            multicast_scouting=bool(table.get("multicast_scouting", b.multicast_scouting)),
            shared_memory=table.get("shm", b.shared_memory),
            config_file=table.get("zenoh_config", b.config_file),
            overrides=tuple(table.get("cfg", b.overrides)),
        )
    except (ConfigError, TypeError) as exc:
        raise DeployError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class ProcessSpec:
    """One supervised child process.

    Attributes:
        name: unique name in the launch (log prefix).
        role: a key of :data:`ROLES`, or None with ``command``.
        command: raw argv when there is no role.
        args: arguments after the role's subcommand (or after ``command``).
        session: Zenoh session flags appended for roles (and commands with ``pass_session``).
        pass_session: append the session flags, ``--cell`` and ``--log-level``.
        cell: ``--cell`` value.
        log_level: ``--log-level`` value.
        restart: never | on-failure (exit code ≠ 0 or a signal) | always.
        max_restarts: restarts allowed within ``restart_window_s`` before giving up.
        restart_window_s: window over which restarts are counted [s].
        restart_delay_s: wait before a restart [s].
        start_delay_s: wait after the previous process started before starting this one [s].
        required: when it gives up (or exits without restart), stop the whole launch.
        stop_timeout_s: SIGTERM → SIGKILL grace [s].
        env: extra environment variables.
        log_file: append the child's stdout+stderr to this file (None: inherit).
    """

    name: str
    role: str | None = None
    command: tuple[str, ...] | None = None
    args: tuple[str, ...] = ()
    session: SessionConfig = field(default_factory=SessionConfig)
    pass_session: bool = True
    cell: str = "default"
    log_level: str = "info"
    restart: str = "on-failure"
    max_restarts: int = 5
    restart_window_s: float = 60.0
    restart_delay_s: float = 1.0
    start_delay_s: float = 0.0
    required: bool = False
    stop_timeout_s: float = 5.0
    env: dict[str, str] = field(default_factory=dict)
    log_file: str | None = None

    def __post_init__(self) -> None:
        try:
            check_segment(self.name, "process name")
            check_segment(self.cell, "cell")
        except ConfigError as exc:
            raise DeployError(str(exc)) from None
        if (self.role is None) == (self.command is None):
            raise DeployError(f"process {self.name!r}: give exactly one of role or command")
        if self.role is not None and self.role not in ROLES:
            raise DeployError(
                f"process {self.name!r}: role {self.role!r} must be one of {sorted(ROLES)}"
            )
        if self.command is not None and (
            not self.command or not all(isinstance(c, str) for c in self.command)
        ):
            raise DeployError(
                f"process {self.name!r}: command {self.command!r} must be a non-empty string list"
            )
        if not all(isinstance(a, str) for a in self.args):
            raise DeployError(f"process {self.name!r}: args {self.args!r} must be strings")
        if self.restart not in RESTART_POLICIES:
            raise DeployError(
                f"process {self.name!r}: restart {self.restart!r} must be one of {RESTART_POLICIES}"
            )
        if self.log_level not in LOG_LEVELS:
            raise DeployError(
                f"process {self.name!r}: log_level {self.log_level!r} must be one of {LOG_LEVELS}"
            )
        for fname in ("restart_delay_s", "start_delay_s", "stop_timeout_s", "restart_window_s"):
            v = getattr(self, fname)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise DeployError(f"process {self.name!r}: {fname} {v!r} must be a number ≥ 0")
        if not (isinstance(self.max_restarts, int) and self.max_restarts >= 0):
            raise DeployError(
                f"process {self.name!r}: max_restarts {self.max_restarts!r} must be an int ≥ 0"
            )

    def argv(self) -> list[str]:
        """The full command line of the child.

        Raises:
            DeployError: the role's console script is not installed.
        """
        if self.role is not None:
            script, sub = ROLES[self.role]
            out = [script_path(script), *sub, *self.args]
        else:
            out = [*(self.command or ()), *self.args]
        if self.pass_session:
            out += self.session.to_args()
            out += ["--cell", self.cell, "--log-level", self.log_level]
        return out


@dataclass(frozen=True)
class LaunchSpec:
    """All processes of one host, started in order and stopped in reverse order."""

    name: str
    processes: tuple[ProcessSpec, ...]

    def __post_init__(self) -> None:
        if not self.processes:
            raise DeployError(f"launch {self.name!r} has no [[process]] entries")
        names = [p.name for p in self.processes]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DeployError(f"launch {self.name!r}: duplicate process names {dup}")


_PROCESS_KEYS = {f.name for f in dataclasses.fields(ProcessSpec)}


def _resolve_path(value: str | None, base_dir: Path) -> str | None:
    if value is None or os.path.isabs(value):
        return value
    candidate = base_dir / value
    return str(candidate) if candidate.exists() else value


def parse_launch(
    data: dict[str, Any],
    base_dir: Path | None = None,
    session_override: dict[str, Any] | None = None,
    cell: str | None = None,
    log_level: str | None = None,
) -> LaunchSpec:
    """Build a :class:`LaunchSpec` from a parsed launch-file dict.

    Args:
        data: the TOML document.
        base_dir: directory that relative ``zenoh_config`` / ``log_file`` paths are resolved from.
        session_override: session keys from the command line, applied over ``[session]``.
        cell: ``--cell`` from the command line (over ``[launch].cell``).
        log_level: ``--log-level`` from the command line.

    Raises:
        DeployError: an unknown key or a bad value, naming where.
    """
    base_dir = base_dir or Path.cwd()
    unknown = sorted(set(data) - {"launch", "session", "process"})
    if unknown:
        raise DeployError(f"launch file: unknown top-level tables {unknown}")
    head = dict(data.get("launch", {}))
    known_head = {"name", "cell", "log_level", "stop_timeout_s", "restart", "log_dir"}
    bad = sorted(set(head) - known_head)
    if bad:
        raise DeployError(f"[launch]: unknown keys {bad}; known: {sorted(known_head)}")
    table = dict(data.get("session", {}))
    if session_override:
        table.update(session_override)
    if "zenoh_config" in table:
        table["zenoh_config"] = _resolve_path(table["zenoh_config"], base_dir)
    default_session = session_from_table(table, where="[session]")
    procs_raw = data.get("process", [])
    if not isinstance(procs_raw, list):
        raise DeployError("launch file: 'process' must be an array of tables ([[process]])")
    procs = []
    for i, raw in enumerate(procs_raw):
        where = f"[[process]] #{i + 1} ({raw.get('name', '?')})"
        raw = dict(raw)
        bad = sorted(set(raw) - _PROCESS_KEYS)
        if bad:
            raise DeployError(f"{where}: unknown keys {bad}; known: {sorted(_PROCESS_KEYS)}")
        sess_tab = dict(raw.pop("session", {}))
        if "zenoh_config" in sess_tab:
            sess_tab["zenoh_config"] = _resolve_path(sess_tab["zenoh_config"], base_dir)
        raw["session"] = session_from_table(sess_tab, default_session, where=f"{where} session")
        raw.setdefault("cell", cell or head.get("cell", "default"))
        if cell is not None:
            raw["cell"] = cell
        raw.setdefault("log_level", log_level or head.get("log_level", "info"))
        raw.setdefault("stop_timeout_s", head.get("stop_timeout_s", 5.0))
        raw.setdefault("restart", head.get("restart", "on-failure"))
        if "command" in raw:
            raw["command"] = tuple(raw["command"])
            raw.setdefault("pass_session", False)
        if "args" in raw:
            raw["args"] = tuple(str(a) for a in raw["args"])
        if "log_file" not in raw and head.get("log_dir"):
            raw["log_file"] = str(Path(head["log_dir"]) / f"{raw.get('name', i)}.log")
        if raw.get("log_file"):
            lf = Path(raw["log_file"])
            raw["log_file"] = str(lf if lf.is_absolute() else base_dir / lf)
        try:
            procs.append(ProcessSpec(**raw))
        except TypeError as exc:
            raise DeployError(f"{where}: {exc}") from None
    return LaunchSpec(name=str(head.get("name", "launch")), processes=tuple(procs))


def load_launch_file(path: str | Path, **kwargs: Any) -> LaunchSpec:
    """Read and validate a TOML launch file (see :func:`parse_launch` for ``kwargs``).

    Raises:
        DeployError: the file is missing, not TOML, or invalid.
    """
    p = Path(path)
    if not p.is_file():
        raise DeployError(f"launch file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DeployError(f"launch file {str(p)!r} is not valid TOML: {exc}") from None
    return parse_launch(data, base_dir=p.resolve().parent, **kwargs)
