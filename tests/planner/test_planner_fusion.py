"""The fused model across views: one track per leaf, union of surface, split detection."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import FusionParams, PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.planner.fusion import FusedModel, SegmentObservation


def _plane_points(x0, x1, z=0.3, step=0.001):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(-0.02, 0.02, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def _obs(lid, pts, n=(0.0, 0.0, 1.0)):
    n = np.asarray(n, float)
    c = pts.mean(0)
    return SegmentObservation(lid, n, float(-n @ c), c, pts)


def test_a_leaf_seen_twice_is_one_track_with_the_union_of_its_surface():
    fm = FusedModel(FusionParams(cell_m=0.002))
    a = _plane_points(0.0, 0.04)
    b = _plane_points(0.02, 0.06)  # half overlaps a
    m1 = fm.integrate([_obs(1, a)])
    m2 = fm.integrate([_obs(1, b)])
    assert m1[1] == m2[1] and fm.leaf_count == 1
    t = fm.tracks[m1[1]]
    assert t.area_m2 == pytest.approx(0.06 * 0.04, rel=0.12)  # union, not the sum (0.0032)
    assert t.last_gain == pytest.approx(0.5, abs=0.12)
    assert t.views == [0, 1]


def test_a_different_plane_is_a_new_track():
    fm = FusedModel()
    fm.integrate([_obs(1, _plane_points(0.0, 0.04))])
    m = fm.integrate([_obs(1, _plane_points(0.0, 0.04, z=0.33))])  # 3 cm behind
    assert fm.leaf_count == 2 and m[1] == 2


def test_split_of_a_merged_track_is_detected():
    fm = FusedModel()
    merged = _plane_points(0.0, 0.06)
    (tid,) = fm.integrate([_obs(1, merged)]).values()
    left, right = _plane_points(0.0, 0.028), _plane_points(0.032, 0.06, z=0.304)
    m = fm.integrate([_obs(1, left), _obs(2, right)])
    assert not fm.tracks[tid].alive
    assert fm.leaf_count == 2
    assert fm.splits == [(tid, (m[1], m[2]))]
    assert all(fm.tracks[m[k]].split_from == tid for k in (1, 2))


def test_planner_fuses_a_synthetic_leaf_seen_from_a_moved_camera():
    # The same scene from the camera and from a camera shifted by 1 cm: one track per leaf.
    f = syn.occlusion_scene()
    p = Planner(PlannerParams())
    T1 = np.eye(4)
    r1 = p.plan(f.depth_m, f.flags, f.K, T1, commit=False)
    T2 = np.eye(4)
    T2[0, 3] = 0.01  # same image, pose moved: the leaves move 1 cm in the world
    r2 = p.plan(f.depth_m, f.flags, f.K, T2, commit=False)
    assert p.fused.leaf_count == 2
    assert set(r1.track_ids.values()) == set(r2.track_ids.values())


sim = pytest.importorskip("plantnbv.edge.sim")
filters = pytest.importorskip("plantnbv.edge.filters")


def _frame(rd, plant, T, seed=0):
    r = rd.render(T, seed=seed)
    box = plant.box_world
    # The jump-edge settings these tests were measured with (10 deg, 8 neighbours; see
    # docs/planner.md: the edge's stricter 6 deg / 4-neighbour default loses the ambiguity).
    fp = filters.FilterParams(
        box_min_m=tuple(box[0]), box_max_m=tuple(box[1]), threshold_deg=10.0, neighbourhood=8
    )
    fl = filters.compute_flags(
        r.depth_m, r.amplitude, r.K, r.distortion, r.T_world_camera, fp, saturated=r.saturated
    )
    return r, fl


@pytest.mark.slow
def test_sim_occlusion_two_views_fuse_and_the_hidden_leaf_grows():
    scene = sim.make_scene("occlusion", seed=0)
    rd = sim.Renderer(scene, sim.CameraModel.camcube3())
    plant = scene.plants[0]
    p = Planner()
    r, fl = _frame(rd, plant, plant.start_pose_world_camera)
    res = p.plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    assert res.goal is not None
    target = p.target_track(res)
    area0 = p.fused.tracks[target].area_m2
    r2, fl2 = _frame(rd, plant, res.goal.T_world_camera, seed=1)
    res2 = p.plan(r2.depth_m, fl2, r2.K, r2.T_world_camera, r2.distortion)
    assert p.fused.leaf_count == 2
    assert target in res2.track_ids.values()
    assert p.fused.tracks[target].area_m2 > area0
