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
#: Lens model (K + distortion) up to a camera rotation: image displacement mean / max [px].
LENS_MEAN_TOL_PX = 0.5
LENS_MAX_TOL_PX = 2.5


#: A camera unit that differs from the CamCube 3.0 data sheet the frames carry: the calibration
#: must find this one, not return the prior.
UNIT = {"fx": 266.0, "fy": 267.1, "cx": 103.2, "cy": 101.9,
        "distortion": (-0.45, 0.48, 0.0015, -0.002, 0.0)}  # fmt: skip


@pytest.fixture(scope="module")
def small_session(tmp_path_factory):
    """A fresh 12-view session (seconds to render) of the camera unit :data:`UNIT`, seed 3."""
    from plantnbv.system.calib_session import SessionSpec, record_session

    path = tmp_path_factory.mktemp("calib") / "session.mcap"
    summary = record_session(path, SessionSpec(n_views=12, seed=3, camera_overrides=UNIT))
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
    assert K_true[0, 0] == UNIT["fx"] and K_true[1, 2] == UNIT["cy"]
    # the frames carry the data sheet's K, 7 px and 3 % away from this unit's
    frame_K = cal.read_session(path).frames[0].K
    assert abs(frame_K[0, 0] / K_true[0, 0] - 1) > 0.02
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
    d_sheet = cal.distortion_displacement_px(
        frame_K, CameraModel.camcube3().distortion_coeffs, K_true, summary["truth"]["distortion"],
        (200, 200),
    )  # fmt: skip
    assert d_cal.mean() < 0.2 * d_sheet.mean()
    assert rep["truth_errors"]["model_displacement_rotation_free_mean_px"] < LENS_MEAN_TOL_PX
    assert rep["truth_errors"]["model_displacement_rotation_free_max_px"] < LENS_MAX_TOL_PX


def test_committed_calibration_recording_within_tolerance():
    from pathlib import Path

    from mcap.reader import make_reader

    rec = Path(__file__).resolve().parents[2] / "recordings" / "calibration.mcap"
    assert rec.stat().st_size <= 5 * 1024 * 1024
    with rec.open("rb") as f:  # the mcap library's own reader, CRCs checked
        assert make_reader(f, validate_crcs=True).get_summary() is not None
    session = cal.read_session(rec)
    assert 15 <= len(session.frames) <= 30
    assert session.board is not None
    truth = cal.sim_truth(session)
    dets = cal.detect_frames(session.frames, session.board, 2)
    res = cal.calibrate_intrinsics(dets, (200, 200))
    e = cal.intrinsics_errors(res, truth["K"], truth["distortion"])
    assert abs(e["fx_rel"]) < FOCAL_REL_TOL and abs(e["fy_rel"]) < FOCAL_REL_TOL
    assert abs(e["cx_px"]) < PRINCIPAL_TOL_PX and abs(e["cy_px"]) < PRINCIPAL_TOL_PX
    assert e["model_displacement_rotation_free_mean_px"] < LENS_MEAN_TOL_PX
    assert e["model_displacement_rotation_free_max_px"] < LENS_MAX_TOL_PX


def test_rotation_free_displacement_ignores_a_pure_principal_point_shift():
    cam = CameraModel.camcube3()
    K2 = cam.K.copy()
    K2[0, 2] += 1.5  # ≈ a 0.3° turn of the camera
    raw = cal.distortion_displacement_px(K2, np.zeros(5), cam.K, np.zeros(5), (200, 200))
    free = cal.distortion_displacement_px(
        K2, np.zeros(5), cam.K, np.zeros(5), (200, 200), align_rotation=True
    )
    assert raw.min() == pytest.approx(1.5, abs=1e-6)
    assert free.max() < 0.25 * raw.min()  # a rotation only to first order
    # a focal length error is no rotation: it stays
    K3 = cam.K.copy()
    K3[0, 0] *= 1.02
    free3 = cal.distortion_displacement_px(
        K3, np.zeros(5), cam.K, np.zeros(5), (200, 200), align_rotation=True
    )
    assert free3.max() > 1.0


