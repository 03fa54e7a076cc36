"""Benchmark of the whole loop per view, frame → goal → commanded trajectory (arm motion excluded).

Run: ``python bench/bench_loop.py`` (writes docs/bench/loop.md). For the start views of seeded
occlusion, ambiguity and random-plant scenes the simulator renders a frame (not timed: that is
the camera), then the loop's pure cores run as the nodes run them: the edge's flags
(:func:`plantnbv.edge.filters.compute_flags` with the plant's box), the planner
(:meth:`plantnbv.planner.core.Planner.plan`: segmentation, regions, fused model, NBV with the
reachability question answered by the arm bridge's IK), and the arm bridge's goal planning
(:func:`plantnbv.arm_bridge.planning.plan_goal`: IK, joint trajectory, limit and distance checks).

Baseline, same frames in the same run: the same loop with the edge's plain per-pixel jump-edge
loop (:func:`plantnbv.edge.jump_edge.detect_jump_edges_loop`, the unvectorised path) in place of
the vectorised filter, on a subset of the frames (it is slow).
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "loop.md"
KINDS = ("occlusion", "ambiguity", "random")


def pct(xs, q):
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def frames(n_per_kind: int):
    from plantnbv.system.loop import PlantWorld

    out = []
    for kind in KINDS:
        for seed in range(1, n_per_kind + 1):
            w = PlantWorld.make(kind, seed)
            rr = w.renderer.render(w.start_pose, seed=seed, noise=True)
            out.append((kind, seed, w, rr))
    return out


def one_view(w, rr, arm, flags_fn) -> dict:
    from plantnbv.system.loop import filter_params_for
    from plantnbv.system.strategies import get_strategies

    fp = filter_params_for(w, 0.01)
    (strat,) = get_strategies(["ours"])
    planner = strat.make_planner(reachable=arm.reachable, max_views=4)
    T = arm.T_world_camera
    t0 = time.perf_counter()
    flags = flags_fn(rr, fp, T)
    t1 = time.perf_counter()
    res = planner.plan(rr.depth_m, flags, rr.K, T, distortion=rr.distortion)
    t2 = time.perf_counter()
    move_ms = float("nan")
    refused = False
    if res.goal is not None:
        from plantnbv.system.loop import MoveRefusedError

        q0 = arm.q.copy()
        t3 = time.perf_counter()
        try:
            arm.move_to(res.goal.T_world_camera, res.goal.pivot_world_m)
            move_ms = (time.perf_counter() - t3) * 1e3
        except MoveRefusedError:
            move_ms = (time.perf_counter() - t3) * 1e3
            refused = True
        arm.q = q0  # back to the start view for the next repetition
        arm.T_world_camera = T
    return {
        "flags_ms": (t1 - t0) * 1e3,
        "plan_ms": (t2 - t1) * 1e3,
        "move_ms": move_ms,
        "goal": res.goal is not None,
        "refused": refused,
        "seg_ms": res.timings_s.get("segmentation", 0) * 1e3,
        "fusion_ms": res.timings_s.get("fusion", 0) * 1e3,
        "nbv_ms": res.timings_s.get("nbv", 0) * 1e3,
    }


def vectorised(rr, fp, T):
    from plantnbv.edge.filters import compute_flags

    return compute_flags(rr.depth_m, rr.amplitude, rr.K, rr.distortion, T, fp, rr.saturated)


def plain_loop(rr, fp, T):
    """compute_flags with the plain per-pixel jump-edge loop in place of the vectorised test."""
    import plantnbv.edge.filters as filters_mod
    from plantnbv.edge.jump_edge import detect_jump_edges_loop

    orig = filters_mod.detect_jump_edges
    filters_mod.detect_jump_edges = detect_jump_edges_loop
    try:
        return vectorised(rr, fp, T)
    finally:
        filters_mod.detect_jump_edges = orig


def run(n_per_kind: int = 6, reps: int = 5, n_baseline: int = 3) -> list[str]:
    from plantnbv.system.loop import InProcessArm

    data = frames(n_per_kind)
    rows = {"vectorised": [], "plain-loop jump edges (baseline)": []}
    for i, (_kind, seed, w, rr) in enumerate(data):
        arm = InProcessArm(seed=seed)
        arm.start_at(w.start_pose)
        # the rendered frame is from the scene's start pose; the arm holds it to < 0.01 mm
        for r in range(reps):
            rows["vectorised"].append(one_view(w, rr, arm, vectorised) | {"warm": r > 0})
        if (
            i % max(1, len(data) // n_baseline) == 0
            and len(rows["plain-loop jump edges (baseline)"]) < n_baseline
        ):
            rows["plain-loop jump edges (baseline)"].append(one_view(w, rr, arm, plain_loop))
    lines = [
        "## Closed loop per view (frame → goal → commanded trajectory)",
        "",
        f"`python bench/bench_loop.py` — {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; load average at the end {os.getloadavg()[0]:.1f}. "
        f"Start views of {n_per_kind} seeded scenes each of {', '.join(KINDS)} "
        f"({len(data)} frames, {reps} repetitions each, a fresh planner per repetition so that "
        "every frame is planned from scratch). Arm motion is excluded (the trajectory is "
        "planned, not executed). Target: < 50 ms per view.",
        "",
        "| path | views | flags median ms | planner median ms | arm plan median ms (views with a goal) | total median ms | total p95 ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rs in rows.items():
        if not rs:
            continue
        tot = [
            r["flags_ms"] + r["plan_ms"] + (0 if np.isnan(r["move_ms"]) else r["move_ms"])
            for r in rs
        ]
        moves = [r["move_ms"] for r in rs if not np.isnan(r["move_ms"])]
        lines.append(
            f"| {name} | {len(rs)} | {statistics.median(r['flags_ms'] for r in rs):.2f} | "
            f"{statistics.median(r['plan_ms'] for r in rs):.2f} | "
            f"{statistics.median(moves) if moves else float('nan'):.2f} | {statistics.median(tot):.2f} | {pct(tot, 95):.2f} |"
        )
    rs = rows["vectorised"]
    lines += [
        "",
        "Planner stages (vectorised path, median ms): segmentation "
        f"{statistics.median(r['seg_ms'] for r in rs):.2f}, fusion {statistics.median(r['fusion_ms'] for r in rs):.2f}, "
        f"NBV incl. reachability IK {statistics.median(r['nbv_ms'] for r in rs):.2f}; views with a goal: "
        f"{sum(r['goal'] for r in rs)} of {len(rs)}, of which the arm bridge refused "
        f"{sum(r['refused'] for r in rs)} (their planning time is included: a refusal is also an "
        "answer the loop waits for).",
        "",
    ]
    return lines


def main() -> int:
    lines = run()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
