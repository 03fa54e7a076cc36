"""Segmentation benchmark → docs/bench/segmentation.md.

Our planar segmentation (:func:`plantnbv.planner.segmentation.segment_leaves`) against Open3D's
RANSAC ``segment_plane`` (normals + repeated ``segment_plane``, as in bench/bench_planner.py) on
the same 200×200 simulator start frames of held-out seeds: time per frame (median, p95) and the
CVPPP quality measures (SBD, |DiC|) against the renderer's ground truth.

Run: ``.venv/bin/python bench/bench_segmentation.py [--quick] [--kinds random,occlusion]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_planner import _frames, o3d_segment_plane  # noqa: E402

from plantnbv.planner.metrics import difference_in_count, symmetric_best_dice  # noqa: E402
from plantnbv.planner.segmentation import segment_leaves  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "segmentation.md"
SEEDS = tuple(range(201, 211))
KINDS = "plant,random,occlusion,ambiguity"
TARGET_MS = 5.0  # segmentation median on plant frames


def sim_frames(kinds, seeds):
    """Start frames of ``kinds`` × ``seeds``, rendered with noise and filtered like the edge."""
    return [dict(fr, kind=fr["name"]) for fr in _frames(kinds, seeds)]


def _stats_ms(ts):
    a = np.asarray(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 95))


def load_baseline(path: Path):
    """``segment_leaves`` of another version of segmentation.py (e.g. ``git show main:…``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("segmentation_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.segment_leaves


def run(frames, reps, baseline=None):
    """Per kind and method: times, SBD and |DiC| lists."""
    rows: dict[tuple[str, str], dict[str, list]] = {}
    for fr in frames:
        r, fl = fr["r"], fr["flags"]
        gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
        gt = np.where(np.isin(gt, np.unique(gt[gt > 0])), gt, 0)

        def ours(r=r, fl=fl):
            return segment_leaves(r.depth_m, fl, r.K, r.distortion, with_outlines=False).labels

        ours()  # warm the caches of rays
        methods = [("ours", ours, reps)]
        if baseline is not None:

            def base(r=r, fl=fl):
                return baseline(r.depth_m, fl, r.K, r.distortion, with_outlines=False).labels

            base()
            methods.append(("baseline", base, reps))
        methods.append(
            ("Open3D segment_plane", lambda fr=fr: o3d_segment_plane(fr), max(1, reps // 3))
        )
        for name, fn, n in methods:
            row = rows.setdefault((fr["kind"], name), {"t": [], "cpu": [], "sbd": [], "dic": []})
            for _ in range(n):
                t0, c0 = time.perf_counter(), time.thread_time()
                lab = fn()
                row["t"].append(time.perf_counter() - t0)
                row["cpu"].append(time.thread_time() - c0)
            row["sbd"].append(symmetric_best_dice(lab, gt))
            row["dic"].append(abs(difference_in_count(lab, gt)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 seeds, 3 repetitions, no report")
    ap.add_argument("--kinds", default=KINDS)
    ap.add_argument("--seeds", type=int, default=len(SEEDS), help="seeds from 201")
    ap.add_argument("--reps", type=int, default=15, help="repetitions per frame (ours)")
    ap.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="another segmentation.py to time on the same frames (git show main:… > FILE)",
    )
    ap.add_argument("--out", type=Path, default=None, help="report path (default: docs/bench)")
    a = ap.parse_args()
    kinds = a.kinds.split(",")
    seeds = SEEDS[:3] if a.quick else tuple(range(201, 201 + a.seeds))
    reps = 3 if a.quick else a.reps
    baseline = load_baseline(a.baseline) if a.baseline else None
    rows = run(sim_frames(kinds, seeds), reps, baseline)
    lines = [
        "# Segmentation: ours vs Open3D segment_plane",
        "",
        f"200×200 CamCube start frames of seeds {seeds[0]}–{seeds[-1]} per kind (noise on, edge",
        f"filter 10°/8 neighbours), {reps} repetitions per frame for ours, {max(1, reps // 3)} for",
        "Open3D (normals + repeated `segment_plane`, 3 mm, 200 iterations). Quality against the",
        "renderer's ground truth (out-of-box pixels removed): SBD and |DiC| (CVPPP).",
        "",
        "Command: `.venv/bin/python bench/bench_segmentation.py "
        f"--seeds {len(seeds)} --reps {reps}"
        + (f" --kinds {a.kinds}" if a.kinds != KINDS else "")
        + (f" --baseline {a.baseline.name}`" if baseline else "`")
        + (
            f" (baseline: {a.baseline.name}, another version's segmentation.py, e.g. "
            "`git show REV:planner/src/plantnbv/planner/segmentation.py`)"
            if baseline
            else ""
        ),
        "",
        f"Machine load (1-min average) at the start: {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} CPUs. Wall time and the thread's CPU time (less sensitive to other",
        "processes on a shared machine) are both given; for Open3D the CPU time is the calling",
        "thread's only (its worker threads are not counted).",
        "",
        "| scene | method | median [ms] | p95 [ms] | CPU median [ms] | CPU p95 [ms] | SBD (mean) "
        "| |DiC| (mean) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (kind, name), row in rows.items():
        med, p95 = _stats_ms(row["t"])
        cmed, cp95 = _stats_ms(row["cpu"])
        lines.append(
            f"| {kind} | {name} | {med:.2f} | {p95:.2f} | {cmed:.2f} | {cp95:.2f} | "
            f"{statistics.fmean(row['sbd']):.3f} | {statistics.fmean(row['dic']):.2f} |"
        )
    for name in ("ours", "baseline", "Open3D segment_plane"):
        if not any(n == name for _, n in rows):
            continue
        ts = [t for (k, n), row in rows.items() if n == name for t in row["t"]]
        cs = [t for (k, n), row in rows.items() if n == name for t in row["cpu"]]
        med, p95 = _stats_ms(ts)
        cmed, cp95 = _stats_ms(cs)
        lines.append(f"| all | {name} | {med:.2f} | {p95:.2f} | {cmed:.2f} | {cp95:.2f} | | |")
    if ("plant", "ours") in rows:
        med, _ = _stats_ms(rows[("plant", "ours")]["t"])
        cmed, _ = _stats_ms(rows[("plant", "ours")]["cpu"])
        verdict = "met" if cmed <= TARGET_MS else "not met"
        lines += [
            "",
            f"Target: ours ≤ {TARGET_MS:.0f} ms median on `plant` frames; measured {med:.2f} ms "
            f"wall, {cmed:.2f} ms CPU (**{verdict}** on the CPU figure).",
        ]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out or not a.quick:
        out = a.out or OUT
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)


if __name__ == "__main__":
    main()
