"""The command line of an edge node process for tests and benchmarks."""

from __future__ import annotations

import sys


def edge_run_command(port: int, *args: str) -> list[str]:
    """``plantnbv-edge run ARGS`` listening on ``tcp/127.0.0.1:PORT``, logging warnings only."""
    return [
        sys.executable,
        "-m",
        "plantnbv.edge.cli",
        "run",
        *args,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--log-level",
        "warning",
    ]
