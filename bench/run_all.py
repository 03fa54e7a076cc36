"""Run every benchmark and assemble docs/benchmarks.md (``make bench``).

Each ``bench/bench_<area>.py`` measures its stage side by side with a baseline in the same run and
writes ``docs/bench/<area>.md``; this script runs them one after another (never in parallel, so
they do not disturb each other) and concatenates the sections under a header that records the
machine. ``--only AREA`` reruns one area and reassembles. The analyses (``ANALYSES``: the fused leaf
count, the lost leaves) run only when named with ``--only``; their sections are assembled as
they stand.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = ["common", "sim", "edge", "planner", "kernels", "arm", "record", "loop", "load"]
# Analyses, not speed benchmarks: minutes of closed loops each, and their reports in docs/bench
# carry written findings around the tables. They run only when named with --only.
ANALYSES = {"fusion_count", "lost_leaves", "generality"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", help="run only these areas (repeatable)")
    ap.add_argument("--assemble-only", action="store_true", help="do not run, only assemble")
    args = ap.parse_args()
    scripts = {
        p.stem.removeprefix("bench_"): p for p in sorted((ROOT / "bench").glob("bench_*.py"))
    }
    areas = [a for a in ORDER if a in scripts] + sorted(set(scripts) - set(ORDER))
    failed = []
    if not args.assemble_only:
        for area in args.only or [a for a in areas if a not in ANALYSES]:
            print(f"== bench {area}", flush=True)
            t = time.monotonic()
            rc = subprocess.call([sys.executable, str(scripts[area])], cwd=ROOT)
            print(f"== bench {area}: rc={rc} in {time.monotonic() - t:.0f} s", flush=True)
            if rc:
                failed.append(area)
    sections = [ROOT / "docs" / "bench" / f"{a}.md" for a in areas]
    head = [
        "# Benchmarks",
        "",
        "Produced by `make bench` (`python bench/run_all.py`); each section by its own",
        "`bench/bench_<area>.py`, every figure measured side by side with a baseline in the same run.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()},"
        f" {platform.system()} {platform.release()}; assembled {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
    ]
    body = [s.read_text().strip() + "\n" for s in sections if s.exists()]
    (ROOT / "docs" / "benchmarks.md").write_text("\n".join(head) + "\n" + "\n".join(body))
    if failed:
        print(f"benchmarks failed: {failed}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
