"""NBV geometry on hand-built cases: the paper's pure rotation about the pivot, and the choices."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers.planner_synthetic import CAMCUBE_K
from plantnbv.common.geometry import invert_pose, look_at, project, transform_points
from plantnbv.planner.config import NBVParams
from plantnbv.planner.nbv import (
    DegenerateAxisError,
    choose_axis,
    order_regions,
    paper_axis,
    paper_nbv,
    plan_region,
    rotate_about_pivot,
)
from plantnbv.planner.regions import JumpRegion

T0 = look_at([0.5, 0.0, 0.5], [0.5, 0.0, 0.32], up_world=(1.0, 0.0, 0.0))


def _region(m, n, far=(0.0, 0.0, 0.0), kind="occlusion", n_points=30):
    m = np.asarray(m, float)
    return JumpRegion(
        kind,
        1,
        np.zeros((n_points, 2), int),
        np.tile(m, (n_points, 1)),
        m,
        (1, 2) if kind == "occlusion" else (1,),
        np.asarray(n, float) / np.linalg.norm(n),
        np.asarray(far, float),
    )


def _check_pure_rotation(T_goal, m_cam, axis_cam, angle):
    """Distance kept, pivot at the same camera coordinates, rotation by angle about axis ⟂ m̂."""
    pivot_w = transform_points(T0, m_cam)
    pivot_goal = transform_points(invert_pose(T_goal), pivot_w)
    assert np.allclose(pivot_goal, m_cam, atol=1e-12)
    assert np.isclose(np.linalg.norm(T_goal[:3, 3] - pivot_w), np.linalg.norm(m_cam))
    uv0 = project(m_cam[None], CAMCUBE_K)
    uv1 = project(pivot_goal[None], CAMCUBE_K)
    assert np.allclose(uv0, uv1, atol=1e-9)
    R_rel = T0[:3, :3].T @ T_goal[:3, :3]
    ang = np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1))
    assert np.isclose(ang, abs(angle), atol=1e-9)
    w, v = np.linalg.eig(R_rel)
    rot_axis = np.real(v[:, np.argmin(np.abs(w - 1))])
    assert abs(abs(rot_axis @ axis_cam) - 1) < 1e-9
    assert abs(axis_cam @ (m_cam / np.linalg.norm(m_cam))) < 1e-9


@pytest.mark.parametrize("angle_deg", [45.0, 10.0])
def test_paper_nbv_is_a_pure_rotation_about_the_pivot(angle_deg):
    m = np.array([0.01, -0.02, 0.18])
    n = np.array([0.3, 0.1, -1.0])
    n /= np.linalg.norm(n)
    T, axis = paper_nbv(T0, m, n, np.radians(angle_deg))
    assert np.allclose(axis, np.cross(n, m) / np.linalg.norm(np.cross(n, m)))
    _check_pure_rotation(T, m, axis, np.radians(angle_deg))


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(*[st.floats(-0.05, 0.05)] * 2, st.floats(0.12, 0.3)),
    st.tuples(*[st.floats(-1, 1)] * 3),
    st.floats(1.0, 90.0),
)
def test_rotation_property(m, n, angle_deg):
    m = np.array(m)
    n = np.array(n)
    if np.linalg.norm(n) < 0.1 or np.linalg.norm(np.cross(n, m)) < 1e-3 * np.linalg.norm(m):
        return
    n /= np.linalg.norm(n)
    axis = paper_axis(m, n)
    T = rotate_about_pivot(T0, m, axis, np.radians(angle_deg))
    _check_pure_rotation(T, m, axis, np.radians(angle_deg))


def test_degenerate_axis_falls_back_towards_the_far_side():
    m = np.array([0.0, 0.0, 0.18])
    n = np.array([0.0, 0.0, -1.0])  # frontal plane: n ∥ m̂
    with pytest.raises(DegenerateAxisError):
        paper_axis(m, n)
    r = _region(m, n, far=(1.0, 0.0, 0.0))
    axis, sign, rule = choose_axis(r, NBVParams())
    assert rule == "far_side" and sign == 1.0
    goal, _ = plan_region(r, T0, NBVParams(keep_working_distance=False))
    assert goal is not None and goal.axis_rule == "far_side"
    c_cam = transform_points(invert_pose(T0), goal.T_world_camera[:3, 3])
    assert c_cam[0] > 0.1  # the camera moved towards +x, the far side
    _check_pure_rotation(goal.T_world_camera, m, axis, np.radians(45))
    # Without a far side: a deterministic swing about an axis ⟂ m̂.
    r2 = _region(m, n)
    axis2, _, rule2 = choose_axis(r2, NBVParams())
    assert rule2 == "camera_x" and abs(axis2 @ m) < 1e-12


def test_reveal_sign_moves_the_camera_towards_the_far_side_and_paper_sign_does_not_care():
    m = np.array([0.0, 0.0, 0.18])
    n = np.array([-0.4, 0.0, -1.0])  # tilted about y: the paper's axis is ±y
    for far_x in (1.0, -1.0):
        r = _region(m, n, far=(far_x, 0.0, 0.0))
        g, _ = plan_region(r, T0, NBVParams(sign_rule="reveal", keep_working_distance=False))
        c = transform_points(invert_pose(T0), g.T_world_camera[:3, 3])
        assert np.sign(c[0]) == np.sign(far_x)
        gp, _ = plan_region(r, T0, NBVParams(sign_rule="paper", keep_working_distance=False))
        assert gp.angle_rad > 0


def test_working_distance_is_kept_in_range_along_the_pivot_ray():
    m = np.array([0.01, 0.0, 0.30])  # 30 cm: too far
    r = _region(m, (0.3, 0.0, -1.0))
    g, _ = plan_region(r, T0, NBVParams())
    pivot_goal = transform_points(invert_pose(g.T_world_camera), g.pivot_world_m)
    assert np.isclose(np.linalg.norm(pivot_goal), 0.20)
    assert np.allclose(pivot_goal / np.linalg.norm(pivot_goal), m / np.linalg.norm(m))
    assert np.isclose(g.distance_shift_m, np.linalg.norm(m) - 0.20)


def test_reaim_option_puts_the_pivot_on_the_optical_axis():
    m = np.array([0.03, -0.02, 0.18])
    r = _region(m, (0.3, 0.0, -1.0))
    g, _ = plan_region(r, T0, NBVParams(reaim=True))
    p = transform_points(invert_pose(g.T_world_camera), g.pivot_world_m)
    assert np.allclose(p[:2], 0.0, atol=1e-12) and np.isclose(p[2], np.linalg.norm(m))


def test_reachability_alternatives_other_sign_then_smaller_angle():
    m = np.array([0.0, 0.0, 0.18])
    r = _region(m, (-0.4, 0.0, -1.0), far=(1.0, 0.0, 0.0))
    calls = []

    pivot_w = transform_points(T0, m)

    def only_small_negative(T, pivot):
        calls.append(T)
        np.testing.assert_allclose(pivot, pivot_w)  # the bridge is told the goal's pivot
        R_rel = T0[:3, :3].T @ T[:3, :3]
        ang = np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1)))
        c = transform_points(invert_pose(T0), T[:3, 3])
        return bool(ang < 15 and c[0] < 0)

    g, notes = plan_region(r, T0, NBVParams(), only_small_negative)
    assert g is not None and np.isclose(abs(np.degrees(g.angle_rad)), 10.0)
    assert len(calls) == 4 and len(notes) == 3

    # An exception from the bridge counts as unreachable; nothing reachable -> None.
    def boom(T, pivot):
        raise RuntimeError("bridge down")

    g2, notes2 = plan_region(r, T0, NBVParams(), boom)
    assert g2 is None and all("bridge down" in n for n in notes2)


def test_clearance_rejects_a_goal_behind_the_plane():
    m = np.array([0.0, 0.0, 0.18])
    n = np.array([0.0, -0.8, -0.6])  # seen 53 deg off its normal
    r = _region(m, n)
    params = NBVParams(
        sign_rule="paper", angle_deg=80.0, fallback_angles_deg=(), min_plane_clearance_m=0.05
    )
    # +80 deg turns the view towards the plane's front (accepted); -80 deg would end behind
    # the plane (53 + 80 > 90 deg): refused before the arm is even asked.
    asked = []
    g, notes = plan_region(r, T0, params, lambda T, pivot: asked.append(T) and False)
    assert g is None
    assert len(asked) == 1
    assert any("in front of the plane" in note for note in notes)
    g_ok, _ = plan_region(r, T0, params)
    n_w = T0[:3, :3] @ r.normal
    d_w = -n_w @ g_ok.pivot_world_m
    assert n_w @ g_ok.T_world_camera[:3, 3] + d_w >= 0.05


def test_region_priority():
    a = _region([0, 0, 0.2], (0, 0, -1), kind="ambiguity", n_points=25)
    b = _region([0.05, 0, 0.2], (0, 0, -1), kind="occlusion", n_points=60)
    assert order_regions([a, b], "n_points")[0] is b
    assert order_regions([a, b], "ambiguity_first")[0] is a
    assert order_regions([b, a], "center")[0] is a
