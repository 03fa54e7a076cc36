"""Monitoring rounds over the simulated tray: the per-plant report a grower reads."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def test_rounds_command_reports_every_plant_of_the_tray(tmp_path):
    exe = Path(sys.executable).parent / "plantnbv"
    out = tmp_path / "rounds"
    r = subprocess.run(
        [str(exe), "rounds", "--seed", "0", "--out", str(out), "--max-views", "2"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "round-tray-0.json").read_text())
    plants = report["plants"]
    assert [p["plant"] for p in plants] == list(range(6))  # the 2 × 3 tray
    rows = list(csv.DictReader((out / "round-tray-0.csv").open()))
    for p in plants:
        assert 1 <= p["views_used"] <= 2
        assert p["leaf_count"] == len(p["leaves"]) > 0
        for leaf in p["leaves"]:
            assert leaf["area_m2"] > 0
            n = leaf["normal"]
            assert abs(sum(x * x for x in n) - 1.0) < 1e-6
            assert leaf["views"] and set(leaf["views"]) <= set(range(p["views_used"]))
        # the leaves lie on this plant: near its pot, above the table (world frame, metres)
        xs = [leaf["centroid_m"][0] for leaf in p["leaves"]]
        assert min(xs) > 0.3 and max(xs) < 0.85
        assert sum(1 for row in rows if int(row["plant"]) == p["plant"]) == p["leaf_count"]
