"""Hand-eye calibration: exact recovery on consistent poses, residuals that expose a wrong mount,
degenerate inputs refused, and the simulated session's mount recovered within tolerance."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cv2")

from plantnbv.arm_bridge.cli import main as arm_main  # noqa: E402
from plantnbv.arm_bridge.hand_eye import (  # noqa: E402
    METHODS,
    HandEyeError,
    calibrate_hand_eye,
    pose_distance,
    residuals,
)
from plantnbv.common.geometry import rotation_about_axis  # noqa: E402

REC = Path(__file__).resolve().parents[2] / "recordings" / "calibration.mcap"
#: The documented tolerances on the mount (docs/calibration.md).
MOUNT_TOL_M = 0.002
MOUNT_TOL_RAD = math.radians(0.5)


def _pose(rng, angle_max_rad=math.pi, t_scale=0.3):
    axis = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = rotation_about_axis(axis / np.linalg.norm(axis), rng.uniform(0, angle_max_rad))
    T[:3, 3] = rng.normal(scale=t_scale, size=3)
    return T


def _synthetic(n=12, seed=0, noise_m=0.0, noise_rad=0.0):
    rng = np.random.default_rng(seed)
    X = _pose(rng, 0.3, 0.05)
    T_base_board = _pose(rng, 0.2, 0.5)
    Tg = np.stack([_pose(rng, 1.0, 0.4) for _ in range(n)])
    Tc = np.stack([np.linalg.inv(g @ X) @ T_base_board for g in Tg])
    if noise_m or noise_rad:
        for T in Tc:
            axis = rng.normal(size=3)
            T[:3, :3] = T[:3, :3] @ rotation_about_axis(axis / np.linalg.norm(axis), noise_rad)
            T[:3, 3] += rng.normal(scale=noise_m, size=3)
    return X, T_base_board, Tg, Tc


def test_exact_poses_give_the_mount_with_every_method():
    X, T_bb, Tg, Tc = _synthetic()
    res = calibrate_hand_eye(Tg, Tc)
    assert set(res.T_flange_camera) == set(METHODS)
    for m, Xm in res.T_flange_camera.items():
        dp, dr = pose_distance(Xm, X)
        assert dp < 1e-6 and dr < 1e-6, m
        r = res.residuals[m]
        assert r.board_position_rms_m < 1e-6 and r.axxb_rotation_rms_rad < 1e-6
    assert res.disagreement_m < 1e-6
    assert pose_distance(res.T_base_board, T_bb)[0] < 1e-6


def test_residuals_grow_with_noise_and_expose_a_wrong_mount():
    X, _, Tg, Tc = _synthetic(n=15, seed=1, noise_m=0.0005, noise_rad=math.radians(0.1))
    res = calibrate_hand_eye(Tg, Tc, ("tsai", "park", "daniilidis"))
    r = res.residuals[res.best]
    assert 1e-5 < r.board_position_rms_m < 0.005
    assert pose_distance(res.T_flange_camera[res.best], X)[0] < 0.003
    wrong = X.copy()
    wrong[:3, 3] += [0.01, 0.0, 0.0]  # 1 cm off
    assert residuals(wrong, Tg, Tc).board_position_rms_m > 3 * r.board_position_rms_m


def test_degenerate_inputs_are_refused():
    X, _, Tg, Tc = _synthetic(n=6)
    with pytest.raises(HandEyeError, match="needs >= 4"):
        calibrate_hand_eye(Tg[:3], Tc[:3])
    with pytest.raises(HandEyeError, match="unknown hand-eye method"):
        calibrate_hand_eye(Tg, Tc, ("tsai", "magic"))
    with pytest.raises(HandEyeError, match="same V"):
        calibrate_hand_eye(Tg, Tc[:5])
    same = Tg.copy()
    same[:, :3, :3] = Tg[0, :3, :3]  # pure translations: the rotation is unobservable
    with pytest.raises(HandEyeError, match="vary the orientation"):
        calibrate_hand_eye(same, Tc)


def _check_report(rep, tol_m=MOUNT_TOL_M, tol_rad=MOUNT_TOL_RAD):
    assert rep["best"] in METHODS
    for m in ("tsai", "park", "horaud", "daniilidis"):
        e = rep["truth_errors"][m]
        assert e["position_mm"] < tol_m * 1e3, (m, e)
        assert e["rotation_deg"] < math.degrees(tol_rad), (m, e)
        res = rep["methods"][m]["residuals"]
        assert res["board_position_rms_mm"] < 1.0
    if "andreff" in rep["truth_errors"]:  # linear: looser
        assert rep["truth_errors"]["andreff"]["position_mm"] < 1.5 * tol_m * 1e3
    assert rep["disagreement_mm"] < 5.0 and rep["disagreement_deg"] < 0.5
    # end to end: board corners imaged through FK · mount · camera land where the truth puts them
    pp = rep["pointing_px"]
    assert pp["points"] > 100
    assert pp["calibrated_rms"] < 0.6 and pp["calibrated_max"] < 2.0
    assert pp["uncalibrated_rms"] > 10 * pp["calibrated_rms"]


def test_cli_on_the_committed_recording(tmp_path, capsys):
    cam = tmp_path / "cam.toml"
    from plantnbv.edge.cli import main as edge_main

    assert edge_main(["calibrate-intrinsics", str(REC), "-o", str(cam), "--json"]) == 0
    capsys.readouterr()
    out = tmp_path / "arm.toml"
    rc = arm_main(["calibrate-hand-eye", str(REC), "--camera", str(cam), "--json", "-o", str(out)])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["views"] == rep["views_total"] >= 15
    _check_report(rep)
    # the written mount is an arm bridge config: the model loads it, FK uses it
    from plantnbv.arm_bridge.config import load_bridge_config

    cfg = load_bridge_config(str(out))
    assert np.allclose(cfg.model.T_flange_camera, rep["T_flange_camera"], atol=1e-9)
    # human-readable output names every method and the disagreement
    assert arm_main(["calibrate-hand-eye", str(REC), "--camera", str(cam)]) == 0
    text = capsys.readouterr().out
    assert all(m in text for m in METHODS) and "disagree" in text


def test_fresh_session_without_a_camera_file(tmp_path, capsys):
    pytest.importorskip("open3d")
    from plantnbv.system.calib_session import SessionSpec, record_session

    path = tmp_path / "s.mcap"
    record_session(path, SessionSpec(n_views=12, seed=3))
    rc = arm_main(
        ["calibrate-hand-eye", str(path), "--json", "--methods", "tsai,park,horaud,daniilidis"]
    )
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert "calibrated from the session" in rep["intrinsics"]
    assert set(rep["methods"]) == {"tsai", "park", "horaud", "daniilidis"}
    _check_report(rep)


def test_cli_missing_session_is_one_line_error(tmp_path, capsys):
    assert arm_main(["calibrate-hand-eye", str(tmp_path / "none.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
