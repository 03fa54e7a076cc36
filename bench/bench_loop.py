"""Benchmark of the whole loop per view, frame → goal → commanded trajectory (arm motion excluded).

Run: ``python bench/bench_loop.py`` (writes docs/bench/loop.md). For the start views of seeded
occlusion, ambiguity and random-plant scenes the simulator renders a frame (not timed: that is
the camera), then the loop's pure cores run as the nodes run them: the edge's flags
(:func:`plantnbv.edge.filters.compute_flags` with the plant's box), the planner
(:meth:`plantnbv.planner.core.Planner.plan`: segmentation, regions, fused model, NBV with the
reachability question answered by the arm bridge's IK), and the arm bridge's goal planning
(:func:`plantnbv.arm_bridge.planning.plan_goal`: IK, joint trajectory, limit and distance checks).

Side by side on the same frames: Open3D's RANSAC plane segmentation
(``PointCloud.segment_plane``, sequential: up to five planes, each one's inliers removed before
the next) on the points the planner segments (valid, not jump-edge pixels), against the
planner's own segmentation stage; and the same loop with the edge's plain per-pixel jump-edge
loop (:func:`plantnbv.edge.jump_edge.detect_jump_edges_loop`, the unvectorised path) in place of
the vectorised filter, on a subset of the frames (it is slow).

Options: ``--scenes N`` start views per kind (6), ``--reps R`` repetitions per frame (5),
``--kinds plant,occlusion,...`` (every kind the simulator has of ``KINDS``), ``--loops N``
whole 4-view loops per kind whose every view is timed (6), ``--baseline REV`` the revision
whose whole loops run side by side with this tree's (a ``git worktree``; ``''``: none),
``--out FILE``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d

import plantnbv.edge.filters as filters_mod
from plantnbv.edge.filters import compute_flags
from plantnbv.edge.jump_edge import detect_jump_edges_loop
from plantnbv.edge.sim import SCENES
from plantnbv.planner.segmentation import JUMP_EDGE, VALID
from plantnbv.system.loop import (
    InProcessArm,
    MoveRefusedError,
    PlantWorld,
    filter_params_for,
)
from plantnbv.system.strategies import get_strategies

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers.worktree import ROOT, revision_tree, run_in_tree  # noqa: E402

OUT = ROOT / "docs" / "bench" / "loop.md"
KINDS = ("plant", "occlusion", "ambiguity", "random")
RANSAC_PLANES = 5  # planes extracted in turn (the leaves of a start view are a handful)
RANSAC_DISTANCE_M = 0.003  # inlier band, about the depth noise at working distance
RANSAC_ITERATIONS = 100  # Open3D's documented default


def pct(xs, q):
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def frames(n_per_kind: int, kinds=KINDS):
    out = []
    for kind in kinds:
        for seed in range(1, n_per_kind + 1):
            w = PlantWorld.make(kind, seed)
            rr = w.renderer.render(w.start_pose, seed=seed, noise=True)
            out.append((kind, seed, w, rr))
    return out


def ransac_ms(points_m: np.ndarray) -> tuple[float, float, int]:
    """Open3D's sequential RANSAC plane segmentation of ``points_m``.

    Returns:
        (wall time [ms], CPU time of every thread [ms], planes found).
    """
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    o3d.utility.random.seed(0)
    t0, c0 = time.perf_counter(), time.process_time()
    planes = 0
    for _ in range(RANSAC_PLANES):
        if len(pcd.points) < 50:
            break
        _, inliers = pcd.segment_plane(RANSAC_DISTANCE_M, 3, RANSAC_ITERATIONS)
        planes += 1
        pcd = pcd.select_by_index(inliers, invert=True)
    return (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3, planes


def one_view(w, rr, arm, flags_fn) -> dict:
    fp = filter_params_for(w, 0.01)
    (strat,) = get_strategies(["ours"])
    planner = strat.make_planner(reachable=arm.reachable, max_views=4)
    T = arm.T_world_camera
    c0 = time.process_time()
    t0 = time.perf_counter()
    flags = flags_fn(rr, fp, T)
    t1 = time.perf_counter()
    res = planner.plan(rr.depth_m, flags, rr.K, T, distortion=rr.distortion)
    t2 = time.perf_counter()
    move_ms = float("nan")
    refused = False
    if res.goal is not None:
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
    cpu_ms = (time.process_time() - c0) * 1e3
    return {
        "cpu_ms": cpu_ms,
        "flags_ms": (t1 - t0) * 1e3,
        "plan_ms": (t2 - t1) * 1e3,
        "move_ms": move_ms,
        "goal": res.goal is not None,
        "refused": refused,
        "seg_ms": res.timings_s.get("segmentation", 0) * 1e3,
        "fusion_ms": res.timings_s.get("fusion", 0) * 1e3,
        "nbv_ms": res.timings_s.get("nbv", 0) * 1e3,
        "regions_ms": res.timings_s.get("regions", 0) * 1e3,
        "volume_ms": res.timings_s.get("volume", 0) * 1e3,
        "cpu_stage_ms": {k: v * 1e3 for k, v in res.cpu_timings_s.items()},
        "flags": flags,
        "points_m": res.points_m,
    }


def vectorised(rr, fp, T):
    return compute_flags(rr.depth_m, rr.amplitude, rr.K, rr.distortion, T, fp, rr.saturated)


def plain_loop(rr, fp, T):
    """compute_flags with the plain per-pixel jump-edge loop in place of the vectorised test."""
    orig = filters_mod.detect_jump_edges
    filters_mod.detect_jump_edges = detect_jump_edges_loop
    try:
        return vectorised(rr, fp, T)
    finally:
        filters_mod.detect_jump_edges = orig


def _row(name: str, rs: list[dict]) -> str:
    tot = [
        r["flags_ms"] + r["plan_ms"] + (0 if np.isnan(r["move_ms"]) else r["move_ms"]) for r in rs
    ]
    moves = [r["move_ms"] for r in rs if not np.isnan(r["move_ms"])]
    return (
        f"| {name} | {len(rs)} | {statistics.median(r['flags_ms'] for r in rs):.2f} | "
        f"{statistics.median(r['seg_ms'] for r in rs):.2f} | "
        f"{statistics.median(r['plan_ms'] for r in rs):.2f} | "
        f"{statistics.median(moves) if moves else float('nan'):.2f} | "
        f"{statistics.median(tot):.2f} | {pct(tot, 95):.2f} | "
        f"{statistics.median(r['cpu_ms'] for r in rs):.2f} | {pct([r['cpu_ms'] for r in rs], 95):.2f} |"
    )


# The loops of one kind in one version's tree (its own sources first on sys.path), after one
# untimed loop that loads what each version loads on first use.
_LOOP_WORKER = r"""
import pickle, sys
from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
from plantnbv.system.scoring import coverage_scores
from plantnbv.system.strategies import get_strategies

