"""Held-out conditions: does ``ours`` still earn its move where the evaluation does not look?

Run: ``.venv/bin/python bench/bench_generality.py [--seeds N] [--first-seed S] [--out FILE]
[--only CONDITION] [--set STAGE.FIELD=VALUE]``
(writes docs/bench/generality.md; about 20 min on two cores with the defaults). An analysis, not a
speed benchmark: ``make bench`` runs it only when named (``bench/run_all.py --only generality``).

1. **What the goal view adds, per condition.** `plant` scenes drawn with one parameter of the
   simulator held away from the evaluation's draw (start distance 0.40 m instead of 0.18–0.25 m,
   start tilt 45° instead of 5–30°, one leaf type, 12 or 60 leaves, a plant 2.5 times larger,
   and that plant seen from 0.39 m), seeds from 2001 (never used for a choice). Per start view,
   one goal, no arm (teleported): the plant's leaf surface newly seen by the goal view of
   ``ours`` and ``paper45``, against 24 random 45° rotations through the pivot of ``ours``
   (their mean, ``random45``, and their best). The same protocol as
   docs/bench/planner.md, "What the goal view adds" (:func:`bench_planner.goal_view_row`).
2. **Where the prediction goes wrong.** For the first two conditions, every ray of a 16×16 grid of
   12 random 45° views per start view is classified twice: by what the scorer's ray cast meets
   first in the volume (nothing, an occupied voxel, unknown space the current view looked into,
   frontier: unknown space near observed surface), and by what the renderer shows on that ray
   (nothing, leaf surface seen at the start, new leaf surface, other surface inside the plant's
   box — stem, petioles — or outside it — pot, table).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planner import _frames, goal_view_row  # noqa: E402

from plantnbv.common.geometry import rotate_pose_about  # noqa: E402
from plantnbv.planner.cli import parse_overrides  # noqa: E402
from plantnbv.planner.config import PlannerParams  # noqa: E402
from plantnbv.planner.core import Planner, _FrameContext  # noqa: E402
from plantnbv.planner.errors import PlannerConfigError  # noqa: E402
from plantnbv.system.report import bootstrap_interval  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "generality.md"

#: (name, what differs from the evaluation's `plant` draw, make_scene parameters)
CONDITIONS: tuple[tuple[str, str, dict], ...] = (
    ("as drawn", "nothing (the evaluation's draw, other seeds)", {}),
    ("far start", "start view 0.40 m from its leaf (drawn: 0.18–0.25 m)", {"distance_m": 0.40}),
    ("steep start", "start view tilted 45° (drawn: 5–30°)", {"tilt_deg": 45.0}),
    ("compound", "compound leaves only", {"leaf_type": "compound"}),
    ("lobed", "lobed leaves only", {"leaf_type": "lobed"}),
    ("lanceolate", "lanceolate leaves only", {"leaf_type": "lanceolate"}),
    ("dense", "60 leaves (drawn: 10–60)", {"n_leaves": 60}),
    ("sparse", "12 leaves", {"n_leaves": 12}),
    (
        "large plant",
        "leaves, petioles and stem × 2.5 and 50 leaves: 0.35–0.55 m² of leaf, a view at the "
        "working distance sees a few leaves (the issue's independent plant: ~50 leaves, 1.25 m²)",
        {"scale": 2.5, "n_leaves": 50},
    ),
    (
        "large plant, far start",
        "the large plant above, start view 0.39 m from its leaf: the setting of the issue's "
        "first measurement (NBV 1.4 %, random 4.8 %, best 8.3 %, NBV > random in 1 of 20)",
        {"scale": 2.5, "n_leaves": 50, "distance_m": 0.39},
    ),
)
PRED = ("nothing", "occupied", "looked", "frontier")
TRUTH = ("nothing", "seen leaf", "new leaf", "other, in box", "other, outside")


def _seed_row(args: tuple[int, dict, dict]) -> dict | None:
    seed, params, overrides = args
    (fr,) = _frames(["plant"], [seed], **params)
    return goal_view_row(fr, overrides)


def condition_rows(seeds, params: dict, overrides: dict | None = None) -> list[dict]:
    """:func:`bench_planner.goal_view_row` of every seed's start view under ``params`` (the
    seeds in parallel over the cores: the rows do not depend on each other), the planner with
    ``overrides`` (``{"nbv.X": value}``)."""
    import multiprocessing as mp

    jobs = [(int(s), params, dict(overrides or {})) for s in seeds]
    with mp.get_context("spawn").Pool(max(1, min(2, os.cpu_count() or 1))) as pool:
        rows = pool.map(_seed_row, jobs)
    return [row for row in rows if row]


_KEYS = ("ours", "paper45", "random45", "best_of_24")


def _gap_closed(x: np.ndarray) -> float:
    """(median ours − median random45) / (median best − median random45) of (N, 3) rows."""
    med = np.median(x, axis=0)
    return float((med[0] - med[1]) / max(med[2] - med[1], 1e-12))


def _summary(rows: list[dict]) -> dict:
    med = {s: float(np.median([r[s][0] for r in rows if s in r])) for s in _KEYS}
    paired = np.array([[r["ours"][0], r["random45"][0], r["best_of_24"][0]] for r in rows])
    gap = _gap_closed(paired) if len(paired) else float("nan")
    # seeds resampled whole (ours, random, best stay paired): how far the figure is from noise
    lo, hi = bootstrap_interval(paired, _gap_closed) if len(paired) else (float("nan"),) * 2
    beats = sum(r["ours"][0] > r["random45"][0] for r in rows)
    ranks = [int((r["random_all"] > r["ours"][0]).sum()) for r in rows]
    return med | {
        "gap": gap,
        "gap_lo": lo,
        "gap_hi": hi,
        "beats": beats,
        "rank": float(np.median(ranks)),
        "n": len(rows),
    }


def ray_confusion(
    seeds, params: dict, n_views: int = 12, cells: int = 16
) -> tuple[np.ndarray, float]:
    """Counts (PRED × TRUTH) of the scorer's first hit against the rendered truth (module doc),
    on `plant` scenes drawn with ``params``.

    Returns:
        (counts, median Spearman correlation of the predicted score with the true coverage added
        over each start view's random views).
    """
    from scipy.stats import spearmanr

    counts = np.zeros((len(PRED), len(TRUTH)), np.int64)
    rhos = []
    for fr in _frames(["plant"], seeds, **params):
        r, fl, rd, plant = fr["r"], fr["flags"], fr["rd"], fr["plant"]
        T = np.asarray(r.T_world_camera, dtype=np.float64)
        box = np.asarray(plant.box_world, dtype=np.float64)
        planner = Planner(PlannerParams())
        res = planner.plan(r.depth_m, fl, r.K, T, r.distortion, box_world_m=box)
        if res.goal is None or planner.volume is None:
            continue
        vol = planner.volume
        H, W = r.depth_m.shape
        # The scorer the plan itself used (its construction is the planner's, not copied here).
        ctx = _FrameContext(r.K, r.distortion, (H, W), res.points_m, fl)
        sc = planner._scorer(T, ctx)
        ids = [int(i) for i in plant.leaf_ids]
        vis0 = rd.visible_samples(T)
        # The renderer's fixed leaf samples, and which of them the start view saw.
        sample_pts = np.concatenate([rd.leaf_samples(i) for i in ids])
        seen = np.concatenate([vis0[i] for i in ids])
        tree = cKDTree(sample_pts)
        area = {i: rd.sample_area_m2(i) for i in ids}
        pivot = res.goal.pivot_world_m
        m = pivot - T[:3, 3]
        rng = np.random.default_rng(fr["seed"])
        zero = np.zeros(len(sc.state), bool)
        scores, gains = [], []
        us = ((np.arange(cells) + 0.5) * W / cells).astype(np.int64)
        vs = ((np.arange(cells) + 0.5) * H / cells).astype(np.int64)
        vv, uu = np.meshgrid(vs, us, indexing="ij")
        for _ in range(n_views):
            u = rng.normal(size=3)
            u -= (u @ m) * m / (m @ m)
            P = rotate_pose_about(T, u / np.linalg.norm(u), np.radians(45.0), pivot)
            vid, _z = sc.first_hit(P, cells)
            hit = vid >= 0
            st = np.where(hit, sc.state[np.maximum(vid, 0)], -1)
            looked = hit & sc.looked[np.maximum(vid, 0)]
            pred = np.where(~hit, 0, np.where(st == 1, 1, np.where(looked, 2, 3)))
            rr = rd.render(P, seed=1, noise=False)
            d = rr.depth_m[vv.ravel(), uu.ravel()]
            g = rr.gt_leaf_id[vv.ravel(), uu.ravel()]
            pw = (sc.rays(cells) * d[:, None]) @ P[:3, :3].T + P[:3, 3]
            fin = np.isfinite(d)
            leaf = fin & np.isin(g, ids)
            _dist, j = tree.query(np.where(leaf[:, None], pw, 0.0))
            in_box = np.all((pw >= vol.origin_m) & (pw <= vol.box_max_m), axis=1)
            truth = np.zeros(len(d), np.int64)
            truth[leaf & seen[j]] = 1
            truth[leaf & ~seen[j]] = 2
            truth[fin & ~leaf & in_box] = 3
            truth[fin & ~leaf & ~in_box] = 4
            np.add.at(counts, (pred, truth), 1)
            scores.append(sc.score(sc.predict_many([P], [zero])[0]))
            v = rd.visible_samples(P)
            gains.append(sum(float((v[i] & ~vis0[i]).sum()) * area[i] for i in ids))
        rhos.append(spearmanr(scores, gains).correlation)
    return counts, float(np.nanmedian(rhos))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24, help="seeds per condition (24)")
    ap.add_argument("--first-seed", type=int, default=2001, help="first seed (2001)")
    ap.add_argument(
        "--confusion-seeds", type=int, default=16, help="seeds of part 2 (16; 0 = no part 2)"
    )
    ap.add_argument("--out", default=str(OUT), help="markdown to write (docs/bench/generality.md)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="STAGE.FIELD=VALUE",
        help="planner parameter override for every strategy, as plantnbv-planner's --set "
        "(repeatable; e.g. nbv.surface_incidence_max_deg=70)",
    )
    ap.add_argument("--only", action="append", default=[], help="run only these conditions")
    ns = ap.parse_args(argv)
    try:
        overrides = parse_overrides(ns.set)
        PlannerParams().with_overrides(overrides)  # a bad key or value fails here, before a run
    except PlannerConfigError as exc:
        ap.error(str(exc))
    conditions = [c for c in CONDITIONS if not ns.only or c[0] in ns.only]
    if ns.only and len(conditions) != len(set(ns.only)):
        ap.error(f"--only: unknown condition in {ns.only}; known: {[c[0] for c in CONDITIONS]}")
    seeds = list(range(ns.first_seed, ns.first_seed + ns.seeds))
    lines = [
        "## Held-out conditions: what the goal view adds",
        "",
        f"`python bench/bench_generality.py` (module docstring); `plant` seeds {seeds[0]}–"
        f"{seeds[-1]}, noise on, one goal per start view, teleported. Coverage added: the "
        "plant's leaf surface newly seen by the goal view (share of its sampled leaf surface, "
        "median over seeds). `random45`: mean of 24 random 45° rotations through the pivot of "
        "`ours`; best: the best of them; gap closed = (ours − random45) / (best − random45) of "
        "the medians (the issue's target: ≥ 0.6), with its 95 % bootstrap interval over the seeds "
        "(each seed's three figures resampled together); rank: how many of the 24 random views "
        "added more than `ours` (median; 11.5 is a random pick).",
        "",
        "| condition | what differs | seeds with a goal | ours | paper45 | random45 | best of 24 "
        "| gap closed | ours > random45 (seeds) | rank of ours in 24 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    if overrides:
        lines[2] += (
            " Planner overrides: " + ", ".join(f"`{k}={v}`" for k, v in overrides.items()) + "."
        )
    for name, what, params in conditions:
        s = _summary(condition_rows(seeds, params, overrides))
        lines.append(
            f"| {name} | {what} | {s['n']} | {s['ours'] * 100:.1f} % | {s['paper45'] * 100:.1f} % "
            f"| {s['random45'] * 100:.1f} % | {s['best_of_24'] * 100:.1f} % | {s['gap']:.2f} "
            f"({s['gap_lo']:.2f}–{s['gap_hi']:.2f}) | "
            f"{s['beats']}/{s['n']} | {s['rank']:.1f} |"
        )
        print(lines[-1], flush=True)
    cseeds = list(range(ns.first_seed, ns.first_seed + ns.confusion_seeds))
    confusion = [c for c in CONDITIONS[:2] if c in conditions] if cseeds else []  # drawn, far
    for name, _what, params in confusion:
        counts, rho = ray_confusion(cseeds, params)
        lines += [
            "",
            f'### Where the prediction goes wrong (condition "{name}")',
            "",
            f"Seeds {cseeds[0]}–{cseeds[-1]}, 12 random 45° views per start view, 16×16 rays "
            "each. Rows: what the scorer's ray cast meets first in the volume; columns: what "
            "the renderer shows on the same ray. Median Spearman correlation of the predicted "
            f"score with the true coverage added, over each start view's 12 views: **{rho:.2f}**.",
            "",
            "| predicted \\ true | " + " | ".join(TRUTH) + " | share new |",
            "|---" * (len(TRUTH) + 2) + "|",
        ]
        for i, p in enumerate(PRED):
            row = counts[i]
            lines.append(
                f"| {p} | "
                + " | ".join(str(int(x)) for x in row)
                + f" | {row[2] / max(row.sum(), 1):.2f} |"
            )
        print("\n".join(lines[-8:]), flush=True)
    lines += [
        "",
        f"Load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.",
    ]
    text = "\n".join(lines) + "\n"
    Path(ns.out).parent.mkdir(parents=True, exist_ok=True)
    Path(ns.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
