"""``plantnbv eval``: metrics come from the runs, and a deliberately broken strategy scores worse."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from plantnbv.system.evaluate import main, read_rows_csv, summarize


def _mean(rows, strategy, key):
    v = [r[key] for r in rows if r["strategy"] == strategy and key in r]
    v = [x for x in v if isinstance(x, (int, float)) and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


@pytest.mark.slow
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
    assert f"{ours:.2f}" in text and "## Goals of the issue" in text
    assert (tmp_path / "img" / "evaluation_area_gain.png").stat().st_size > 5000


@pytest.mark.slow
def test_eval_quick_command(tmp_path):
    out = tmp_path / "evaluation.md"
    p = subprocess.run(
        [sys.executable, "-m", "plantnbv.system.evaluate", "--quick", "--no-progress",
         "--out", str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    rows = read_rows_csv(tmp_path / "evaluation_runs.csv")
    kinds = {r["scene"] for r in rows}
    assert kinds == {"occlusion", "ambiguity", "random"}
    assert len(rows) == 3 * 8 * 8  # kinds × scenes × strategies
    for kind, key in (("occlusion", "target_gain_abs_cm2"), ("random", "plant_gain")):
        sub = [r for r in rows if r["scene"] == kind]
        good = _mean(sub, "paper45", key)
        bad = _mean(sub, "broken", key)
        assert bad < good, (kind, key, good, bad)
