"""``plantnbv``: the umbrella command (demo, eval, launch, rounds)."""

from __future__ import annotations

import argparse
import sys

from plantnbv.system import demo, evaluate, launch, rounds

# (subcommand, adds its parser, runs it) — each module owns its options.
COMMANDS = (
    ("demo", demo.add_demo_parser, demo.run_demo),
    ("eval", evaluate.add_eval_parser, evaluate.run_eval),
    ("launch", launch.add_launch_parser, launch.run_launch),
    ("rounds", rounds.add_rounds_parser, rounds.run_rounds_command),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plantnbv",
        description="Plant monitoring through Next Best View: the whole system (demo, eval, launch, rounds).",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, add_parser, run in COMMANDS:
        add_parser(sub).set_defaults(_run=run, _name=name)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
