"""``plantnbv demo`` as a subprocess (headless): its exit code reflects what the loop did."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

# a free port: demos of other runs on this machine may hold the default endpoint
DEMO = [sys.executable, "-m", "plantnbv.system.demo", "--listen", "auto"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_demo_exit_code_reflects_the_checks(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run(
        [*DEMO, "--out", str(out)], capture_output=True, text=True, timeout=1400, env=ENV
    )
    text = p.stdout + p.stderr
    verdicts = re.findall(r"^(PASS|FAIL)  (.+)$", p.stdout, flags=re.M)
    assert verdicts, text
    names = [n for _, n in verdicts]
    assert any(n.startswith("occlusion") for n in names)
    assert any(n.startswith("ambiguity") for n in names)
    all_pass = all(v == "PASS" for v, _ in verdicts)
    assert (p.returncode == 0) == all_pass, text
    # The README's main job: the loop does what it should on both of the paper's situations.
    assert all_pass, text
    # what it wrote is there and consistent with its verdicts
    assert (out / "session.mcap").stat().st_size > 0
    assert (out / "report.csv").exists()
    report = json.loads((out / "report.json").read_text())
    occl = next(r for r in report["plants"] if r["scene"] == "occlusion")
    areas = occl["ground_truth"]["target_area_cm2_per_view"]
    (occl_pass,) = [v for v, n in verdicts if n.startswith("occlusion: hidden leaf's observed")]
    assert (occl_pass == "PASS") == (len(areas) > 1 and areas[-1] >= 1.1 * areas[0]), text
    assert (out / "fig-occlusion.png").stat().st_size > 10_000
    assert (out / "fig-ambiguity.png").stat().st_size > 10_000
    # one progress line per planned view
    assert re.search(r"^\[occlusion\] view 0 ", p.stdout, flags=re.M), text


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_without_the_planner_fails_clearly(tmp_path):
    p = subprocess.run(
        [*DEMO, "--out", str(tmp_path / "d"), "--scenes", "occlusion", "--without", "planner",
         "--startup-timeout", "12"],
        capture_output=True, text=True, timeout=800, env=ENV,
    )  # fmt: skip
    text = p.stdout + p.stderr
    assert p.returncode != 0, text
    assert "planner did not come up" in text, text
    assert "demo FAILED" in text
    assert not re.search(r"^PASS  occlusion", p.stdout, flags=re.M), text
