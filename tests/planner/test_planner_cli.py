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
    # The paper's rule pins the goal's geometry (45°, same distance); ``ours`` is tested below.
    argv = [
        "plan",
        str(path),
        "--json",
        "--png",
        str(tmp_path / "fig.png"),
        "--strategy",
        "paper45",
    ]
    assert main(argv) == 0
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
    np.save(tmp_path / "lone.npy", f.depth_m)  # an .npy array, not an .npz archive
    lone = subprocess.run(
        [*cmd[:4], str(tmp_path / "lone.npy"), "--json"], capture_output=True, text=True
    )
    assert lone.returncode == 2 and "not an .npz archive" in lone.stderr
    assert "Traceback" not in lone.stderr


def test_plan_sequence_fuses_views_and_reports_each(tmp_path, capsys):
    f = syn.occlusion_scene()
    paths = []
    for i, dx in enumerate((0.0, 0.004, 0.008)):
        T = np.eye(4)
        T[0, 3] = dx  # the same plant seen from three nearby poses (world frame kept)
        g = syn.render(
            [
                syn.SynthLeaf((-0.012 - dx, 0.0, 0.17), (0.0, 0.15, -1.0), (0.03, 0.022)),
                syn.SynthLeaf((0.025 - dx, 0.005, 0.20), (0.2, 0.0, -1.0), (0.032, 0.022), 0.3),
            ]
        )
        paths.append(tmp_path / f"v{i}.npz")
        _write(paths[-1], g, T)
    assert main(["plan", *map(str, paths), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"leaves", "regions", "goal", "reason", "fused_leaf_count", "views"} <= set(out)
    assert len(out["views"]) == 3
    assert [v["file"] for v in out["views"]] == [str(p) for p in paths]
    assert out["views"][-1]["reason"] == out["reason"]
    assert out["fused_leaf_count"] == 2  # the two leaves, fused across the views
    assert out["views"][0]["goal"] is not None
    # The fused model persists across the sequence: by the third nearby view the hidden leaf is
    # seen enough (a fresh planner on that file alone would still send a goal).
    assert out["views"][2]["goal"] is None and out["reason"] == "target leaf seen enough"
    assert main(["plan", str(paths[2]), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["goal"] is not None
    g = out["views"][0]["goal"]
    assert g["strategy"] == "ours" and g["score"] > 0 and "target_m2" in g["score_terms"]
    # One file: exactly the keys of a single plan; --strategy selects the paper's rule.
    _write(tmp_path / "one.npz", f, np.eye(4))
    assert main(["plan", str(tmp_path / "one.npz"), "--json", "--strategy", "paper45"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert set(one) == {"leaves", "regions", "goal", "reason"}
    assert one["goal"]["strategy"] == "paper45" and one["goal"]["score"] is None
    assert np.isclose(one["goal"]["angle_deg"], 45.0)
