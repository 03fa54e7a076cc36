"""The scorer's, the volume's and the region finder's compiled steps, bit for bit against NumPy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from helpers import nbv_reference as ref
from plantnbv.planner import kernels
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner, _FrameContext
from plantnbv.planner.regions import find_regions
from plantnbv.planner.scoring import choose_scored


@pytest.fixture(scope="module")
def planned():
    """A planner after the start view of a plant scene: (planner, render, flags, result)."""
    from planner_sim import sim_frame

    scene, _, r, fl = sim_frame("plant", 3)
    planner = Planner(PlannerParams())
    box = scene.plants[0].box_world
    res = planner.plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion, box_world_m=box)
    assert res.regions and planner.volume is not None
    return planner, r, fl, res


def test_nearest_distance_is_the_kd_trees_to_the_last_bit():
    rng = np.random.default_rng(5)
    for _ in range(200):
        pts = rng.normal(size=(int(rng.integers(1, 2000)), 3)) * rng.uniform(0.01, 1.0)
        q = rng.normal(size=(16, 3)) * 0.1 + rng.normal(size=3) * 0.3
        d, _ = cKDTree(pts).query(q)
        assert kernels.nearest_distance_m(q, pts) == float(np.min(d))


def test_states_centres_and_frontier_near_agree_with_numpy(planned):
    planner, r, fl, res = planned
    vol = planner.volume
    st = vol.states()
    np.testing.assert_array_equal(st, ref.states(vol))
    np.testing.assert_array_equal(vol.occupied_centers(), ref.occupied_centers(vol))
    frontier, *_ = kernels.frontier_masks(st, np.asarray(vol.shape, np.int64), 2)
    T = r.T_world_camera
    rng = np.random.default_rng(1)
    pivots = [T[:3, :3] @ reg.median_point_m + T[:3, 3] for reg in res.regions]
    pivots += list(rng.uniform(vol.origin_m - 0.05, vol.box_max_m + 0.05, size=(20, 3)))
    n_found = 0
    for pivot in pivots:
        ids, c = kernels.frontier_near(
            frontier, np.asarray(vol.shape, np.int64), vol.origin_m, vol.voxel_m, pivot, 0.06
        )
        want_ids, want_c = ref.frontier_near(vol, frontier, pivot, 0.06)
        np.testing.assert_array_equal(ids, want_ids)
        np.testing.assert_array_equal(c, want_c)
        n_found += len(ids)
    assert n_found > 0


def test_region_medians_and_side_rays_agree_with_numpy(planned):
    planner, r, fl, res = planned
    seg_points = res.points_m
    labels = res.labels
    finite = kernels.finite_points(np.ascontiguousarray(seg_points))
    np.testing.assert_array_equal(finite, np.isfinite(seg_points.sum(axis=-1)))
    w = planner.params.regions.window_px
    regions = find_regions(fl, labels, seg_points, res.leaves, planner.params.regions)
    assert regions
    for reg in regions:
        np.testing.assert_array_equal(
            kernels.column_medians(reg.points_m), np.median(reg.points_m, axis=0)
        )
        rows = np.ascontiguousarray(reg.pixels[:, 0])
        cols = np.ascontiguousarray(reg.pixels[:, 1])
        for leaf in reg.leaf_ids:
            got = kernels.ring_points(labels, seg_points, rows, cols, w, leaf)
            want = ref.ring_points(labels, seg_points, reg.pixels, w, leaf)
            np.testing.assert_array_equal(got, want)
        if len(reg.leaf_ids) == 2:
            a, b = reg.leaf_ids
            mean_a, n_a, mean_b, n_b = kernels.ring_unit_means(
                labels, seg_points, rows, cols, w, a, b
            )
            want_a = ref.ring_points(labels, seg_points, reg.pixels, w, a)
            want_b = ref.ring_points(labels, seg_points, reg.pixels, w, b)
            assert (n_a, n_b) == (len(want_a), len(want_b))
            if n_a and n_b:
                np.testing.assert_array_equal(mean_a, ref.unit_mean(want_a))
                np.testing.assert_array_equal(mean_b, ref.unit_mean(want_b))
    even = np.random.default_rng(2).normal(size=(10, 3))
    np.testing.assert_array_equal(kernels.column_medians(even), np.median(even, axis=0))


def test_choose_scored_ranks_as_scoring_every_candidate(planned):
    """The goal and the candidates seen before it, against making and scoring every candidate."""
    planner, r, fl, res = planned
    T = r.T_world_camera
    ctx = _FrameContext(np.asarray(r.K, float), r.distortion, r.depth_m.shape, res.points_m, fl)
    p = planner.params.nbv
    leaves = {lf.id: lf for lf in res.leaves}
    for served in ((), (0,)):
        scorer = planner._scorer(T, ctx)
        want = ref.ranked_candidates(res.regions, T, scorer, p, leaves, served)

        for n_refused in (0, 3):
            seen: list[np.ndarray] = []

            def reachable(T_goal, pivot, seen=seen, n_refused=n_refused):
                seen.append(T_goal)
                return len(seen) > n_refused

            got, _, n = choose_scored(
                res.regions, T, scorer, p, reachable, leaves_by_id=leaves, served_before=served
            )
            assert n == len(want)
            clear = [c for c in want if scorer.clearance_m(T, c) >= p.clearance_m]
            assert got is not None
            for T_seen, c in zip(seen, clear, strict=False):
                np.testing.assert_array_equal(T_seen, c.T_world_camera)
            want_goal = clear[n_refused]
            np.testing.assert_array_equal(got.T_world_camera, want_goal.T_world_camera)
            assert got.score == want_goal.score and got.axis_rule == want_goal.axis_rule
            assert got.terms["target_m2"] == want_goal.terms["target_m2"]


def test_arc_points_are_the_rotations_about_the_axis_to_the_last_bit():
    from plantnbv.common.geometry import rotation_about_axis
    from plantnbv.planner.scoring import _arc_points

    rng = np.random.default_rng(3)
    for _ in range(50):
        axis = rng.normal(size=3)
        start, pivot = rng.normal(size=3), rng.normal(size=3)
        angles = np.linspace(0.0, 1.0, 9)[1:-1] * rng.uniform(-1.6, 1.6)
        want = np.array([rotation_about_axis(axis, t) @ (start - pivot) + pivot for t in angles])
        np.testing.assert_array_equal(_arc_points(axis, angles, start, pivot), want)
