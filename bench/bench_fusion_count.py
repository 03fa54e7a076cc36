"""Fused leaf count after a 4-view loop of 45° moves → docs/bench/fusion_count.md.

For seeds of the ``random`` and ``plant`` scene kinds, the closed loop
(:func:`plantnbv.system.loop.run_loop`, noise on) runs 4 views with one strategy (default
``random45``: 45° about a random axis through the NBV pivot) and the planner's fused model
reports its leaf count. It is compared with the plant's true leaf count, with the leaves seen
(≥ ``min_leaf_pixels`` pixels in at least one view: the evaluation's *observable* leaves) and
with the leaves *segmented* (the majority leaf of some planner segment in some view: what the
fused model could count at best). ``seen − segmented`` is lost before fusion (segmentation);
``fused − segmented`` is the fusion's own error.

Run: ``.venv/bin/python bench/bench_fusion_count.py [--seeds 10] [--first-seed 201]
[--kinds random,plant] [--strategy random45] [--out FILE]``. The table is printed; with
``--out`` it is also written there (docs/bench/fusion_count.md holds the analysis built from such
runs and is edited by hand).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np


def run_one(kind: str, seed: int, views: int = 4, strategy_name: str = "random45"):
    """(fused, true, seen, segmented, views, seconds) of one plant after ``views`` views."""
    from plantnbv.planner.config import SegmentationParams
    from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
    from plantnbv.system.strategies import all_strategies

    t0 = time.perf_counter()
    world = PlantWorld.make(kind, seed)
    strategy = all_strategies()[strategy_name]
    run = run_loop(world, strategy, LoopConfig(max_views=views), seed=seed)
    min_px = SegmentationParams().min_leaf_pixels
    seen, segmented = set(), set()
    for v in run.views:
        ids, counts = np.unique(v.gt_leaf_id[v.gt_leaf_id > 0], return_counts=True)
        seen |= {int(i) for i, c in zip(ids, counts, strict=True) if c >= min_px}
        for label in np.unique(v.labels[v.labels > 0]):
            g = v.gt_leaf_id[v.labels == label]
            segmented.add(int(np.bincount(g).argmax()))
    fused = run.views[-1].n_fused if run.views else 0
    segmented &= seen
    dt = time.perf_counter() - t0
    return fused, len(run.leaf_ids), len(seen), len(segmented), len(run.views), dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds")
    ap.add_argument("--first-seed", type=int, default=201, help="first seed (201)")
    ap.add_argument("--strategy", default="random45", help="loop strategy (random45)")
    ap.add_argument("--kinds", default="random,plant")
    ap.add_argument(
        "--out", type=Path, default=None,
        help="write the table here (default: print only; docs/bench/fusion_count.md is the "
        "written analysis around such tables, not overwritten)",
    )  # fmt: skip
    ap.add_argument("--no-report", action="store_true", help="print only (the default)")
    a = ap.parse_args()
    rows = []
    for kind in a.kinds.split(","):
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            fused, true, seen, segd, nv, dt = run_one(kind, seed, strategy_name=a.strategy)
            rows.append((kind, seed, fused, true, seen, segd, nv))
            print(
                f"{kind} {seed}: fused {fused} true {true} seen {seen} segmented {segd} ({dt:.1f} s)"
            )
    lines = [
        "# Fused leaf count after a 4-view loop",
        "",
        f"`{a.strategy}` strategy (4 views), noise on, seeds "
        f"{a.first_seed}–{a.first_seed + a.seeds - 1}. Relative error = fused / truth − 1; "
        "*seen* = leaves with ≥ 60 pixels in at least one of the views (the evaluation's "
        "observable leaves); *segmented* = seen leaves that are the majority of some planner "
        "segment in some view.",
        "",
        "Command: `.venv/bin/python bench/bench_fusion_count.py "
        f"--seeds {a.seeds} --first-seed {a.first_seed} --kinds {a.kinds} "
        f"--strategy {a.strategy}`",
        "",
        "| scene | seed | views | fused | true | seen | segmented | error vs seen | "
        "error vs segmented |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for kind, seed, fused, true, seen, segd, nv in rows:
        lines.append(
            f"| {kind} | {seed} | {nv} | {fused} | {true} | {seen} | {segd} | "
            f"{fused / max(seen, 1) - 1:+.0%} | {fused / max(segd, 1) - 1:+.0%} |"
        )
    lines += [
        "",
        "| scene | median error vs true | median |error| vs seen | median error vs seen | "
        "median error vs segmented |",
    ]
    lines.append("|---|---:|---:|---:|---:|")
    for kind in a.kinds.split(","):
        sub = [r for r in rows if r[0] == kind]
        e_true = [r[2] / r[3] - 1 for r in sub]
        e_seen = [r[2] / max(r[4], 1) - 1 for r in sub]
        e_seg = [r[2] / max(r[5], 1) - 1 for r in sub]
        lines.append(
            f"| {kind} | {statistics.median(e_true):+.1%} | "
            f"{statistics.median(abs(e) for e in e_seen):.1%} | {statistics.median(e_seen):+.1%} | "
            f"{statistics.median(e_seg):+.1%} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out is not None and not a.no_report:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)


if __name__ == "__main__":
    main()