def test_cli_errors_are_one_line(tmp_path, capsys):
    rc = edge_main(["calibrate-intrinsics", str(tmp_path / "missing.mcap")])
    assert rc == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(InputError):
        cal.read_session(tmp_path / "missing.mcap")


def test_a_session_without_the_board_fails_clearly(capsys):
    from pathlib import Path

    rec = Path(__file__).resolve().parents[2] / "recordings" / "occlusion.mcap"
    rc = edge_main(["calibrate-intrinsics", str(rec), "-o", "/dev/null"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "views with the board found" in err and "Traceback" not in err


def test_missing_opencv_names_the_extra(monkeypatch):
    import sys

    from plantnbv.edge.errors import MissingDependencyError

    monkeypatch.setitem(sys.modules, "cv2", None)  # import cv2 raises ImportError
    with pytest.raises(MissingDependencyError, match=r"plantnbv-edge\[calib\]"):
        cal.BoardSpec().make_board()


def test_session_views_are_reachable_and_inside_the_workspace(small_session):
    from plantnbv.arm_bridge.kinematics import camera_pose_world
    from plantnbv.arm_bridge.model import ArmModelConfig, WamModel
    from plantnbv.arm_bridge.safety import SafetyConfig

    path, summary = small_session
    session = cal.read_session(path)
    wam_true = WamModel(ArmModelConfig(T_flange_camera=summary["truth"]["T_flange_camera"]))
    wam_nominal = WamModel()
    lo, hi = SafetyConfig().workspace_min_m, SafetyConfig().workspace_max_m
    tilts = []
    for f in session.frames:
        st = session.arm_states[f.arm_state_seq]
        assert wam_nominal.within_limits(st.q_rad, tol_rad=1e-3)
        # the recorded pose is the arm bridge's (nominal mount), not the true one
        assert np.allclose(f.T_world_camera, camera_pose_world(wam_nominal, st.q_rad))
        T = camera_pose_world(wam_true, st.q_rad)
        assert np.all(T[:3, 3] > lo) and np.all(T[:3, 3] < hi)
        tilts.append(np.degrees(np.arccos(-T[2, 2])))
    assert max(tilts) - min(tilts) > 15.0  # varied views, not one repeated pose


def test_many_frames_per_stop_count_as_one_view(small_session, tmp_path):
    """A real camera sends tens of settled frames per stop: one per view is kept (the last)."""
    import dataclasses

    from plantnbv.common import codec
    from plantnbv.common.record.reader import iter_channel_messages
    from plantnbv.common.record.writer import ChannelDef, SessionWriter

    path, _ = small_session
    out = tmp_path / "dup.mcap"
    w = SessionWriter(out)
    handles: dict = {}
    n_frames = 0
    for ch, msg in iter_channel_messages(path):
        h = handles.get(ch.topic)
        if h is None:
            h = handles[ch.topic] = w.add_channel(
                ChannelDef(ch.topic, ch.message_encoding, "", "", b"", dict(ch.metadata))
            )
        w.write(h, msg.log_time, msg.publish_time, msg.data)
        if ch.topic.endswith("/camera/frame"):  # 3 more frames at the same stop
            f = codec.decode(msg.data)
            for k in range(1, 4):
                g = dataclasses.replace(f, seq=f.seq * 10 + k, stamp_ns=f.stamp_ns + k)
                w.write(h, msg.log_time + k, msg.publish_time + k, codec.encode(g))
            n_frames += 4
    w.close()
    every = cal.read_session(out, one_per_view=False)
    assert len(every.frames) == n_frames
    views = cal.read_session(out)
    assert len(views.frames) == n_frames // 4
    assert all(f.seq % 10 == 3 for f in views.frames)  # the last of each stop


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
