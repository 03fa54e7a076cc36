"""``plantnbv launch``: start one role, or a launch file of several, and supervise them.

Examples (docs/deploy.md)::

    plantnbv launch --role edge --connect tcp/198.18.0.1:7447 -- --camera sim --scene occlusion
    plantnbv launch --role planner --connect tcp/198.18.0.1:7447
    plantnbv launch --file deploy/one-host.toml

With ``--role`` the session flags given here (``--connect`` implies ``--mode client`` unless
``--mode`` is given), ``--cell`` and ``--log-level`` are passed to the role's console script;
role arguments follow ``--`` (or, when the umbrella CLI parses with ``parse_known_args``,
anywhere). With ``--file`` the same flags, when given, override the file's ``[session]`` table, and
``--listen`` moves the file's router to another endpoint (:func:`with_router_endpoints`). The
supervisor prints each role's state changes (fault, degraded, recovered) from their Status.
The umbrella CLI wires it with :func:`add_launch_parser` and :func:`run_launch`; the module also
runs on its own: ``python -m plantnbv.system.launch ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

from plantnbv.common.cli_util import add_common_args, run_main, setup_logging
from plantnbv.system.deploy.errors import DeployError
from plantnbv.system.deploy.spec import (
    RESTART_POLICIES,
    ROLES,
    LaunchSpec,
    ProcessSpec,
    load_launch_file,
    session_from_table,
)
from plantnbv.system.deploy.supervisor import Supervisor

_DESCRIPTION = "Start plantnbv roles on this host and supervise them (restart, clean stop)."


def _configure(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--role", choices=sorted(ROLES), help="start one role")
    what.add_argument("--file", metavar="LAUNCH.toml", help="start the processes of a launch file")
    add_common_args(p)
    # None = "not given": a launch file keeps its own values, --role derives the mode.
    p.set_defaults(mode=None, cell=None, log_level=None)
    p.add_argument(
        "--restart",
        choices=RESTART_POLICIES,
        default=None,
        help="--role: restart policy (default: on-failure)",
    )
    p.add_argument(
        "--max-restarts", type=int, default=5, help="--role: restarts per minute before giving up"
    )
    p.add_argument("--name", default=None, help="--role: process name (default: the role)")
    p.add_argument(
        "--dry-run", action="store_true", help="print the command lines and exit without starting"
    )
    p.add_argument(
        "--no-watch-status",
        action="store_true",
        help="do not print the roles' state changes (fault, degraded, recovered)",
    )
    p.add_argument(
        "role_args",
        nargs=argparse.REMAINDER,
        help="arguments for the role, after '--' (e.g. -- --camera sim --scene occlusion)",
    )
    return p


def add_launch_parser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add the ``launch`` subcommand to the umbrella CLI's subparsers; returns its parser."""
    p = subparsers.add_parser("launch", help=_DESCRIPTION, description=_DESCRIPTION)
    return _configure(p)


def _session_table(args: argparse.Namespace) -> dict[str, Any]:
    t: dict[str, Any] = {}
    if getattr(args, "mode", None):
        t["mode"] = args.mode
    if getattr(args, "connect", None):
        t["connect"] = list(args.connect)
    if getattr(args, "listen", None):
        t["listen"] = list(args.listen)
    if getattr(args, "zenoh_config", None):
        t["zenoh_config"] = args.zenoh_config
    if getattr(args, "cfg", None):
        t["cfg"] = list(args.cfg)
    if getattr(args, "multicast_scouting", False):
        t["multicast_scouting"] = True
    if getattr(args, "shm", None) is not None:
        t["shm"] = args.shm
    return t


def build_spec(args: argparse.Namespace) -> LaunchSpec:
    """The :class:`LaunchSpec` that ``args`` (from :func:`add_launch_parser`) describe.

    Raises:
        DeployError: bad flags or launch file.
    """
    table = _session_table(args)
    role_args = list(getattr(args, "role_args", None) or [])
    if role_args and role_args[0] == "--":
        role_args = role_args[1:]
    if args.file:
        if role_args:
            raise DeployError(f"--file takes no role arguments, got {role_args}")
        listen = table.pop("listen", None)
        spec = load_launch_file(
            args.file, session_override=table, cell=args.cell, log_level=args.log_level
        )
        return with_router_endpoints(spec, listen, connect_given="connect" in table)
    if "mode" not in table:
        if args.role == "router":
            table["mode"] = "router"
        else:
            table["mode"] = "client" if table.get("connect") else "peer"
    session = session_from_table(table, where="command line")
    proc = ProcessSpec(
        name=args.name or args.role.replace("-", "_"),
        role=args.role,
        args=tuple(role_args),
        session=session,
        cell=args.cell or "default",
        log_level=args.log_level or "info",
        restart=args.restart or "on-failure",
        max_restarts=args.max_restarts,
        required=True,
    )
    return LaunchSpec(name=f"role-{args.role}", processes=(proc,))


def with_router_endpoints(
    spec: LaunchSpec, listen: list[str] | None, connect_given: bool
) -> LaunchSpec:
    """A launch file's processes with the router's endpoints of ``--listen`` (another port).

    ``--listen`` replaces the ``listen`` endpoints of the file's router processes; unless
    ``--connect`` is given too, every other process then connects to them (``0.0.0.0`` read as
    this host), so ``plantnbv launch --file deploy/one-host.toml --listen tcp/127.0.0.1:7450``
    runs the whole host on port 7450. Without a router in the file, ``--listen`` is every
    process's own listen endpoint, as in its ``[session]``.
    """
    if not listen:
        return spec
    routers = [p for p in spec.processes if p.role == "router"]
    if not routers:
        return dataclasses.replace(
            spec,
            processes=tuple(
                dataclasses.replace(p, session=dataclasses.replace(p.session, listen=tuple(listen)))
                for p in spec.processes
            ),
        )
    connect = tuple(ep.replace("0.0.0.0", "127.0.0.1") for ep in listen)
    procs = []
    for p in spec.processes:
        if p.role == "router":
            session = dataclasses.replace(p.session, listen=tuple(listen))
        elif connect_given:
            session = p.session
        else:
            session = dataclasses.replace(p.session, connect=connect)
        procs.append(dataclasses.replace(p, session=session))
    return dataclasses.replace(spec, processes=tuple(procs))


def run_launch(args: argparse.Namespace) -> int:
    """Run ``plantnbv launch`` with parsed ``args``; returns the exit code."""

    def body() -> int:
        setup_logging(args.log_level or "info")
        spec = build_spec(args)
        if args.dry_run:
            for p in spec.processes:
                print(f"{p.name}: {' '.join(p.argv())}")
            return 0
        return Supervisor(spec, watch_status=not args.no_watch_status).run()

    return run_main(body)


def main(argv: list[str] | None = None) -> int:
    """``python -m plantnbv.system.launch``: the same as ``plantnbv launch``."""
    parser = _configure(argparse.ArgumentParser(prog="plantnbv launch", description=_DESCRIPTION))
    args, extra = parser.parse_known_args(argv)
    if extra:
        args.role_args = [*extra, *[a for a in (args.role_args or []) if a != "--"]]
    return run_launch(args)


if __name__ == "__main__":
    sys.exit(main())
