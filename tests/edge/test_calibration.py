"""Intrinsics calibration: the board scene, ChArUco detection, and recovery of the simulator's K.

The simulated session renders a ChArUco board through the simulator's camera model (the truth);
``plantnbv-edge calibrate-intrinsics`` must find K and the lens model within the tolerances of
docs/calibration.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("cv2")
pytest.importorskip("open3d")

from plantnbv.common.geometry import project  # noqa: E402
from plantnbv.edge import calibration as cal  # noqa: E402
from plantnbv.edge.cli import main as edge_main  # noqa: E402
from plantnbv.edge.errors import InputError  # noqa: E402
from plantnbv.edge.sim import CameraModel, Renderer, load_scene, make_scene  # noqa: E402
from plantnbv.edge.sim.board import (  # noqa: E402
    SURFACE_BOARD_DARK,
    SURFACE_BOARD_LIGHT,
    BoardScene,
)

#: The documented tolerances (docs/calibration.md).
FOCAL_REL_TOL = 0.01
PRINCIPAL_TOL_PX = 2.0
LENS_MODEL_TOL_PX = 1.5


@pytest.fixture(scope="module")
def small_session(tmp_path_factory):
    """A fresh 12-view session (seconds to render), seed 3: not the committed recording."""
    from plantnbv.system.calib_session import SessionSpec, record_session

    path = tmp_path_factory.mktemp("calib") / "session.mcap"
    summary = record_session(path, SessionSpec(n_views=12, seed=3))
    assert summary["views"] == 12
    return path, summary


def test_board_scene_mesh_carries_the_pattern():
    scene = make_scene("board")
    assert isinstance(scene, BoardScene)
    m = scene.build_mesh()
    sid = m["surface_id"]
    light = sid == SURFACE_BOARD_LIGHT
    dark = sid == SURFACE_BOARD_DARK
    assert light.any() and dark.any()
    assert np.all(m["albedo"][light] == scene.light_albedo)
    assert np.all(m["albedo"][dark] == scene.dark_albedo)
    # dark area = half the squares (chessboard) + the black modules of the markers
    tri = m["vertices"][m["triangles"]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    grid = scene.board.albedo_grid(48)
    w, h = scene.board.size_m
    assert area[dark].sum() == pytest.approx((grid < 128).mean() * w * h, rel=1e-6)
    # the board lies face up on the table: every board vertex at the board height
    z = m["vertices"][m["triangles"][light | dark]][..., 2]
    assert np.allclose(z, scene.T_world_board[2, 3])
    # a scene file regenerates the board scene (its generator call)
    again = type(scene).from_dict(scene.to_dict())
    assert isinstance(again, BoardScene) and np.allclose(again.T_world_board, scene.T_world_board)


def test_board_scene_file_round_trip(tmp_path):
    scene = make_scene("board", seed=2, yaw_deg=10.0)
    p = tmp_path / "board.json"
    p.write_text(json.dumps(scene.to_dict()))
    loaded = load_scene(p)
    assert isinstance(loaded, BoardScene)
    assert np.allclose(loaded.board_corners_world(), scene.board_corners_world())
    other = make_scene("board", seed=5)
    assert not np.allclose(other.T_world_board, scene.T_world_board)


@pytest.mark.parametrize("distance_m,tilt_deg", [(0.22, 0.0), (0.3, 35.0), (0.38, 20.0)])
def test_detection_matches_projected_truth(distance_m, tilt_deg):
    from plantnbv.common.geometry import look_at

    scene = make_scene("board")
    cam = CameraModel.camcube3()
    r = Renderer(scene, cam)
    c = np.asarray(scene.plants[0].roi_world)
    t = np.radians(tilt_deg)
    T = look_at(c + distance_m * np.array([-np.sin(t), 0.3 * np.sin(t), np.cos(t)]), c, (1, 0, 0))
    res = r.render(T, seed=11)
    det = cal.detect_board(res.amplitude, scene.board, upsample=2)
    assert det is not None and det.n_corners >= 12
    Pw = scene.board_corners_world()[det.ids]
    uv = project((Pw - T[:3, 3]) @ T[:3, :3], cam.K, cam.distortion_coeffs)
    err = np.linalg.norm(det.image_points - uv, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.3, err
    assert err.max() < 0.8
    assert np.allclose(det.board_points, scene.board.corner_points_board()[det.ids])


def test_no_board_no_detection():
    spec = cal.BoardSpec()
    assert cal.detect_board(np.full((200, 200), 500.0, np.float32), spec) is None
    assert cal.detect_board(np.zeros((200, 200), np.float32), spec) is None
    with pytest.raises(cal.CalibrationError, match="only 0 views"):
        cal.calibrate_intrinsics([None, None], (200, 200))


def test_calibrate_intrinsics_cli_recovers_simulator_truth(small_session, tmp_path, capsys):
    path, summary = small_session
    out = tmp_path / "cam.toml"
    rc = edge_main(["calibrate-intrinsics", str(path), "-o", str(out), "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    K_true = np.asarray(summary["truth"]["K"])
    assert rep["views_used"] >= 11
    assert abs(rep["fx"] / K_true[0, 0] - 1) < FOCAL_REL_TOL
    assert abs(rep["fy"] / K_true[1, 1] - 1) < FOCAL_REL_TOL
    assert abs(rep["cx"] - K_true[0, 2]) < PRINCIPAL_TOL_PX
    assert abs(rep["cy"] - K_true[1, 2]) < PRINCIPAL_TOL_PX
    assert rep["rms_px"] < 0.3
    # the file is the edge's camera format: the simulator reads it back
    cm = CameraModel.from_file(out)
    assert cm.fx == pytest.approx(rep["fx"]) and cm.cy == pytest.approx(rep["cy"])
    assert np.allclose(cm.distortion, rep["distortion"])
    assert cm.modulation_hz == CameraModel.camcube3().modulation_hz  # kept from the base file
    # an uncalibrated (data-sheet) model is measurably further from the truth than the result
    d_cal = cal.distortion_displacement_px(
        cm.K, cm.distortion_coeffs, K_true, summary["truth"]["distortion"], (200, 200)
    )
    d_off = cal.distortion_displacement_px(
        K_true * [[1.02], [1.02], [1]], np.zeros(5), K_true, summary["truth"]["distortion"],
        (200, 200),
    )  # fmt: skip
    assert d_cal.mean() < 0.2 * d_off.mean()


def test_committed_calibration_recording_within_tolerance(capsys):
    from pathlib import Path

    rec = Path(__file__).resolve().parents[2] / "recordings" / "calibration.mcap"
    session = cal.read_session(rec)
    assert 15 <= len(session.frames) <= 30
    assert session.board is not None
    truth = cal.sim_truth(session)
    dets = cal.detect_frames(session.frames, session.board, 2)
    res = cal.calibrate_intrinsics(dets, (200, 200))
    e = cal.intrinsics_errors(res, truth["K"], truth["distortion"])
    assert abs(e["fx_rel"]) < FOCAL_REL_TOL and abs(e["fy_rel"]) < FOCAL_REL_TOL
    assert abs(e["cx_px"]) < PRINCIPAL_TOL_PX and abs(e["cy_px"]) < PRINCIPAL_TOL_PX
    assert e["model_displacement_max_px"] < LENS_MODEL_TOL_PX


def test_cli_errors_are_one_line(tmp_path, capsys):
    rc = edge_main(["calibrate-intrinsics", str(tmp_path / "missing.mcap")])
    assert rc == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(InputError):
        cal.read_session(tmp_path / "missing.mcap")


def test_write_camera_file_json_and_toml(tmp_path):
    res = cal.IntrinsicsResult(
        K=np.array([[250.0, 0, 99.5], [0, 251.0, 100.5], [0, 0, 1]]),
        distortion=np.array([-0.3, 0.1, 0.001, -0.002, 0.0]),
        rms_px=0.1, per_view_rms_px=np.zeros(1), T_camera_board=np.eye(4)[None],
        view_indices=np.zeros(1, int), image_size=(200, 200), n_corners=10,
        std_intrinsics=(0.0, 0.0, 0.0, 0.0),
    )  # fmt: skip
    for name in ("c.toml", "c.json"):
        cal.write_camera_file(tmp_path / name, res, {"name": "x", "min_range_m": 0.2})
        cm = CameraModel.from_file(tmp_path / name)
        assert (cm.name, cm.fx, cm.cx, cm.min_range_m) == ("x", 250.0, 99.5, 0.2)
        assert cm.distortion == (-0.3, 0.1, 0.001, -0.002, 0.0)


def test_board_spec_validation():
    from plantnbv.common.errors import ConfigError

    with pytest.raises(ConfigError, match="marker_m"):
        cal.BoardSpec(square_m=0.02, marker_m=0.03)
    with pytest.raises(ConfigError, match="unknown keys"):
        cal.BoardSpec.from_dict({"squares": 5})
    with pytest.raises(ConfigError, match="not an OpenCV dictionary"):
        cal.BoardSpec(dictionary="DICT_NOPE").make_board()
    assert cal.BoardSpec().n_corners == 16
