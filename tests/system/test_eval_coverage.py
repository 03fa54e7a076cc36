"""Coverage, clearance and feasibility metrics on constructed cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plantnbv.edge.sim import LeafTruth, SimError
from plantnbv.system.errors import LoopError
from plantnbv.system.loop import Attempt, LoopRun, Move, ViewRecord
from plantnbv.system.metrics import coverage_curve, nearest_distance_m
from plantnbv.system.scoring import clearance_scores, coverage_scores


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_coverage_union_is_monotone_and_one_view_is_its_visible_area(seed):
    rng = np.random.default_rng(seed)
    n = {1: int(rng.integers(5, 40)), 2: int(rng.integers(5, 40))}
    area = {1: 0.002, 2: 0.003}  # m² per sample
    true_area = sum(n[i] * area[i] for i in n)
    views = [{i: rng.random(n[i]) < 0.3 for i in n} for _ in range(int(rng.integers(1, 6)))]
    cov = coverage_curve(views, area, true_area)
    assert len(cov) == len(views)
    assert all(b >= a for a, b in zip(cov, cov[1:], strict=False))
    assert 0.0 <= cov[-1] <= 1.0 + 1e-12
    # one view: exactly its own visible area over the truth
    one = sum(views[0][i].sum() * area[i] for i in n) / true_area
    assert cov[0] == pytest.approx(one)
    # the last element is the area of the union, computed independently
    union = {i: np.logical_or.reduce([v[i] for v in views]) for i in n}
    assert cov[-1] == pytest.approx(sum(union[i].sum() * area[i] for i in n) / true_area)
    # seeing everything once covers the whole plant
    assert coverage_curve([{i: np.ones(n[i], bool) for i in n}], area, true_area)[0] == 1.0


def test_coverage_needs_a_positive_true_area():
    with pytest.raises(LoopError, match="true_area_m2"):
        coverage_curve([{1: np.ones(3, bool)}], {1: 1.0}, 0.0)


def test_nearest_distance_on_a_plane_and_a_sphere():
    g = np.linspace(-0.1, 0.1, 201)
    x, y = np.meshgrid(g, g)
    plane = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]  # z = 0, 1 mm grid
    q = np.array([[0.0, 0.0, 0.05], [0.013, -0.02, 0.2], [0.0005, 0.0, 0.0]])
    d = nearest_distance_m(q, plane, chunk=997)  # several chunks
    assert d == pytest.approx([0.05, 0.2, 0.0005], abs=1e-9)
    # a point outside the patch: distance to its nearest corner
    d = nearest_distance_m([[0.2, 0.2, 0.0]], plane)[0]
    assert d == pytest.approx(math.hypot(0.1, 0.1))
    rng = np.random.default_rng(0)
    u = rng.normal(size=(5000, 3))
    sphere = 0.03 * u / np.linalg.norm(u, axis=1, keepdims=True)
    assert nearest_distance_m([[0, 0, 0]], sphere)[0] == pytest.approx(0.03)
    assert np.isinf(nearest_distance_m([[0, 0, 0]], np.zeros((0, 3)))).all()


def _view(k, visible, move=None, attempts=()):
    z = np.zeros((4, 4), int)
    return ViewRecord(
        index=k, T_world_camera=np.eye(4), visible=visible, gt_leaf_id=z, gt_mixed=z.astype(bool),
        labels=z, leaves=[], regions=[], fused=[], n_fused=0, label_to_track={}, goal=None,
        reason="", render_time_s=0.0, filter_time_s=0.0, plan_time_s=0.0, move=move,
        attempts=list(attempts),
    )  # fmt: skip


def _pose_at(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _leaf_run(visible_per_view, moves, attempts):
    """A plant of one square leaf on z = 0 (1 mm grid, 10 × 10 cm) seen in the given views."""
    g = np.linspace(0.0, 0.1, 101)
    x, y = np.meshgrid(g, g)
    samples = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    n = len(samples)
    truth = LeafTruth(np.array([0, 0, 1.0]), 0.0, 0.01, np.array([0.05, 0.05, 0]), 0.0)
    views = [
        _view(k, {1: m(samples)}, moves[k] if k < len(moves) else None, attempts.get(k, ()))
        for k, m in enumerate(visible_per_view)
    ]
    run = LoopRun(
        "plant", 0, 0, "test", views=views, truth={1: truth}, leaf_ids=[1],
        sample_area_m2={1: 0.01 / n}, foliage_m=samples, leaf_samples_m={1: samples},
    )  # fmt: skip
    return run, samples


def test_clearance_and_feasibility_on_a_known_geometry():
    left = lambda s: s[:, 0] <= 0.05  # noqa: E731  (the start view sees the left half)
    right = lambda s: s[:, 0] >= 0.05  # noqa: E731
    # move 1 ends 3 cm above the *right* half's far corner: 3 cm from the true foliage, but
    # sqrt(0.05² + 0.03²) from what was observed (the left half); its path dips to 2 cm above
    # the left half. Move 2 ends 20 cm above the plane.
    goal1 = np.array([0.1, 0.1, 0.03])
    m1 = Move(np.zeros(7), np.zeros(7), _pose_at(goal1), 1.0, 1.0, 0.0,
              np.array([[0.02, 0.05, 0.30], [0.02, 0.05, 0.02], goal1]))  # fmt: skip
    goal2 = np.array([0.05, 0.05, 0.2])
    m2 = Move(np.zeros(7), np.zeros(7), _pose_at(goal2), 1.0, 1.0, 0.0, np.array([goal2]))
    refused = Attempt(np.eye(4), None, False, False, "unreachable")
    ok1, ok2 = (
        Attempt(m1.T_world_camera, None, True, True),
        Attempt(m2.T_world_camera, None, True, True),
    )
    run, _ = _leaf_run([left, right, right], [m1, m2], {0: [refused, ok1], 1: [ok2]})
    c = clearance_scores(run)
    assert (c["goals_proposed"], c["goals_reachable"], c["goals_refused"], c["goals_executed"]) == (
        3, 2, 1, 2
    )  # fmt: skip
    assert c["goal_clear_foliage_min_cm"] == pytest.approx(3.0)
    assert c["goal_clear_foliage_under_5cm"] == 1
    # observed before move 1: the left half (x <= 5 cm) → nearest is (0.05, 0.1, 0)
    assert c["goal_clear_observed_min_cm"] == pytest.approx(100 * math.hypot(0.05, 0.03))
    assert c["goal_clear_observed_under_5cm"] == 0
    assert c["path_clear_observed_min_cm"] == pytest.approx(2.0)
    assert c["path_clear_observed_under_5cm"] == 1
    cov = coverage_scores(run)
    half = 51 * 101 / (101 * 101)
    assert cov["coverage_0"] == pytest.approx(half)
    assert cov["coverage_1"] == pytest.approx(1.0) and cov["coverage_end"] == pytest.approx(1.0)
    assert cov["coverage_added_1"] == pytest.approx(1.0 - half)
    assert cov["coverage_added_m2"] == pytest.approx(0.0)
    assert "coverage_added_m3" not in cov  # no third move was made
    assert cov["coverage_3"] == cov["coverage_end"]  # a run that stopped keeps its union


def test_no_moves_means_no_clearance_and_no_coverage_added():
    run, _ = _leaf_run([lambda s: s[:, 0] < 0.02], [], {})
    c = clearance_scores(run)
    assert c["goals_executed"] == 0 and math.isnan(c["goal_clear_observed_min_cm"])
    cov = coverage_scores(run)
    assert cov["coverage_added_1"] == 0.0 and cov["coverage_added_loop"] == 0.0


def test_strided_visibility_is_a_subset_of_the_full_cast():
    """best_of_n ranks candidates on every k-th surface sample: a subset of the exact masks."""
    from plantnbv.system.loop import PlantWorld

    w = PlantWorld.make("occlusion", 3)
    full = w.visible(w.start_pose)
    part = w.visible(w.start_pose, stride=4)
    assert set(full) == set(part) == set(w.leaf_ids)
    n_full = sum(int(m.sum()) for m in full.values())
    n_part = sum(int(m.sum()) for m in part.values())
    for lid in full:
        assert part[lid].shape == full[lid].shape
        assert not (part[lid] & ~full[lid]).any()
    assert 0 < n_part < n_full
    assert n_part == pytest.approx(n_full / 4, rel=0.1)  # every 4th sample tested
    with pytest.raises(SimError, match="stride"):
        w.visible(w.start_pose, stride=0)
