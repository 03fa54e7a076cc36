"""Fused leaf count after a 4-view loop of 45° moves → docs/bench/fusion_count.md.

For held-out seeds (201–…, outside the 1–100 the parameters were looked at on) of the ``random``
and ``plant`` scene kinds, the closed loop (:func:`plantnbv.system.loop.run_loop`, noise on)
runs 4 views with the ``random45`` strategy (45° about a random axis through the NBV pivot) and
the planner's fused model reports its leaf count. It is compared with the plant's true leaf
count and with the number of leaves seen (≥ ``min_leaf_pixels`` pixels in at least one view).

Run: ``.venv/bin/python bench/bench_fusion_count.py [--seeds 10] [--kinds random,plant]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "fusion_count.md"


def run_one(kind: str, seed: int, views: int = 4):
    """(fused count, true count, seen count, seconds) of one plant after ``views`` views."""
    from plantnbv.planner.config import SegmentationParams
    from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
    from plantnbv.system.strategies import all_strategies

    t0 = time.perf_counter()
    world = PlantWorld.make(kind, seed)
    strategy = all_strategies()["random45"]
    run = run_loop(world, strategy, LoopConfig(max_views=views), seed=seed)
    min_px = SegmentationParams().min_leaf_pixels
    seen = set()
    for v in run.views:
        ids, counts = np.unique(v.gt_leaf_id[v.gt_leaf_id > 0], return_counts=True)
        seen |= {int(i) for i, c in zip(ids, counts, strict=True) if c >= min_px}
    fused = run.views[-1].n_fused if run.views else 0
    return fused, len(run.leaf_ids), len(seen), len(run.views), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds from 201")
    ap.add_argument("--kinds", default="random,plant")
    ap.add_argument("--out", type=Path, default=None, help="report path (default: docs/bench)")
    ap.add_argument("--no-report", action="store_true")
    a = ap.parse_args()
    rows = []
    for kind in a.kinds.split(","):
        for seed in range(201, 201 + a.seeds):
            fused, true, seen, nv, dt = run_one(kind, seed)
            rows.append((kind, seed, fused, true, seen, nv))
            print(f"{kind} {seed}: fused {fused} true {true} seen {seen} views {nv} ({dt:.1f} s)")
    lines = [
        "# Fused leaf count after a 4-view loop",
        "",
        "`random45` strategy (4 views, 45° moves through the NBV pivot), noise on, seeds "
        f"201–{200 + a.seeds}. Relative error = fused / truth − 1; *seen* = leaves with ≥ 60 "
        "pixels in at least one of the views.",
        "",
        "Command: `.venv/bin/python bench/bench_fusion_count.py "
        f"--seeds {a.seeds} --kinds {a.kinds}`",
        "",
        "| scene | seed | views | fused | true | seen | error vs true | error vs seen |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for kind, seed, fused, true, seen, nv in rows:
        lines.append(
            f"| {kind} | {seed} | {nv} | {fused} | {true} | {seen} | {fused / true - 1:+.0%} | "
            f"{fused / max(seen, 1) - 1:+.0%} |"
        )
    lines += [
        "",
        "| scene | median error vs true | median |error| vs true | median error vs seen |",
    ]
    lines.append("|---|---:|---:|---:|")
    for kind in a.kinds.split(","):
        sub = [r for r in rows if r[0] == kind]
        e_true = [r[2] / r[3] - 1 for r in sub]
        e_seen = [r[2] / max(r[4], 1) - 1 for r in sub]
        lines.append(
            f"| {kind} | {statistics.median(e_true):+.1%} | "
            f"{statistics.median(abs(e) for e in e_true):.1%} | {statistics.median(e_seen):+.1%} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if not a.no_report:
        out = a.out or OUT
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)


if __name__ == "__main__":
    main()
