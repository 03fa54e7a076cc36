"""The offline CLI: plantnbv-planner plan FILE.npz --json [--png]."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from helpers import planner_synthetic as syn
from plantnbv.common.geometry import transform_points
from plantnbv.planner.cli import main


def _write(path, f, T):
    np.savez(path, depth_m=f.depth_m, amplitude=f.amplitude, K=f.K, T_world_camera=T, flags=f.flags)


def test_plan_json_in_world_frame(tmp_path, capsys):
    f = syn.occlusion_scene()
    T = np.eye(4)
    T[:3, 3] = [0.4, -0.1, 0.3]
    path = tmp_path / "occ.npz"
    _write(path, f, T)
    assert main(["plan", str(path), "--json", "--png", str(tmp_path / "fig.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"leaves", "regions", "goal"}
    assert len(out["leaves"]) == 2
    assert {"id", "normal", "centroid_m", "area_m2", "n_pixels"} <= set(out["leaves"][0])
    assert out["regions"][0]["kind"] == "occlusion"
    assert out["regions"][0]["n_points"] >= 20
    # World frame: the camera sits at T's translation, the leaves ~17–20 cm in front of it.
    z = np.array([lf["centroid_m"][2] for lf in out["leaves"]]) - 0.3
    assert np.all((z > 0.15) & (z < 0.22))
    g = out["goal"]
    Tg = np.array(g["T_world_camera"])
    assert Tg.shape == (4, 4) and np.isclose(g["angle_deg"], 45.0)
    pivot = np.array(g["pivot_m"])
    assert np.isclose(np.linalg.norm(Tg[:3, 3] - pivot), np.linalg.norm(T[:3, 3] - pivot))
    assert np.allclose(
        transform_points(np.linalg.inv(Tg), pivot), transform_points(np.linalg.inv(T), pivot)
    )
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def test_plan_single_leaf_gives_null_goal_and_bad_file_exit_code(tmp_path):
    f = syn.single_leaf_scene()
    path = tmp_path / "one.npz"
    _write(path, f, np.eye(4))
    cmd = [sys.executable, "-m", "plantnbv.planner.cli", "plan", str(path), "--json"]
    out = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
    assert out["goal"] is None and out["regions"] == []
    np.savez(tmp_path / "bad.npz", depth_m=f.depth_m)
    bad = subprocess.run(
        [*cmd[:4], str(tmp_path / "bad.npz"), "--json"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "lacks keys" in bad.stderr
