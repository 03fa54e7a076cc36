"""``plantnbv eval``: metrics come from the runs, and a deliberately broken strategy scores worse."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plantnbv.system.evaluate import (
    KINDS,
    SHIPPED_REPORT,
    STRATEGIES,
    main,
    read_rows_csv,
    summarize,
)


def _mean(rows, strategy, key):
    v = [r[key] for r in rows if r["strategy"] == strategy and key in r]
    v = [x for x in v if isinstance(x, (int, float)) and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_small_eval_scores_from_runs(tmp_path):
    out = tmp_path / "evaluation.md"
    rc = main(
        ["--kinds", "occlusion", "--scenes", "3", "--strategies", "none,ours,broken",
         "--best-of", "4", "--workers", "1", "--no-progress", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    rows = read_rows_csv(tmp_path / "evaluation_runs.csv")
    assert len(rows) == 9 and not any("error" in r for r in rows)
    # each row is one real run: views taken, stage times measured, ground-truth areas
    for r in rows:
        assert r["views"] >= 1 and r["plan_ms"] > 0 and r["target_area_start_cm2"] > 0
    assert all(r["views"] == 1 for r in rows if r["strategy"] == "none")
    ours = _mean(rows, "ours", "target_gain_abs_cm2")
    broken = _mean(rows, "broken", "target_gain_abs_cm2")
    assert ours > 1.0 and broken < 0.5 * ours, (ours, broken)
    # the report's table carries the means of these rows
    summ = summarize(rows)
    assert summ[("occlusion", "ours")].values["target_gain_abs_cm2"] == pytest.approx(ours)
    text = out.read_text()
    assert f"{ours:.2f}" in text and "## Goals, and what this run reached" in text
    assert (tmp_path / "img" / "evaluation_area_gain.png").stat().st_size > 5000


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_eval_quick_command(tmp_path):
    """The command as CI runs it: every kind and strategy, two scenes each, in subprocesses."""
    out = tmp_path / "evaluation.md"
    p = subprocess.run(
        [sys.executable, "-m", "plantnbv.system.evaluate", "--quick", "--scenes", "2",
         "--no-progress", "--out", str(out)],
        capture_output=True, text=True, timeout=3500, env={**os.environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    rows = read_rows_csv(tmp_path / "evaluation_runs.csv")
    assert not [r for r in rows if "error" in r]
    kinds = {r["scene"] for r in rows}
    assert kinds == set(KINDS)
    assert len(rows) == len(KINDS) * 2 * len(STRATEGIES)  # kinds × scenes × strategies
    for r in rows:
        assert r["cpu_s"] > 0 and 0 < r["coverage_0"] <= r["coverage_end"] <= 1
    for kind, key in (
        ("occlusion", "target_gain_abs_cm2"),
        ("random", "plant_gain"),
        ("plant", "coverage_added_1"),
    ):
        sub = [r for r in rows if r["scene"] == kind]
        good = _mean(sub, "paper45", key)
        bad = _mean(sub, "broken", key)
        assert bad < good, (kind, key, good, bad)
    text = out.read_text()
    assert "## Goal clearance and feasibility" in text and "## Time per run" in text
    assert (tmp_path / "img" / "evaluation_coverage.png").stat().st_size > 5000


@pytest.mark.timeout(1200)
def test_quick_never_writes_the_shipped_report(tmp_path, monkeypatch, capsys):
    """``--quick`` without ``--out`` writes to a temporary directory, not docs/evaluation.md."""
    before = SHIPPED_REPORT.read_bytes() if SHIPPED_REPORT.exists() else None
    mtime = SHIPPED_REPORT.stat().st_mtime_ns if before is not None else None
    # aimed at the shipped report explicitly: refused before anything runs
    assert main(["--quick", "--out", str(SHIPPED_REPORT), "--no-progress"]) == 2
    assert "shipped full report" in capsys.readouterr().err
    # from a working directory that has its own docs/evaluation.md: that one is left alone too
    local = tmp_path / "docs" / "evaluation.md"
    local.parent.mkdir()
    local.write_text("the full report\n")
    monkeypatch.chdir(tmp_path)
    args = ["--quick", "--kinds", "occlusion", "--scenes", "1", "--strategies", "none,ours"]
    assert main([*args, "--workers", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    wrote = Path(printed.split("wrote ", 1)[1].split(" (", 1)[0])
    assert wrote.name == "evaluation.md" and wrote.exists()
    assert wrote.resolve().parent != local.resolve().parent
    assert wrote.resolve() != SHIPPED_REPORT
    assert (wrote.parent / "evaluation_runs.csv").exists()
    assert local.read_text() == "the full report\n"
    assert not (tmp_path / "docs" / "evaluation_runs.csv").exists()
    assert not (tmp_path / "docs" / "img").exists()
    if before is not None:
        assert SHIPPED_REPORT.read_bytes() == before
        assert SHIPPED_REPORT.stat().st_mtime_ns == mtime


def test_bootstrap_interval_of_the_loop_gain_is_paired_seeded_and_honest():
    from plantnbv.system import report

    rng = np.random.default_rng(7)
    base = rng.uniform(0.5, 0.9, 100)
    rows = []
    for seed, b in enumerate(base):  # ours covers 25 % more than random45, up to noise
        rows.append({"scene": "plant", "seed": seed, "strategy": "random45", "coverage_end": b})
        rows.append({"scene": "plant", "seed": seed, "strategy": "ours", "coverage_end": 1.25 * b})
    rows.append(
        {"scene": "plant", "seed": 999, "strategy": "ours", "coverage_end": 1.0}
    )  # unpaired
    x = report._paired(rows, "plant", "coverage_end", "ours", "random45")
    assert x.shape == (100, 2)
    lo, hi = report.bootstrap_interval(x, report._median_ratio_gain)
    # each resample keeps its pairs: ours / random45 is 1.25 in every one of them
    assert lo == pytest.approx(0.25) and hi == pytest.approx(0.25)
    assert report.bootstrap_interval(x, report._median_ratio_gain) == (lo, hi)  # seeded
    # unpaired noise widens it, and the point estimate lies inside
    noisy = x.copy()
    noisy[:, 0] = rng.permutation(noisy[:, 0])
    lo2, hi2 = report.bootstrap_interval(noisy, report._median_ratio_gain)
    assert lo2 <= report._median_ratio_gain(noisy) <= hi2 and hi2 - lo2 > 0.05
    assert all(math.isnan(v) for v in report.bootstrap_interval(x[:1], report._median_ratio_gain))
    assert report._interval_text(math.nan, math.nan) == ""
    assert "bootstrap interval over the scenes 25.0 … 25.0 %" in report._interval_text(lo, hi)


def test_count_by_leaf_type_splits_the_error_by_the_plants_leaf_type():
    from plantnbv.system import report

    rows = [  # compound plants over-count, lanceolate ones under-count
        {"scene": "plant", "seed": 1, "strategy": "ours", "family": "compound",
         "leaves_true": 20, "leaves_model": 25},
        {"scene": "plant", "seed": 2, "strategy": "ours", "family": "compound",
         "leaves_true": 30, "leaves_model": 33},
        {"scene": "plant", "seed": 3, "strategy": "ours", "family": "lanceolate",
         "leaves_true": 40, "leaves_model": 36},
        {"scene": "plant", "seed": 4, "strategy": "ours", "family": "",
         "leaves_true": 10, "leaves_model": 10},
        {"scene": "plant", "seed": 5, "strategy": "random45", "family": "ovate",
         "leaves_true": 10, "leaves_model": 30},  # another strategy: not counted
        {"scene": "plant", "seed": 6, "strategy": "ours", "family": "ovate",
         "leaves_true": 10, "leaves_model": 30, "error": "boom"},  # failed run: not counted
    ]  # fmt: skip
    table = report.count_by_leaf_type(rows, "ours").splitlines()
    body = {
        line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in table[2:]
    }
    assert list(body) == ["`compound`", "`lanceolate`", "not recorded"]  # "" last
    # compound: +25 % and +10 %, median +17.5 % (rounds to +18 %), 1 of 2 within 10 %
    assert body["`compound`"] == ["2", "25.0", "29.0", "+18 %", "18 %", "1 of 2"]
    assert body["`lanceolate`"] == ["1", "40.0", "36.0", "-10 %", "10 %", "1 of 1"]
    assert body["not recorded"][-1] == "1 of 1"
    assert "No `plant` runs" in report.count_by_leaf_type(rows, "incr10")


def test_plant_worlds_carry_their_leaf_type():
    from plantnbv.edge.sim.plant import PLANT_LEAF_TYPES, leaf_type_of
    from plantnbv.system.loop import PlantWorld

    w = PlantWorld.make("plant", 3, leaf_type="lobed", n_leaves=10)
    assert w.family == "lobed" == leaf_type_of(w.scene.leaves)
    assert PlantWorld.make("plant", 3, leaf_type="mixed", n_leaves=12).family == "mixed"
    assert PlantWorld.make("plant", 1000).family in PLANT_LEAF_TYPES
    assert leaf_type_of([]) == ""
    assert PlantWorld.make("ambiguity", 3, family="stacked").family == "stacked"


def test_from_csv_refuses_what_is_not_a_runs_csv_and_leaves_the_report_alone(tmp_path, capsys):
    report = tmp_path / "evaluation.md"
    report.write_text("the full report\n")
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    (tmp_path / "empty.csv").write_text("scene,seed,strategy\n")
    (tmp_path / "binary.csv").write_bytes(bytes(range(128, 256)))
    cases = {
        "missing.csv": "cannot read it",
        "other.csv": "no column(s) ['scene', 'seed', 'strategy']",
        "empty.csv": "holds no runs",
        "binary.csv": "is not a runs CSV",
    }
    for name, message in cases.items():
        assert main(["--from-csv", str(tmp_path / name), "--out", str(report)]) == 2
        assert message in capsys.readouterr().err
    assert report.read_text() == "the full report\n"  # nothing written over it


def test_eval_and_rounds_refuse_an_unwritable_out_before_running(tmp_path, capsys, monkeypatch):
    from plantnbv.system import evaluate, rounds

    def must_not_run(*_a, **_k):
        raise AssertionError("ran before checking --out")

    monkeypatch.setattr(evaluate, "run_evaluation", must_not_run)
    monkeypatch.setattr(rounds, "run_rounds", must_not_run)
    blocker = tmp_path / "a_file"
    blocker.write_text("")  # a directory cannot be made under a file
    assert main(["--quick", "--out", str(blocker / "sub" / "e.md"), "--no-progress"]) == 2
    assert "--out: cannot write in" in capsys.readouterr().err
    assert rounds.main(["--out", str(blocker / "rounds")]) == 1
    assert "--out: cannot write in" in capsys.readouterr().err
    monkeypatch.undo()
    assert rounds.main(["--seed", "-1", "--out", str(tmp_path / "r")]) == 1
    assert "seed=-1" in capsys.readouterr().err


def test_count_by_size_bins_the_plants_by_their_observable_leaves():
    from plantnbv.system import report

    def row(seed, true, model):
        return {"scene": "plant", "seed": seed, "strategy": "ours", "family": "ovate",
                "leaves_true": true, "leaves_model": model}  # fmt: skip

    rows = [row(1, 12, 15), row(2, 19, 19), row(3, 20, 18), row(4, 60, 48)]
    table = report.count_by_size(rows).splitlines()
    body = {
        line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in table[2:]
    }
    assert list(body) == ["< 20", "20–34", "≥ 50"]  # empty bins are left out
    assert body["< 20"][:2] == ["2", "15.5"] and body["< 20"][-1] == "1 of 2"
    assert body["20–34"][3:5] == ["-10 %", "10 %"] and body["≥ 50"][3] == "-20 %"
