"""Monitoring rounds: visit every plant of a tray, run the NBV loop, report each plant.

For the simulator's ``tray`` scene (2 × 3 pots), each plant's start view is visited in turn, the
closed loop (:func:`plantnbv.system.loop.run_loop`, strategy ``ours`` by default) runs until the
planner's stop rule holds, and the planner's fused model of that plant becomes its report: leaf
count, and per leaf its observed area, plane normal, centroid and the views that saw it — the data
a grower or plant scientist tracks over time. Reports are written as JSON (one object per round)
and CSV (one row per leaf).

Run: ``plantnbv rounds [--seed S] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from plantnbv.common.cli_util import add_filled_subparser, check_writable_dir
from plantnbv.edge.sim import SimError
from plantnbv.system.errors import LoopConfigError, LoopError
from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
from plantnbv.system.scoring import observable_leaves, score_run
from plantnbv.system.strategies import get_strategies

CSV_FIELDS = (
    "scene",
    "seed",
    "plant",
    "plant_views_used",
    "plant_leaf_count",
    "leaf",
    "area_m2",
    "normal_x",
    "normal_y",
    "normal_z",
    "centroid_x_m",
    "centroid_y_m",
    "centroid_z_m",
    "n_views_seen",
)


def plant_report(
    scene: str,
    seed: int,
    plant: int,
    views_used: int,
    fused: list[dict],
    stop_reason: str = "",
    ground_truth: dict | None = None,
    min_area_m2: float = 2e-5,
) -> dict:
    """The report of one plant from the planner's fused model (``FusedModel.summary()``).

    Args:
        scene, seed, plant: where the plant is.
        views_used: views taken of it (start view included).
        fused: the fused leaves (dicts with ``track_id, area_m2, normal, centroid_m, views``).
        stop_reason: why the loop stopped.
        ground_truth: optional simulator truth to print beside the estimate (never used in it).
        min_area_m2: leaves smaller than this are left out (the fused model's own threshold).

    Returns:
        JSON-able dict.
    """
    leaves = []
    for t in sorted(fused, key=lambda d: -float(d["area_m2"])):
        if float(t["area_m2"]) < min_area_m2:
            continue
        leaves.append(
            {
                "leaf": int(t["track_id"]),
                "area_m2": float(t["area_m2"]),
                "normal": [float(x) for x in t["normal"]],
                "centroid_m": [float(x) for x in t["centroid_m"]],
                "views": [int(v) for v in t.get("views", [])],
            }
        )
    out = {
        "scene": scene,
        "seed": int(seed),
        "plant": int(plant),
        "views_used": int(views_used),
        "leaf_count": len(leaves),
        "leaves": leaves,
        "stop_reason": stop_reason,
    }
    if ground_truth is not None:
        out["ground_truth"] = ground_truth
    return out


def write_reports(reports: list[dict], out_dir: Path, stem: str = "report") -> tuple[Path, Path]:
    """Write ``<stem>.json`` (list of plant reports) and ``<stem>.csv`` (one row per leaf)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jp, cp = out_dir / f"{stem}.json", out_dir / f"{stem}.csv"
    jp.write_text(json.dumps({"plants": reports}, indent=1) + "\n")
    with open(cp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in reports:
            for lf in r["leaves"]:
                w.writerow(
                    {
                        "scene": r["scene"],
                        "seed": r["seed"],
                        "plant": r["plant"],
                        "plant_views_used": r["views_used"],
                        "plant_leaf_count": r["leaf_count"],
                        "leaf": lf["leaf"],
                        "area_m2": f"{lf['area_m2']:.6g}",
                        "normal_x": f"{lf['normal'][0]:.5f}",
                        "normal_y": f"{lf['normal'][1]:.5f}",
                        "normal_z": f"{lf['normal'][2]:.5f}",
                        "centroid_x_m": f"{lf['centroid_m'][0]:.5f}",
                        "centroid_y_m": f"{lf['centroid_m'][1]:.5f}",
                        "centroid_z_m": f"{lf['centroid_m'][2]:.5f}",
                        "n_views_seen": len(lf["views"]),
                    }
                )
    return jp, cp


def run_rounds(
    seed: int = 0,
    strategy: str = "ours",
    max_views: int = 4,
    plants: list[int] | None = None,
    progress=print,
    scene: str = "tray",
) -> list[dict]:
    """One monitoring round over every plant of a tray scene; returns the plant reports."""
    (strat,) = get_strategies([strategy])
    world = PlantWorld.make(scene, seed)
    idx = plants if plants is not None else list(range(len(world.scene.plants)))
    reports = []
    for i in idx:
        t0 = time.perf_counter()
        w = world.with_plant(i)
        run = run_loop(w, strat, LoopConfig(max_views=max_views), seed=seed * 100 + i)
        if not run.views:
            raise LoopError(f"plant {i}: {run.stop_reason}")
        sc = score_run(run)
        truth = {
            "observable_leaves": len(observable_leaves(run)),
            "sbd_last_view": round(float(sc["sbd"]), 4),
            "leaves_in_plant": len(run.leaf_ids),
        }
        rep = plant_report(scene, seed, i, run.n_views, run.views[-1].fused, run.stop_reason, truth)
        reports.append(rep)
        if progress:
            progress(
                f"plant {i}: {run.n_views} views, {rep['leaf_count']} leaves "
                f"(ground truth: {truth['observable_leaves']} observable), "
                f"stop: {run.stop_reason} [{time.perf_counter() - t0:.1f} s]"
            )
    return reports


def fill_rounds_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="tray seed (0)")
    p.add_argument("--out", default="plantnbv-rounds", help="output directory (plantnbv-rounds)")
    p.add_argument("--strategy", default="ours", help="view strategy (ours)")
    p.add_argument("--max-views", type=int, default=4, help="views per plant incl. start (4)")


_ROUNDS_HELP = "a monitoring round over the simulated tray → per-plant JSON/CSV reports"


def add_rounds_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``rounds`` to the umbrella CLI (``plantnbv rounds``)."""
    return add_filled_subparser(subparsers, "rounds", _ROUNDS_HELP, __doc__, fill_rounds_parser)


def run_rounds_command(a: argparse.Namespace) -> int:
    """The ``plantnbv rounds`` command. Returns the exit code."""
    try:
        check_writable_dir(a.out, "--out", LoopConfigError)  # before the round, not after it
        reports = run_rounds(a.seed, a.strategy, a.max_views)
    except (LoopError, SimError) as exc:
        print(f"rounds: {exc}", file=sys.stderr)
        return 1
    jp, cp = write_reports(reports, Path(a.out), f"round-tray-{a.seed}")
    n = int(np.sum([r["leaf_count"] for r in reports]))
    print(f"wrote {jp} and {cp}: {len(reports)} plants, {n} leaves")
    return 0


def main(argv=None) -> int:
    from plantnbv.system.evaluate import run_standalone

    return run_standalone("plantnbv rounds", __doc__, fill_rounds_parser, run_rounds_command, argv)


if __name__ == "__main__":
    sys.exit(main())
