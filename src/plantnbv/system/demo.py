"""``plantnbv demo``: the whole pipeline as separate processes on loopback Zenoh.

The demo opens a Zenoh *router* session listening on ``--listen`` (default
``tcp/127.0.0.1:7447``, the one-host endpoint ``plantnbv-record`` and ``plantnbv-replay`` connect
to by default; a free port when it is taken; multicast scouting off) and starts, as separate processes (their console scripts next to
``sys.executable``), connecting to it:

* ``plantnbv-record`` — records every ``plantnbv/**`` sample to ``DIR/session.mcap`` (one
  recorder for the whole demo);
* per scene (``occlusion``, then ``ambiguity``): ``plantnbv-arm run --arm sim`` started at the
  scene's start view, ``plantnbv-edge run --camera sim --scene NAME``, and
  ``plantnbv-planner run --stop-when-done``. The loop runs until the planner's stop rule holds
  (the planner exits) or a timeout; then edge and arm are stopped.

It prints a progress line per planned view (from the Segmentation, NBVGoal and ArmState messages
it subscribes to), and checks the outcome against the simulator's ground truth, re-rendered in
this process at the poses of the frames the planner planned from:

* occlusion: the hidden leaf's observed area (union of its visible surface samples over the
  planned views) grew by at least ``--min-gain`` (relative);
* ambiguity: the two leaves the start view merged were split — in some planned view each has its
  own dominant label (:func:`plantnbv.system.metrics.pair_resolved`).

It writes ``DIR/session.mcap``, ``DIR/report.json`` / ``DIR/report.csv`` (per plant: leaf count,
each leaf's area, normal, centroid; views used), ``DIR/fig-<scene>.png`` (before/after like the
paper's Fig. 6/7, drawn from the recorded Segmentation and goals) and ``DIR/logs/``; stops every process (SIGTERM, wait, then SIGKILL) and exits 0
only if every check passed. A role that does not come up fails the demo with its log's tail.

Modules: :mod:`plantnbv.system.demo_run` (orchestration and monitor),
:mod:`plantnbv.system.demo_checks` (verdicts), :mod:`plantnbv.system.demo_figures` (figures);
this one is the command line.
"""

from __future__ import annotations

import argparse
import sys

from plantnbv.common.cli_util import add_filled_subparser
from plantnbv.common.session import LOCAL_ENDPOINT
from plantnbv.system.demo_run import ROLES, SCENES, Demo
from plantnbv.system.errors import DemoError, LoopError


def fill_demo_parser(p: argparse.ArgumentParser) -> None:
    """The options of ``plantnbv demo``."""
    p.add_argument("--out", default="plantnbv-demo", help="output directory (./plantnbv-demo)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (0: the canonical scenes)")
    p.add_argument(
        "--scenes", default=",".join(SCENES), help="comma-separated scenes (occlusion,ambiguity)"
    )
    p.add_argument("--max-views", type=int, default=3, help="views per scene incl. start (3)")
    p.add_argument("--rate", type=float, default=15.0, help="simulated camera rate [Hz] (15)")
    p.add_argument("--min-gain", type=float, default=0.1, help="required relative area gain (0.1)")
    p.add_argument("--scene-timeout", type=float, default=60.0, help="per scene [s] (60)")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="per role [s] (30)")
    p.add_argument(
        "--listen",
        default=LOCAL_ENDPOINT,
        metavar="ENDPOINT",
        help=f"the demo router's endpoint ({LOCAL_ENDPOINT}; 'auto': a free port)",
    )
    p.add_argument(
        "--without",
        action="append",
        default=[],
        choices=ROLES,
        help="do not start this role (to show that the demo then fails); repeatable",
    )


_DEMO_HELP = "run the occlusion and ambiguity scenes through the whole pipeline (processes)"


def add_demo_parser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``demo`` to the umbrella CLI's subparsers (``plantnbv demo``)."""
    return add_filled_subparser(subparsers, "demo", _DEMO_HELP, __doc__, fill_demo_parser)


def run_demo(args: argparse.Namespace) -> int:
    """The ``plantnbv demo`` command. Returns the exit code."""
    args.scenes = [s for s in str(args.scenes).split(",") if s]
    bad = [s for s in args.scenes if s not in SCENES]
    if bad or not args.scenes:
        print(f"plantnbv demo: unknown scenes {bad}: expected some of {SCENES}", file=sys.stderr)
        return 2
    if args.max_views < 2:
        print("plantnbv demo: --max-views must be >= 2 (a start view and a move)", file=sys.stderr)
        return 2
    try:
        return Demo(args).run()
    except (LoopError, DemoError) as exc:
        print(f"plantnbv demo: {exc}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    """``python -m plantnbv.system.demo``: the same as ``plantnbv demo``."""
    p = argparse.ArgumentParser(prog="plantnbv demo", description=__doc__.splitlines()[0])
    fill_demo_parser(p)
    return run_demo(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
