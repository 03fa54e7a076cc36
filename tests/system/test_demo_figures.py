"""The demo's figures draw the published Segmentation and goal (no planner in this test)."""

from __future__ import annotations

import numpy as np

from plantnbv.common.geometry import look_at, rotate_pose_about
from plantnbv.common.messages import Frame, NBVGoal, Region, Segmentation
from plantnbv.system.demo_figures import next_view_arc, save_views, scene_views

K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])


def frame(seq: int, T: np.ndarray) -> Frame:
    depth = np.full((48, 64), 0.2, np.float32)
    flags = np.ones((48, 64), np.uint8)
    flags[:, 30] |= 2
    return Frame(
        seq=seq, stamp_ns=seq, camera_id="t", width=64, height=48, K=K, distortion=np.zeros(5),
        depth_m=depth, amplitude=np.full((48, 64), 100.0, np.float32), flags=flags,
        T_world_camera=T, arm_settled=True,
    )  # fmt: skip


def seg(frame_seq: int, T: np.ndarray, n_labels: int) -> Segmentation:
    labels = np.zeros((48, 64), np.int32)
    for i in range(n_labels):
        labels[:, 10 + 20 * i : 25 + 20 * i] = i + 1
    region = Region(
        kind="ambiguity", n_points=40, median_point_m=T[:3, 3] + 0.2 * T[:3, 2],
        leaf_ids=[1], normal=np.array([0.0, 0.0, 1.0]),
    )  # fmt: skip
    return Segmentation(
        seq=frame_seq, stamp_ns=1, frame_seq=frame_seq, labels=labels, leaves=[],
        regions=[region], T_world_camera=T, plan_time_s=0.01, reason="test",
    )  # fmt: skip


def test_next_view_arc_runs_from_the_camera_to_the_goal():
    T = look_at(np.array([0.0, -0.2, 0.3]), np.array([0.0, 0.0, 0.1]))
    pivot, axis, angle = np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 1.0]), 0.8
    goal = NBVGoal(
        seq=1, stamp_ns=1, frame_seq=0, planner_id="p", reason="r", target_leaf=-1,
        T_world_camera_goal=rotate_pose_about(T, axis, angle, pivot), axis=axis,
        angle_rad=angle, pivot_m=pivot,
    )  # fmt: skip
    arc = next_view_arc(goal, T)
    assert np.allclose(arc[0], T[:3, 3]) and np.allclose(arc[-1], goal.T_world_camera_goal[:3, 3])
    # every sample stays on the circle about the axis through the pivot
    r = np.linalg.norm((arc - pivot)[:, :2], axis=1)
    assert np.allclose(r, r[0]) and np.allclose(arc[:, 2], arc[0, 2])


def test_the_after_row_is_the_requested_view_and_the_figure_is_written(tmp_path):
    T = look_at(np.array([0.0, -0.2, 0.3]), np.array([0.0, 0.0, 0.1]))
    planned = [(seg(k, T, 1 + (k > 0)), frame(k, T)) for k in range(4)]
    views = scene_views(planned, goals=[], after_view=1)
    assert [v.title for v in views] == ["start view", "view 1"]
    assert scene_views(planned, goals=[])[-1].title == "view 3"  # default: the last one
    out = save_views(tmp_path / "fig.png", views, "test")
    assert out.stat().st_size > 10_000