kind, seeds, out = pickle.loads(open(sys.argv[1], "rb").read())
(strat,) = get_strategies(["ours"])
run_loop(PlantWorld.make(kind, 999), strat, LoopConfig(), seed=999)
rows = []
for seed in seeds:
    r = run_loop(PlantWorld.make(kind, seed), strat, LoopConfig(), seed=seed)
    ms = [1e3 * (v.filter_time_s + v.plan_time_s + (v.move_time_s if v.move else 0.0))
          for v in r.views]
    rows.append((kind, ms, float(coverage_scores(r).get("coverage_end", float("nan")))))
open(out, "wb").write(pickle.dumps(rows))
"""
LOOP_BASELINE = "15c0d92"  # the last commit of stop 27, before the compiled arm-bridge kernels


def loop_views(
    n_per_kind: int, kinds=KINDS, seed0: int = 1, baseline: str | None = LOOP_BASELINE
) -> dict[str, list[tuple[str, list[float], float]]]:
    """Every view of whole 4-view loops of ``ours`` with the simulated arm
    (:func:`plantnbv.system.loop.run_loop`): the start view's plan, and the later views' plans,
    whose candidates include the view sphere's and whose reachability queries follow the arm.
    The same loops run in this tree (``"this tree"``) and, given a ``baseline`` revision, in a
    ``git worktree`` of it (``"baseline"``), each version in its own process, alternating kind by
    kind so that a change of the machine's load hits both.

    Returns:
        Per version, one ``(kind, [flags + plan + move planning [ms] per view], coverage at the
        loop's end)`` per loop; the move is the strategy's choice and the arm bridge's IK and
        trajectory (not its execution).
    """
    seeds = list(range(seed0, seed0 + n_per_kind))
    out: dict[str, list[tuple[str, list[float], float]]] = {"this tree": []}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        with (
            revision_tree(baseline, tmp / "base", "bench_loop")
            if baseline
            else contextlib.nullcontext()
        ) as base:
            trees = {"this tree": ROOT}
            if base is not None:
                trees["baseline"] = base
                out["baseline"] = []
            for kind in kinds:
                for name, tree in trees.items():
                    out[name] += run_in_tree(tree, _LOOP_WORKER, (kind, seeds), tmp)
    return out


def _loop_lines(
    loops_by: dict[str, list[tuple[str, list[float], float]]],
    n_per_kind: int,
    kinds,
    baseline: str | None = LOOP_BASELINE,
) -> list[str]:
    loops = loops_by["this tree"]
    every = [m for _, ms, _ in loops for m in ms]
    p95 = pct(every, 95)
    lines = [
        "### Every view of whole loops (the view sphere from the second plan on)",
        "",
        f"`ours` in 4-view loops with the simulated arm (`run_loop`), seeds 1–{n_per_kind} of "
        f"{', '.join(kinds)}: flags + plan + the move's IK and trajectory, wall time of every "
        "view. The start view's plan scores the regions' candidates; from the second plan on the "
        "view sphere's 49 directions compete, and the best of them are often beyond the arm's "
        "reach, so the reachability queries (each an IK and a path check on the arm bridge) "
        f"weigh more. Target ≤ 50 ms p95 per view: measured **{p95:.1f} ms p95** "
        f"({'met' if p95 <= 50 else 'not met'}).",
        "",
        "| views | n | median ms | p95 ms | max ms |",
        "|---|---|---|---|---|",
    ]
    for k in range(max(len(ms) for _, ms, _ in loops)):
        ms = [v[k] for _, v, _ in loops if k < len(v)]
        name = "start view" if k == 0 else f"view {k + 1}"
        lines.append(
            f"| {name} | {len(ms)} | {statistics.median(ms):.1f} | {pct(ms, 95):.1f} | "
            f"{max(ms):.1f} |"
        )
    lines.append(
        f"| every view | {len(every)} | {statistics.median(every):.1f} | {p95:.1f} | "
        f"{max(every):.1f} |"
    )
    if "baseline" not in loops_by:
        return [*lines, ""]
    lines += [
        "",
        f"The same loops in the same run, each version in its own process, alternating kind by "
        f"kind: this tree and the baseline `{baseline}` (the last commit of stop 27: the arm "
        "bridge's batched FK in NumPy, its closed-form IK sweep in NumPy and run only after the "
        "seeded start stalled, each query solving its own backed-off start, the back-off paths "
        "always before the arc). Both run one untimed loop first.",
        "",
        "| version | views | median ms | p95 ms | max ms | `plant`: coverage after the "
        "loop, median |",
        "|---|---|---|---|---|---|",
    ]
    for name, ls in loops_by.items():
        ms = [m for _, v, _ in ls for m in v]
        cov = [c for kind, _, c in ls if kind == "plant" and np.isfinite(c)]
        cov_s = f"{100 * statistics.median(cov):.1f} %" if cov else "–"
        label = f"baseline `{baseline}`" if name == "baseline" else name
        lines.append(
            f"| {label} | {len(ms)} | {statistics.median(ms):.1f} | {pct(ms, 95):.1f} | "
            f"{max(ms):.1f} | {cov_s} |"
        )
    lines.append("")
    return lines


def run(
    n_per_kind: int = 6,
    reps: int = 5,
    n_baseline: int = 3,
    kinds=KINDS,
    n_loops: int = 6,
    loop_baseline: str | None = LOOP_BASELINE,
) -> list[str]:
    kinds = tuple(k for k in kinds if k in SCENES)
    data = frames(n_per_kind, kinds)
    by_kind: dict[str, list[dict]] = {k: [] for k in kinds}
    ransac: dict[str, list[tuple[float, float, int]]] = {k: [] for k in kinds}
    baseline: list[dict] = []
    before_ik: dict[str, list[dict]] = {k: [] for k in kinds}
    for i, (kind, seed, w, rr) in enumerate(data):
        arm = InProcessArm(seed=seed)
        arm.start_at(w.start_pose)
        # the rendered frame is from the scene's start pose; the arm holds it to < 0.01 mm
        closed_form_ik = arm.ik_config
        random_ik = dataclasses.replace(closed_form_ik, analytic_restarts=False)
        for r in range(reps):
            # the arm bridge's IK before its closed-form restarts, interleaved on the same view
            arm.ik_config = random_ik
            before_ik[kind].append(one_view(w, rr, arm, vectorised))
            arm.ik_config = closed_form_ik
            v = one_view(w, rr, arm, vectorised)
            by_kind[kind].append(v | {"warm": r > 0})
            fl = v["flags"]
            use = ((fl & VALID) != 0) & ((fl & JUMP_EDGE) == 0)
            pts = v["points_m"][use]
            ransac[kind].append(ransac_ms(pts[np.all(np.isfinite(pts), axis=1)]))
        if i % max(1, len(data) // n_baseline) == 0 and len(baseline) < n_baseline:
            baseline.append(one_view(w, rr, arm, plain_loop))
    rs_all = [r for rs in by_kind.values() for r in rs]
    tot_all = [
        r["flags_ms"] + r["plan_ms"] + (0 if np.isnan(r["move_ms"]) else r["move_ms"])
        for r in rs_all
    ]
    p95 = pct(tot_all, 95)
    p95_cpu = pct([r["cpu_ms"] for r in rs_all], 95)
    lines = [
        "## Closed loop per view (frame → goal → commanded trajectory)",
        "",
        f"`python bench/bench_loop.py` — {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, Open3D {o3d.__version__}; load average at the end "
        f"{os.getloadavg()[0]:.1f}. Start views of {n_per_kind} seeded scenes each of "
        f"{', '.join(kinds)} ({len(data)} frames, {reps} repetitions each, a fresh planner per "
        "repetition so that every frame is planned from scratch). Arm motion is excluded (the "
        "trajectory is planned, not executed). Target: ≤ 50 ms p95 per view; on these start "
        f"views measured **{p95:.1f} ms p95** wall ({'met' if p95 <= 50 else 'not met'}; every "
        "view of whole loops, whose later plans cost more, is in the last section) and "
        f"{p95_cpu:.1f} ms "
        "p95 CPU time (the process's threads; on a loaded machine the wall time grows, the CPU "
        'time much less — compare the two before reading the wall figures). The rows "IK '
        'with random restarts only (before)" plan the same views, interleaved with the others, '
        "with the arm bridge's IK as it was before its closed-form restarts "
        "(`analytic_restarts = false`).",
        "",
        "| path | views | flags median ms | segmentation median ms | planner median ms | "
        "arm plan median ms (views with a goal) | total median ms | total p95 ms | "
        "CPU median ms | CPU p95 ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, rs in by_kind.items():
        if rs:
            lines.append(_row(f"vectorised, `{kind}`", rs))
    lines.append(_row("vectorised, every kind", rs_all))
    if before_ik.get("plant"):
        lines.append(_row("IK with random restarts only (before), `plant`", before_ik["plant"]))
    lines.append(
        _row(
            "IK with random restarts only (before), every kind",
            [r for rs in before_ik.values() for r in rs],
        )
    )
    if baseline:
        lines.append(_row("plain-loop jump edges (baseline)", baseline))
    lines += [
        "",
        "### Side by side: Open3D RANSAC plane segmentation on the same frames",
        "",
        f"`PointCloud.segment_plane(distance_threshold={RANSAC_DISTANCE_M}, ransac_n=3, "
        f"num_iterations={RANSAC_ITERATIONS})` run up to {RANSAC_PLANES} times in turn (each "
        "plane's inliers removed), on the points the planner segments (valid pixels that are not "
        "jump edges, camera frame). RANSAC gives planes only: no leaf labels, no regions, no "
        "goal, so it is a lower bound of what a segmentation stage costs, not a replacement.",
        "",
        "| scene | frames | planner segmentation median ms | p95 ms | Open3D RANSAC median ms | "
        "p95 ms | Open3D RANSAC CPU median ms (all threads) | planes found (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind in kinds:
        seg = [r["seg_ms"] for r in by_kind[kind]]
        rr_ms = [t for t, _, _ in ransac[kind]]
        rr_cpu = [c for _, c, _ in ransac[kind]]
        if not seg:
            continue
        lines.append(
            f"| `{kind}` | {len(seg)} | {statistics.median(seg):.2f} | {pct(seg, 95):.2f} | "
            f"{statistics.median(rr_ms):.2f} | {pct(rr_ms, 95):.2f} | "
            f"{statistics.median(rr_cpu):.2f} | "
            f"{statistics.median(n for _, _, n in ransac[kind]):.0f} |"
        )
    lines += [
        "",
        "Planner stages (vectorised path, median ms): segmentation "
        f"{statistics.median(r['seg_ms'] for r in rs_all):.2f}, regions "
        f"{statistics.median(r['regions_ms'] for r in rs_all):.2f}, fusion "
        f"{statistics.median(r['fusion_ms'] for r in rs_all):.2f}, volume "
        f"{statistics.median(r['volume_ms'] for r in rs_all):.2f}, NBV incl. reachability IK "
        f"{statistics.median(r['nbv_ms'] for r in rs_all):.2f}; views with a goal: "
        f"{sum(r['goal'] for r in rs_all)} of {len(rs_all)}, of which the arm bridge refused "
        f"{sum(r['refused'] for r in rs_all)} (their planning time is included: a refusal is also "
        "an answer the loop waits for).",
        "",
    ]
    lines += _cpu_stage_table(by_kind)
    if n_loops > 0:
        loops = loop_views(n_loops, kinds, baseline=loop_baseline)
        lines += _loop_lines(loops, n_loops, kinds, loop_baseline)
    return lines


_STAGES = ("segmentation", "regions", "fusion", "volume", "nbv")
_PLAN_STAGES = ("segmentation", "regions", "volume", "nbv")  # PlanResult.plan_time_s


def _cpu_stage_table(by_kind: dict[str, list[dict]]) -> list[str]:
    """Median CPU time of the planning thread per stage and kind, and of the whole plan."""
    lines = [
        "### Planner stages, CPU time of the planning thread",
        "",
        "Median ms of `time.thread_time` per stage (`PlanResult.cpu_timings_s`; other processes "
        "inflate it far less than the wall clock). Whole plan = segmentation + regions + volume "
        "+ NBV (target ≤ 30 ms median per view).",
        "",
        "| scene | views | " + " | ".join(_STAGES) + " | whole plan | whole plan p95 |",
        "|---|---|" + "---|" * (len(_STAGES) + 2),
    ]
    rows = [(f"`{k}`", rs) for k, rs in by_kind.items()]
    rows.append(("every kind", [r for rs in by_kind.values() for r in rs]))
    for name, rs in rows:
        if not rs:
            continue
        cells = [statistics.median(r["cpu_stage_ms"].get(st, 0.0) for r in rs) for st in _STAGES]
        plan = [sum(r["cpu_stage_ms"].get(st, 0.0) for st in _PLAN_STAGES) for r in rs]
        lines.append(
            f"| {name} | {len(rs)} | "
            + " | ".join(f"{c:.2f}" for c in cells)
            + f" | {statistics.median(plan):.2f} | {pct(plan, 95):.2f} |"
        )
    lines.append("")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=6, help="start views per kind (6)")
    p.add_argument("--reps", type=int, default=5, help="repetitions per frame (5)")
    p.add_argument("--kinds", default=",".join(KINDS), help="comma-separated scene kinds")
    p.add_argument("--loops", type=int, default=6, help="whole 4-view loops per kind (6; 0: none)")
    p.add_argument("--out", default=str(OUT), help="markdown to write (docs/bench/loop.md)")
    p.add_argument(
        "--baseline",
        default=LOOP_BASELINE,
        help=f"git revision whose whole loops run side by side ({LOOP_BASELINE}; '': none)",
    )
    a = p.parse_args(argv)
    lines = run(
        a.scenes,
        a.reps,
        kinds=tuple(k for k in a.kinds.split(",") if k),
        n_loops=a.loops,
        loop_baseline=a.baseline or None,
    )
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
