"""``plantnbv-replay``: publish a recording's raw channels back onto Zenoh.

Usage::

    plantnbv-replay session.mcap [--rate R] [--loop] [--start S] [--duration S]
        [--keys KEYEXPR] [--exclude KEYEXPR] [--remap CELL] [--no-interactive] [session flags]
"""

from __future__ import annotations

import argparse
import sys

from plantnbv.common.cli_util import (
    add_common_args,
    add_key_filter_args,
    add_value_args,
    config_from_args,
    run_main,
    setup_logging,
)
from plantnbv.common.session import SessionConfig


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plantnbv-replay",
        description=(
            "Replay a plantnbv MCAP recording onto Zenoh: the raw msgpack channels, exact bytes, "
            "with the original timing. Keys when stdin is a terminal: space = pause/resume, "
            "s = step one message, q = quit. Without --connect/--listen/--zenoh-config it "
            "connects to tcp/127.0.0.1:7447, where `plantnbv demo` and `plantnbv launch --file "
            "deploy/one-host.toml` listen."
        ),
    )
    p.add_argument("file", help="the MCAP recording")
    p.add_argument(
        "--rate", type=float, default=1.0, help="speed factor (default 1; 0 = as fast as possible)"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end")
    add_value_args(
        p,
        [
            ("--start", float, 0.0, "start_s", "S", "skip the first S seconds"),
            ("--duration", float, None, "duration_s", "S", "replay only S seconds"),
            (
                "--wait-subscribers",
                float,
                1.0,
                "wait_match_s",
                "S",
                "wait up to S seconds for subscribers of every key before starting (default 1)",
            ),
        ],
    )
    add_key_filter_args(
        p, "only these keys (repeatable)", "not these keys (repeatable)", keys_default=[]
    )
    p.add_argument(
        "--remap", metavar="CELL", help="publish into this cell instead of the recorded one"
    )
    p.add_argument(
        "--no-interactive", action="store_true", help="no keyboard control even on a terminal"
    )
    add_common_args(p)
    return p


def _main(argv: list[str]) -> int:
    ns = _parser().parse_args(argv)
    setup_logging(ns.log_level)
    from plantnbv.common.record.keyboard import KeyControl
    from plantnbv.common.record.player import Player, PlayerConfig
    from plantnbv.common.record.scan import scan

    cfg = config_from_args(PlayerConfig, ns, keys=tuple(ns.keys), exclude=tuple(ns.exclude))
    next(scan(cfg.file), None)  # a missing or foreign file fails here, before any session opens
    controls = None
    if not ns.no_interactive and KeyControl.available():
        controls = KeyControl().start()
    try:
        player = Player(cfg, SessionConfig.from_args_or_local(ns), cell=ns.cell, controls=controls)
        try:
            player.run()
        finally:
            player.close()
    finally:
        if controls is not None:
            controls.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console entry point of ``plantnbv-replay``."""
    return run_main(_main, list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
