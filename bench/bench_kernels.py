"""Compiled kernels against the vectorised planner they replaced → docs/bench/kernels.md.

The planner's per-pixel, per-voxel and per-ray loops run compiled (numba,
``plantnbv.planner.kernels``) since commit ``BASELINE``'s successor; before, they were whole-array
NumPy/OpenCV/SciPy passes. This script plans the same frames with both versions, in one run:
multi-view sequences of simulated scenes (each goal view rendered at the goal pose, no arm), one
fresh planner per sequence, each version in its own process on a ``git worktree`` of its commit.
A sequence ends before its first coverage view (no jump-edge region left): how that view's moves
are chosen changed after the kernels (the view sphere, stop 26), so it is not the same work.
It reports the CPU time of the planning thread per stage (``PlanResult.cpu_timings_s``, median and
p95 over the views) and checks that both versions planned the same: the same goal poses, reasons,
scores and leaf-to-track ids in every view. Both versions flag the frames with the same filter
settings (10°, 8-neighbourhood, and without the edge's noise test of stop 30, which the baseline
does not have), so that only the planner differs.

Run: ``.venv/bin/python bench/bench_kernels.py [--baseline REV] [--scenes N] [--views N]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers.worktree import ROOT, revision_tree, run_in_tree  # noqa: E402

OUT = ROOT / "docs" / "bench" / "kernels.md"
BASELINE = "f38b088"  # the last commit before the compiled kernels
KINDS = ("plant", "occlusion", "ambiguity", "random")
STAGES = ("segmentation", "regions", "fusion", "volume", "nbv")
PLAN = ("segmentation", "regions", "volume", "nbv")  # the "whole plan"

# Run inside each version's tree (its own sources first on sys.path): plan every sequence.
_WORKER = r"""
import dataclasses, pickle, sys
import numpy as np
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.edge.filters import FilterParams, compute_flags
from plantnbv.edge.sim import CameraModel, Renderer, make_scene

cases, views, stages, out = pickle.loads(open(sys.argv[1], "rb").read())
cam = CameraModel.camcube3()
rows, cpu = {}, []
for kind, seed in cases:
    scene = make_scene(kind, seed=seed)
    plant = scene.plants[0]
    box = plant.box_world
    fp = FilterParams(box_min_m=tuple(box[0]), box_max_m=tuple(box[1]), threshold_deg=10.0,
                      neighbourhood=8)
    if "noise_sigmas" in FilterParams.__dataclass_fields__:  # stop 30: the baseline has no
        fp = dataclasses.replace(fp, noise_sigmas=0.0)     # noise test; the same flags in both
    params = PlannerParams()
    if hasattr(params.nbv, "coverage_candidates"):  # later than the baseline: the regions' alone
        params = dataclasses.replace(
            params, nbv=dataclasses.replace(params.nbv, coverage_candidates=False)
        )
    planner = Planner(params)
    T = plant.start_pose_world_camera
    seq = []
    for v in range(views):
        r = Renderer(scene, cam).render(T, seed=seed + v)  # the same renderer in both versions
        fl = compute_flags(r.depth_m, r.amplitude, r.K, r.distortion, r.T_world_camera, fp,
                           saturated=r.saturated)
        res = planner.plan(r.depth_m, fl, r.K, T, r.distortion, box_world_m=box)
        if res.reason.startswith("coverage"):
            break  # the coverage view's moves changed after the kernels (view sphere, stop 26)
        if all(s in res.cpu_timings_s for s in stages):
            cpu.append({s: res.cpu_timings_s[s] * 1e3 for s in stages} | {"kind": kind})
        goal = None if res.goal is None else res.goal.T_world_camera.copy()
        seq.append((goal, res.reason, res.score, dict(res.track_ids)))
        if res.goal is None:
            break
        T = res.goal.T_world_camera
    rows[(kind, seed)] = seq
