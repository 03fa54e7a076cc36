"""Pose stamping from arm states (interpolation, settledness) and the edge config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import messages
from plantnbv.common.errors import ConfigError
from plantnbv.common.geometry import rotation_about_axis
from plantnbv.common.messages import ArmState
from plantnbv.edge.config import EdgeConfig, build_edge_config, load_file
from plantnbv.edge.pose import FramePoser, PoseTracker, interpolate_pose, rotation_log


def pose(angle_rad: float, t=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_about_axis(np.array(axis), angle_rad)
    T[:3, 3] = t
    return T


def state(seq, stamp_ns, T, status="idle", dq=0.0) -> ArmState:
    return messages.arm_state(
        seq, stamp_ns=stamp_ns, dq_rad_s=np.full(7, dq), T_world_camera=T, status=status
    )


@settings(max_examples=50, deadline=None)
@given(
    angle=st.floats(0.0, 3.1),
    alpha=st.floats(0.0, 1.0),
    axis=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda a: np.linalg.norm(a) > 0.1
    ),
)
def test_interpolation_is_geodesic(angle, alpha, axis):
    T0 = pose(0.3, (0.1, 0.2, 0.3), axis=(1.0, 0.0, 0.0))
    Rrel = rotation_about_axis(np.array(axis), angle)
    T1 = T0.copy()
    T1[:3, :3] = T0[:3, :3] @ Rrel
    T1[:3, 3] = (0.5, -0.2, 0.9)
    Ti = interpolate_pose(T0, T1, alpha)
    w = rotation_log(T0[:3, :3].T @ Ti[:3, :3])
    assert np.linalg.norm(w) == pytest.approx(alpha * angle, abs=1e-6)
    assert np.allclose(Ti[:3, 3], (1 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])
    R = Ti[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0


def test_rotation_log_near_pi():
    R = rotation_about_axis(np.array([0.0, 1.0, 0.0]), math.pi - 1e-8)
    w = rotation_log(R)
    assert np.linalg.norm(w) == pytest.approx(math.pi, abs=1e-6)
    assert abs(abs(w[1]) - np.linalg.norm(w)) < 1e-6


def test_no_state_means_no_pose_and_settled():
    pa = PoseTracker().pose_at(123)
    assert pa.T_world_camera is None and pa.settled and pa.arm_state_seq == -1


def test_pose_is_interpolated_between_states_and_held_past_the_ends():
    tr = PoseTracker(settle_time_s=0.0)
    tr.update(state(1, 1_000_000_000, pose(0.0, (0, 0, 0)), "moving", 0.5))
    tr.update(state(2, 1_100_000_000, pose(0.2, (0.1, 0, 0)), "moving", 0.5))
    mid = tr.pose_at(1_025_000_000)
    assert mid.T_world_camera[0, 3] == pytest.approx(0.025)
    assert np.linalg.norm(rotation_log(mid.T_world_camera[:3, :3])) == pytest.approx(0.05)
    assert mid.arm_state_seq == 1 and not mid.settled
    late = tr.pose_at(1_300_000_000)
    assert np.allclose(late.T_world_camera, pose(0.2, (0.1, 0, 0)))
    assert late.age_s == pytest.approx(0.2)
    early = tr.pose_at(0)
    assert np.allclose(early.T_world_camera, pose(0.0))


def test_settled_needs_stillness_for_the_settle_time():
    tr = PoseTracker(settle_time_s=0.3, settle_dq_rad_s=0.01)
    t = 1_000_000_000
    tr.update(state(1, t, pose(0.0), "moving", 0.3))
    assert not tr.pose_at(t).settled
    tr.update(state(2, t + 100_000_000, pose(0.1), "reached", 0.0))
    assert not tr.pose_at(t + 200_000_000).settled  # 0.2 s after the last motion
    assert tr.pose_at(t + 350_000_000).settled
    # tiny residual joint speed below the tolerance still counts as still
    tr.update(state(3, t + 400_000_000, pose(0.1), "reached", 0.005))
    assert tr.pose_at(t + 400_000_000).settled
    # joint speed above the tolerance with status reached: not settled
    tr.update(state(4, t + 500_000_000, pose(0.1), "reached", 0.05))
    assert not tr.pose_at(t + 600_000_000).settled
    tr.update(state(5, t + 700_000_000, pose(0.1), "fault", 0.0))
    assert not tr.pose_at(t + 2_000_000_000).settled


def test_first_state_at_rest_is_settled_and_out_of_order_dropped():
    tr = PoseTracker(settle_time_s=0.3)
    tr.update(state(1, 5_000, pose(0.0), "idle"))
    assert tr.pose_at(5_000).settled
    tr.update(state(0, 4_000, pose(1.0), "moving", 1.0))
    assert tr.out_of_order == 1 and tr.pose_at(5_000).settled


def test_history_is_bounded():
    tr = PoseTracker(history_s=0.5)
    for i in range(500):
        tr.update(state(i, i * 10_000_000, pose(0.001 * i)))
    assert len(tr._states) <= 52


def test_config_from_file_and_overrides(tmp_path):
    f = tmp_path / "edge.toml"
    f.write_text(
        'camera = "sim"\nscene = "ambiguity"\nrate_hz = 15.0\n[filter]\nthreshold_deg = 12.0\n'
    )
    cfg = build_edge_config(load_file(f), {"neighbourhood": 4}, seed=3, rate_hz=None)
    assert cfg.scene == "ambiguity" and cfg.seed == 3 and cfg.rate_hz == 15.0
    assert cfg.filter.threshold_deg == 12.0 and cfg.filter.neighbourhood == 4
    j = tmp_path / "edge.json"
    j.write_text(
        '{"camera": "replay", "file": "x.mcap", "filter": {"box_min_m": [0,0,0], '
        '"box_max_m": [1,1,1]}}'
    )
    cj = build_edge_config(load_file(j))
    assert cj.camera == "replay" and cj.filter.has_box
    assert cj.to_dict()["filter"]["box_max_m"] == [1.0, 1.0, 1.0]


@pytest.mark.parametrize(
    "data, match",
    [
        ({"camera": "kinect"}, "camera must be one of"),
        ({"camera": "replay"}, "needs a recording"),
        ({"rate_hz": 0}, "rate_hz"),
        ({"colour": "red"}, "unknown keys"),
        ({"filter": {"threshold_deg": 200}}, "threshold_deg"),
        ({"filter": {"tresh": 1}}, "unknown keys"),
        ({"pose_source": "gps"}, "pose_source"),
        ({"default_pose": [[1, 0], [0, 1]]}, "default_pose"),
    ],
)
def test_bad_config_is_a_config_error(data, match):
    with pytest.raises(ConfigError, match=match):
        build_edge_config(data)


def test_bad_config_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_file(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("camera = = sim")
    with pytest.raises(ConfigError, match="not valid"):
        load_file(bad)


def test_default_config_is_valid():
    cfg = EdgeConfig()
    assert cfg.camera == "sim" and cfg.rate_hz == 30.0 and cfg.filter.neighbourhood == 8


def test_a_future_stamped_state_is_refused_and_does_not_freeze_the_pose():
    now = [10_000_000_000]
    tr = PoseTracker(settle_time_s=0.0, max_future_s=0.5, clock_ns=lambda: now[0])
    assert tr.update(state(0, now[0], pose(0.0, t=(0.0, 0.0, 0.0))))
    # one hour ahead: refused, counted, and not the new reference for "out of order"
    assert not tr.update(state(1, now[0] + 3600 * 10**9, pose(0.0, t=(9.0, 9.0, 9.0))))
    assert tr.future == 1
    now[0] += 100_000_000
    assert tr.update(state(2, now[0], pose(0.0, t=(0.1, 0.0, 0.0))))
    pa = tr.pose_at(now[0])
    assert pa.arm_state_seq == 2
    np.testing.assert_allclose(pa.T_world_camera[:3, 3], [0.1, 0.0, 0.0])
    # within the skew allowance a state from the near future is kept
    assert tr.update(state(3, now[0] + 400_000_000, pose(0.0, t=(0.2, 0.0, 0.0))))
    assert tr.received == 3 and tr.out_of_order == 0


def test_frame_poser_rules_without_an_arm_state():
    cam, default = pose(0.1, (0.0, 0.0, 0.2)), pose(0.2, (0.1, 0.0, 0.3))
    auto = FramePoser(PoseTracker(), "auto", default)
    assert auto.for_render() is None  # the simulator renders its start view
    T, settled, seq = auto.for_frame(5, cam, False, pose_from_provider=False)
    np.testing.assert_array_equal(T, cam)  # the camera's own pose, with its settledness
    assert (settled, seq) == (False, -1)
    T, settled, _ = auto.for_frame(5, None, None, pose_from_provider=False)
    np.testing.assert_array_equal(T, default)
    assert settled
    arm = FramePoser(PoseTracker(), "arm", default)
    np.testing.assert_array_equal(arm.for_render(), default)
    np.testing.assert_array_equal(arm.for_frame(5, cam, None, False)[0], default)
    np.testing.assert_array_equal(
        FramePoser(PoseTracker(), "auto").for_frame(5, None, None, False)[0], np.eye(4)
    )


def test_frame_poser_follows_the_arm_unless_told_to_use_the_camera():
    tr = PoseTracker(settle_time_s=0.0)
    T_arm = pose(0.3, (0.2, 0.0, 0.4))
    tr.update(state(7, 1_000, T_arm))
    cam = pose(0.0)
    auto = FramePoser(tr, "auto")
    np.testing.assert_allclose(auto.for_render(now=1_000), T_arm)
    # a rendered frame carries the pose it was rendered from, with the arm state's seq
    T, _settled, seq = auto.for_frame(1_000, T_arm, None, pose_from_provider=True)
    np.testing.assert_allclose(T, T_arm)
    assert seq == 7
    T, _settled, seq = auto.for_frame(1_000, cam, None, pose_from_provider=False)
    np.testing.assert_allclose(T, T_arm)
    assert seq == 7
    camera = FramePoser(tr, "camera")
    assert camera.for_render(now=1_000) is None
    T, _settled, seq = camera.for_frame(1_000, cam, None, pose_from_provider=False)
    np.testing.assert_array_equal(T, cam)
    assert seq == -1