open(out, "wb").write(pickle.dumps((rows, cpu)))
"""


def _same(a: dict, b: dict) -> list[str]:
    """Scenes whose plans differ between two versions."""
    bad = []
    for key, seq in a.items():
        other = b.get(key, [])
        ok = len(seq) == len(other)
        for (ga, ra, sa, ta), (gb, rb, sb, tb) in zip(seq, other, strict=False):
            ok &= (ga is None) == (gb is None) and ra == rb and ta == tb
            ok &= ga is None or gb is None or bool(np.allclose(ga, gb, rtol=0, atol=1e-9))
            ok &= (sa is None) == (sb is None)
            ok &= (
                sa is None
                or sb is None
                or bool(np.isclose(sa, sb, rtol=1e-9, atol=0, equal_nan=True))
            )
        if not ok:
            bad.append(f"{key[0]} seed {key[1]}")
    return bad


def _stats(cpu: list[dict], stage: str | None) -> tuple[float, float]:
    vals = [sum(c[s] for s in PLAN) if stage is None else c[stage] for c in cpu]
    return statistics.median(vals), float(np.percentile(vals, 95))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=BASELINE, help=f"git revision to compare ({BASELINE})")
    ap.add_argument("--scenes", type=int, default=4, help="seeds per scene kind (4)")
    ap.add_argument("--views", type=int, default=3, help="views per sequence (3)")
    ap.add_argument("--reps", type=int, default=2, help="times each version plans them all (2)")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    cases = [(k, 301 + i) for k in KINDS for i in range(a.scenes)]
    t0 = time.monotonic()
    with (
        tempfile.TemporaryDirectory() as tmp_s,
        revision_tree(a.baseline, Path(tmp_s) / "baseline", "bench_kernels") as base,
    ):
        if base is None:
            print("bench_kernels: nothing measured")
            return 0
        tmp = Path(tmp_s)
        results = {}
        load = [os.getloadavg()[0]]
        # Alternate the versions so that a change in the machine's load hits both.
        for _rep in range(a.reps):
            for name, tree in (("baseline", base), ("kernels", ROOT)):
                rows, cpu = run_in_tree(tree, _WORKER, (cases, a.views, STAGES), tmp)
                prev = results.get(name, (rows, []))
                results[name] = (rows, prev[1] + cpu)
        load.append(os.getloadavg()[0])
    (rows_b, cpu_b), (rows_k, cpu_k) = results["baseline"], results["kernels"]
    differ = _same(rows_k, rows_b)
    lines = [
        "## Compiled kernels against the vectorised planner",
        "",
        f"`python bench/bench_kernels.py` — {len(cases)} sequences ({', '.join(KINDS)} × seeds "
        f"301–{300 + a.scenes}), up to {a.views} views each, ending before a coverage view "
        "(no jump-edge region left: its moves changed after the kernels, the view sphere of "
        "stop 26, so it is not the same work in both versions) (the goal view rendered at the "
        f"goal pose, no arm), a fresh planner per sequence, each version planning them all "
        f"{a.reps}× in its own process, alternating; baseline = `{a.baseline}` (NumPy / OpenCV "
        f"/ SciPy whole-array passes), kernels = this tree (numba). Machine: {os.cpu_count()} "
        f"cores, load average {load[0]:.1f} at the start and {load[1]:.1f} at the end. CPU "
        "time of the planning thread per view (`PlanResult.cpu_timings_s`), median / p95 [ms] "
        f"over {len(cpu_k)} planned views; whole plan = segmentation + regions + volume + "
        "NBV (fusion apart).",
        "",
        "| stage | baseline median | baseline p95 | kernels median | kernels p95 | speed-up "
        "(median) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for stage in (*STAGES, None):
        bm, bp = _stats(cpu_b, stage)
        km, kp = _stats(cpu_k, stage)
        name = "whole plan" if stage is None else stage
        lines.append(
            f"| {name} | {bm:.2f} | {bp:.2f} | {km:.2f} | {kp:.2f} | {bm / max(km, 1e-9):.2f}× |"
        )
    lines += [
        "",
        "Per scene kind, median [ms] (baseline → kernels; the issue's targets: segmentation "
        "≤ 5 ms on `plant`, whole plan ≤ 30 ms):",
        "",
        "| kind | views | segmentation | whole plan | whole plan p95 |",
        "|---|---:|---:|---:|---:|",
    ]
    for kind in KINDS:
        kb = [c for c in cpu_b if c.get("kind") == kind]
        kk = [c for c in cpu_k if c.get("kind") == kind]
        if not kb or not kk:
            continue
        (sb, _), (sk, _) = _stats(kb, "segmentation"), _stats(kk, "segmentation")
        (wb, wpb), (wk, wpk) = _stats(kb, None), _stats(kk, None)
        lines.append(
            f"| {kind} | {len(kk)} | {sb:.2f} → {sk:.2f} | {wb:.2f} → {wk:.2f} | "
            f"{wpb:.2f} → {wpk:.2f} |"
        )
    lines += [
        "",
        "Same plans in both versions (goal poses to 1e-9, reasons, scores to 1e-9 relative, "
        f"leaf-to-track ids, in every view): **{len(rows_k) - len(differ)} of {len(rows_k)} "
        "sequences**" + (f"; differ: {', '.join(differ)}." if differ else "."),
        "",
        f"(benchmark run took {time.monotonic() - t0:.0f} s)",
    ]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
