"""The scored next best view ``ours``: prediction, sign by prediction, clearance, reachability."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.common.geometry import rotate_pose_about, transform_points
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.planner.errors import PlannerConfigError
from plantnbv.planner.nbv import choose_axis
from plantnbv.planner.regions import JumpRegion
from plantnbv.planner.scoring import ViewScorer, candidate_axes, choose_scored, region_candidates

K = syn.CAMCUBE_K
FRONT = syn.SynthLeaf((-0.015, 0.0, 0.17), (0.0, 0.0, -1.0), (0.025, 0.025))
BACK = syn.SynthLeaf((0.02, 0.0, 0.21), (0.0, 0.0, -1.0), (0.03, 0.03))


def _params(**nbv):
    nbv.setdefault("strategy", "ours")
    return PlannerParams().with_overrides({f"nbv.{k}": v for k, v in nbv.items()})


def _render_from(T_world_camera: np.ndarray, leaves=(FRONT, BACK)) -> syn.SynthFrame:
    """Render the world-frame scene (leaves given in the frame of the identity camera)."""
    Tinv = np.linalg.inv(T_world_camera)
    moved = []
    for lf in leaves:
        c = transform_points(Tinv, np.array([lf.centre_m]))[0]
        n = Tinv[:3, :3] @ np.asarray(lf.normal)
        moved.append(syn.SynthLeaf(tuple(c), tuple(n), lf.radii_m, lf.angle_rad))
    return syn.render(moved, noise_m=0.0)


def _plan(params=None, reachable=None):
    f = _render_from(np.eye(4))
    p = Planner(params or _params(), reachable=reachable)
    return p, f, p.plan(f.depth_m, f.flags, f.K, np.eye(4))


def test_looking_into_unknown_space_scores_higher_than_looking_at_known_space():
    p, f, res = _plan()
    assert res.goal is not None and res.strategy == "ours"
    region = res.goal.region
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    scorer = ViewScorer(p.volume, K, None, 200, 200, p.params.nbv, pts)
    mask = scorer.region_mask(region, np.eye(4), {lf.id: lf for lf in res.leaves})
    here = scorer.predict(np.eye(4), mask)
    assert scorer.score(here) < 1e-6  # the current view shows nothing new
    moved = scorer.predict(res.goal.T_world_camera, mask)
    assert scorer.score(moved) > 1e-4 and moved["target_m2"] > 0
    assert np.isclose(res.score, scorer.score(moved), rtol=0.05)
    assert {"target_m2", "frontier_m2", "unknown_m3", "clearance_m"} <= set(res.score_terms)
    assert res.reason.startswith("occlusion: ours, score")


def test_the_sign_is_chosen_by_prediction_towards_the_hidden_leaf():
    """Ground truth by rendering: the side that shows more of the occluded leaf is the one that
    moves the camera towards the occluded leaf's visible part (+x here)."""
    p, f, res = _plan(_params(score_ring_axes=0))
    g = res.goal
    pivot = g.pivot_world_m
    T_goal = g.T_world_camera
    T_other = rotate_pose_about(np.eye(4), g.axis_world, -g.angle_rad, pivot)
    if g.distance_shift_m:
        T_other = T_other.copy()
        T_other[:3, 3] += (
            g.distance_shift_m * (pivot - T_other[:3, 3]) / np.linalg.norm(pivot - T_other[:3, 3])
        )
    back_goal = int((_render_from(T_goal).gt_leaf_id == 2).sum())
    back_other = int((_render_from(T_other).gt_leaf_id == 2).sum())
    back_start = int((f.gt_leaf_id == 2).sum())
    assert back_goal > back_start and back_goal > back_other
    assert T_goal[0, 3] > 0  # the camera went towards +x
    # And the prediction ranks them the same way.
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    scorer = ViewScorer(p.volume, K, None, 200, 200, p.params.nbv, pts)
    mask = scorer.region_mask(g.region, np.eye(4), {lf.id: lf for lf in res.leaves})
    assert scorer.score(scorer.predict(T_goal, mask)) > scorer.score(scorer.predict(T_other, mask))


def test_candidates_cover_both_signs_axes_angles_and_distances():
    _, _, res = _plan()
    region = res.goal.region
    axes = candidate_axes(region, 6)
    rules = [r for _, r in axes]
    assert rules[0] == "paper" and "ring" in rules
    cands = region_candidates(region, np.eye(4), _params().nbv)
    angles = {round(np.degrees(c.angle_rad)) for c in cands}
    assert {-45, -10, 10, 45} <= angles
    dist = np.linalg.norm(region.median_point_m)
    d_goal = {
        round(float(np.linalg.norm(c.T_world_camera[:3, 3] - c.pivot_world_m)), 3) for c in cands
    }
    assert round(dist, 3) in d_goal
    for c in cands:  # the pivot keeps its pixel in every candidate
        pc = transform_points(np.linalg.inv(c.T_world_camera), c.pivot_world_m[None])[0]
        assert np.allclose(pc / pc[2], region.median_point_m / region.median_point_m[2])


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_view_sphere_candidates_look_at_the_plants_middle_from_every_sphere_direction(tilt_deg):
    from plantnbv.planner.scoring import (
        COVERAGE,
        SPHERE_RULE,
        coverage_region,
        sphere_directions_world,
    )

    params = _params(coverage_family="sphere").nbv
    middle_w = np.array([0.02, -0.01, 0.0])
    # A camera 0.3 m above the middle, tilted about world x (its optical axis points down).
    T = rotate_pose_about(
        np.array([[1, 0, 0, 0.02], [0, -1, 0, -0.01], [0, 0, -1, 0.3], [0, 0, 0, 1.0]]),
        np.array([1.0, 0.0, 0.0]), np.radians(tilt_deg), middle_w,
    )  # fmt: skip
    pts_c = transform_points(
        np.linalg.inv(T), middle_w[None] + 1e-3 * np.random.default_rng(0).normal(size=(50, 3))
    )
    region = coverage_region(pts_c)
    assert region.kind == COVERAGE
    pivot_w = T[:3, :3] @ region.median_point_m + T[:3, 3]
    cands = region_candidates(region, T, params)
    assert cands and all(c.axis_rule == SPHERE_RULE for c in cands)
    dirs = sphere_directions_world(params)
    assert len(dirs) == 1 + 4 * params.sphere_azimuths and np.allclose(
        np.linalg.norm(dirs, axis=1), 1
    )
    d_now = (T[:3, 3] - pivot_w) / np.linalg.norm(T[:3, 3] - pivot_w)
    want = [u for u in dirs if np.degrees(np.arccos(np.clip(u @ d_now, -1, 1))) >= 5.0]
    dist = float(np.linalg.norm(region.median_point_m))
    got = {}
    for c in cands:
        off = c.T_world_camera[:3, 3] - c.pivot_world_m
        got.setdefault(round(float(np.linalg.norm(off)), 4), []).append(off / np.linalg.norm(off))
        # the pivot keeps its pixel: the camera still looks at the plant's middle
        pc = transform_points(np.linalg.inv(c.T_world_camera), c.pivot_world_m[None])[0]
        assert np.allclose(pc / pc[2], region.median_point_m / region.median_point_m[2])
        assert np.allclose(c.pivot_world_m, pivot_w)
    # every direction of the sphere but the current one, at the current and the working distance
    wd = min(max(dist, params.working_distance_m[0]), params.working_distance_m[1])
    assert sorted(got) == sorted({round(dist, 4), round(wd, 4)})
    for offs in got.values():
        assert len(offs) == len(want)
        for u in want:
            assert min(np.linalg.norm(o - u) for o in offs) < 1e-9
    assert tilt_deg == 0.0 or max(abs(c.angle_rad) for c in cands) > np.radians(90.0)


def test_the_view_sphere_is_validated():
    with pytest.raises(PlannerConfigError, match="coverage_family"):
        _params(coverage_family="cube")
    with pytest.raises(PlannerConfigError, match="sphere_tilts_deg"):
        _params(sphere_tilts_deg=(200.0,))
    with pytest.raises(PlannerConfigError, match="sphere_up_world"):
        _params(sphere_up_world=(0.0, 0.0, 0.0))
    with pytest.raises(PlannerConfigError, match="sphere_azimuths"):
        _params(sphere_azimuths=0)
    with pytest.raises(PlannerConfigError, match="framing_percentile"):
        _params(framing_percentile=0.0)


@pytest.mark.parametrize("percentile", [100.0, 90.0, 50.0])
def test_the_framing_distance_fits_the_observed_plant_in_the_narrower_field_of_view(percentile):
    p, f, res = _plan()
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    nbv = _params(framing_percentile=percentile, max_range_m=2.0).nbv
    scorer = ViewScorer(p.volume, K, None, 200, 200, nbv, pts)
    pivot = np.median(scorer.occupied_m, axis=0)
    r = np.linalg.norm(scorer.occupied_m - pivot, axis=1)
    half_fov = np.arctan(min(100.0 / K[0, 0], 100.0 / K[1, 1]))
    want = max(np.percentile(r, percentile) / np.sin(half_fov), nbv.working_distance_m[0])
    assert np.isclose(scorer.framing_distance_m(pivot), want)
    # The default frames every occupied voxel: seen from there, all of them lie inside the cone.
    if percentile == 100.0:
        assert np.all(r <= scorer.framing_distance_m(pivot) * np.sin(half_fov) + 1e-12)
        # Beyond 3/4 of the prediction's range the distance is clamped there.
        lo = nbv.working_distance_m[0]
        assert want > lo
        rng_m = 0.5 * (lo + want) / 0.75  # its clamp lies between the lower bound and want
        far = ViewScorer(p.volume, K, None, 200, 200, _params(max_range_m=rng_m).nbv, pts)
        assert far.framing_distance_m(pivot) == pytest.approx(0.75 * rng_m)


def test_candidates_near_observed_surface_are_refused():
    _, f, res = _plan()
    g = res.goal
    pts = transform_points(np.eye(4), res.points_m[np.all(np.isfinite(res.points_m), axis=-1)])
    d = np.linalg.norm(pts - g.T_world_camera[:3, 3], axis=1).min()
    assert d >= 0.05 and res.score_terms["clearance_m"] >= 0.05
    # A clearance no candidate can keep: every one is refused, with the reason.
    _, _, none = _plan(_params(clearance_m=0.5))
    assert none.goal is None and none.reason.startswith("unreachable")
    assert any("of observed surface" in n for n in none.notes)


def test_unreachable_candidates_are_skipped_for_the_next_best():
    asked: list[np.ndarray] = []

    def reachable(T, pivot):
        asked.append(T.copy())
        return len(asked) > 1  # the best candidate is refused

    _, _, res = _plan(reachable=reachable)
    assert len(asked) == 2
    assert res.goal is not None and np.allclose(res.goal.T_world_camera, asked[1])
    assert not np.allclose(asked[0], asked[1])
    assert any("unreachable" in n for n in res.notes)
    _, _, free = _plan()
    assert np.allclose(free.goal.T_world_camera, asked[0])  # the refused one was the best
    assert free.score >= res.score


@pytest.mark.parametrize("budget", [1, 5])
def test_the_reachability_queries_stop_at_the_budget(budget):
    asked: list[np.ndarray] = []

    def refuse(T, pivot):
        asked.append(T)
        return False

    _, _, res = _plan(_params(reach_max_queries=budget, coverage_when_refused=False), refuse)
    assert len(asked) == budget
    assert res.goal is None and res.reason.startswith("unreachable")
    assert f"stopped after {budget} reachability queries" in res.notes
    # The budget counts the queries of one plan: the default asks more than 12 before stopping.
    asked.clear()
    _plan(_params(coverage_when_refused=False), refuse)
    assert len(asked) > 12
    with pytest.raises(PlannerConfigError, match="reach_max_queries"):
        _params(reach_max_queries=0)


def test_view_sphere_neighbours_of_a_refused_pose_are_asked_last():
    f = _render_from(np.eye(4))

    def coverage_asks(neighbour_deg, budget):
        """Directions (from the pivot) of the view-sphere candidates asked of an arm that refuses
        every pose, in the order asked, on this plant's second view."""
        asked: list[tuple[np.ndarray, np.ndarray]] = []

        def refuse(T, pivot):
            asked.append((T[:3, 3] - pivot, np.asarray(pivot).copy()))
            return False

        params = _params(
            refused_neighbour_deg=neighbour_deg,
            reach_max_queries=budget,
            coverage_when_refused=False,
        )
        planner = Planner(params, reachable=refuse)
        planner.views_used = 1
        res = planner.plan(f.depth_m, f.flags, f.K, np.eye(4))
        assert res.goal is None
        region_pivots = [r.median_point_m for r in res.regions]  # identity camera: world frame
        return [
            d / np.linalg.norm(d)
            for d, pivot in asked
            if not any(np.allclose(pivot, q) for q in region_pivots)
        ]

    plain, spread = coverage_asks(0.0, 256), coverage_asks(25.0, 256)
    assert len(plain) == len(spread) >= 8  # deferred, not dropped

    def near(a, b):
        return float(a @ b) > np.cos(np.radians(25.0))

    # With the rule: first every direction > 25° from each refused before it, then the deferred
    # ones, each a neighbour of one asked before them.
    k0 = next(i for i, u in enumerate(spread) if any(near(u, v) for v in spread[:i]))
    assert 2 <= k0 < len(spread)
    assert all(any(near(u, v) for v in spread[:k0]) for u in spread[k0:])
    # In score order a neighbour of a refused direction comes sooner.
    assert any(near(plain[i], plain[j]) for i in range(k0) for j in range(i))
    with pytest.raises(PlannerConfigError, match="refused_neighbour_deg"):
        _params(refused_neighbour_deg=-1.0)


def test_paper_rules_are_kept_as_strategies():
    f = syn.occlusion_scene()  # tilted leaves: n × m̂ is defined
    for name, deg in (("paper45", 45.0), ("incr10", 10.0)):
        res = Planner(_params(strategy=name)).plan(f.depth_m, f.flags, f.K, np.eye(4))
        g = res.goal
        assert res.strategy == name and np.isnan(res.score)
        assert np.isclose(np.degrees(g.angle_rad), deg)  # sign + about n × m̂
        assert g.axis_rule == "paper" and g.distance_shift_m == 0.0


def test_a_coverage_view_is_scored_when_no_jump_edge_region_is_left():
    from plantnbv.planner.scoring import COVERAGE, choose_coverage, coverage_region

    f = _render_from(np.eye(4), leaves=(BACK,))
    p = Planner(_params())
    res = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert res.goal is None and res.reason.startswith("no candidate region")
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    scorer = ViewScorer(p.volume, K, None, 200, 200, p.params.nbv, pts)
    scorer.mark_looked(np.eye(4), 3 * p.params.nbv.score_rays)
    region = coverage_region(pts)
    assert region.kind == COVERAGE and np.allclose(region.median_point_m, np.median(pts, axis=0))
    assert not scorer.region_mask(region, np.eye(4)).any()  # no target: frontier only
    best, _notes, n = choose_coverage(np.eye(4), scorer, p.params.nbv, pts)
    assert best is not None and n > 10 and best.region.kind == COVERAGE
    assert best.terms["frontier_m2"] > 0 and best.terms["target_m2"] == 0
    assert best.terms["clearance_m"] >= p.params.nbv.clearance_m
    # It looks into more unknown space than the view it starts from.
    assert best.score > scorer.score(
        scorer.predict(np.eye(4), scorer.region_mask(region, np.eye(4)))
    )
    assert coverage_region(np.zeros((3, 3))) is None


def test_coverage_candidates_compete_with_the_regions_on_one_score():
    from plantnbv.planner.scoring import COVERAGE

    _, _, off = _plan(_params(coverage_candidates=False))  # the regions' candidates only
    assert off.goal is not None and off.strategy == "ours" and off.goal.region.kind != COVERAGE
    # The default: the first move is the regions' alone (the paper's NBV), bit for bit.
    _, _, first = _plan()
    assert first.reason == off.reason
    assert np.array_equal(first.goal.T_world_camera, off.goal.T_world_camera)
    region_pivots = [r.median_point_m for r in off.regions]  # the identity camera: world frame

    def at_a_region(pivot):
        return any(np.allclose(pivot, q) for q in region_pivots)

    # Refuse every region's candidate: the goal is a coverage candidate, charged to the budget,
    # and no region is marked served (its jump edges are still there to look behind).
    on = _params(coverage_candidates_from_move=0)
    p, _, cov = _plan(on, reachable=lambda T, pivot: not at_a_region(pivot))
    assert cov.goal is not None and cov.goal.region.kind == COVERAGE
    assert cov.strategy == "ours_coverage" and cov.reason.startswith("coverage: ours")
    assert "above every region" in cov.reason and cov.score > 0
    assert p.views_used == 1 and p._served == []
    # Refuse every coverage candidate: the regions' best, exactly as without coverage candidates.
    _, _, reg = _plan(on, reachable=lambda T, pivot: at_a_region(pivot))
    assert reg.strategy == "ours" and np.allclose(reg.goal.T_world_camera, off.goal.T_world_camera)
    n_scored = [int(r.reason.rsplit("best of ", 1)[1].split()[0]) for r in (off, reg)]
    assert n_scored[1] > n_scored[0]  # the coverage pseudo-region's candidates were scored too
    # From the second move on (the default) they compete: more candidates are scored.
    f = _render_from(np.eye(4))
    counts = []
    for params in (_params(coverage_candidates_from_move=2), _params()):
        planner = Planner(params)
        planner.views_used = 1  # one goal sent already (this plant's second view)
        second = planner.plan(f.depth_m, f.flags, f.K, np.eye(4))
        counts.append(int(second.reason.rsplit("best of ", 1)[1].split()[0]))
    assert counts[0] == n_scored[0] and counts[1] > counts[0]


def test_a_coverage_view_follows_when_every_regions_candidate_is_refused():
    from plantnbv.planner.core import StopCode
    from plantnbv.planner.scoring import COVERAGE

    _, _, free = _plan()
    region_pivots = [r.median_point_m for r in free.regions]  # the identity camera: world frame

    def refuse_regions(T, pivot):
        return not any(np.allclose(pivot, q) for q in region_pivots)

    # The default: the plant is still there to be seen, so the loop does not stop.
    p, _, res = _plan(reachable=refuse_regions)
    assert res.goal is not None and res.goal.region.kind == COVERAGE
    assert res.strategy == "ours_coverage" and p.views_used == 1
    assert res.reason.startswith("coverage: ours, every region's candidate refused")
    assert any(n.endswith("unreachable") for n in res.notes)  # the refusals are reported
    # Off: the plan stops, as the paper's rules do.
    p2, _, stop = _plan(_params(coverage_when_refused=False), reachable=refuse_regions)
    assert stop.goal is None and stop.stop_code is StopCode.UNREACHABLE and p2.views_used == 0


def test_the_plants_middle_is_taken_over_in_box_points_only():
    from plantnbv.common.messages import PixelFlag
    from plantnbv.planner.core import _FrameContext
    from plantnbv.planner.scoring import coverage_region

    rng = np.random.default_rng(3)
    pts = rng.normal((0.0, 0.0, 0.2), 0.01, (100, 100, 3))
    pts[:, 60:] += (0.0, 0.0, 0.5)  # the table, 0.5 m behind the plant
    flags = np.full((100, 100), int(PixelFlag.VALID), np.uint8)
    flags[:, 60:] |= int(PixelFlag.OUT_OF_BOX)
    flags[:5] |= int(PixelFlag.LOW_AMPLITUDE)
    flags[5:10] |= int(PixelFlag.JUMP_EDGE)
    pts[10:12] = np.nan
    ctx = _FrameContext(K, None, (100, 100), pts, flags)
    got = ctx.plant_points()
    assert got.shape == (60 * 88, 3) and np.all(np.isfinite(got))
    region = coverage_region(got)
    assert region is not None and abs(region.median_point_m[2] - 0.2) < 0.005


def test_the_frontier_prior_is_the_surface_share_near_surface_and_can_be_switched_on():
    p, f, res = _plan()
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    on = ViewScorer(p.volume, K, None, 200, 200, _params(frontier_prior=True).nbv, pts)
    assert 0.0 < on.frontier_prior < 1.0
    off = ViewScorer(p.volume, K, None, 200, 200, p.params.nbv, pts)  # the default: prior 1
    assert off.frontier_prior == 1.0
    mask = on.region_mask(res.goal.region, np.eye(4), {lf.id: lf for lf in res.leaves})
    t = on.predict(res.goal.T_world_camera, mask)
    assert np.isclose(on.score(t), t["target_m2"] + on.frontier_prior * t["frontier_m2"])
    assert on.score(t) <= off.score(off.predict(res.goal.T_world_camera, mask)) + 1e-12


def _ambiguity_region(m, n) -> JumpRegion:
    m, n = np.asarray(m, float), np.asarray(n, float) / np.linalg.norm(n)
    return JumpRegion(
        "ambiguity", 1, np.zeros((30, 2), int), np.tile(m, (30, 1)), m, (1,), n, np.zeros(3)
    )


def _turn_rad(T: np.ndarray) -> float:
    """Rotation angle of a pose's rotation [rad]."""
    return float(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))


def test_an_ambiguity_region_gets_the_papers_move_unless_asked_to_score_it():
    region = _ambiguity_region([0.02, -0.01, 0.2], [0.1, 0.3, -1.0])
    m, n = region.median_point_m, region.normal
    only, step = region_candidates(region, np.eye(4), _params().nbv)
    assert not only.fallback and step.fallback  # the paper's incremental step only if refused
    assert np.allclose(step.axis_world, only.axis_world) and np.isclose(
        step.angle_rad, np.radians(10.0)
    )
    axis = np.cross(n, m / np.linalg.norm(m))
    assert np.allclose(only.axis_world, axis / np.linalg.norm(axis))
    assert np.isclose(only.angle_rad, np.radians(45.0)) and only.distance_shift_m == 0.0
    assert only.axis_rule == "paper"
    # +angle about n × m̂ swings the ray to the pivot towards the frontal view (−n) first.
    mhat = m / np.linalg.norm(m)
    assert np.cross(only.axis_world * np.sign(only.angle_rad), mhat) @ -n > 0
    scored = region_candidates(region, np.eye(4), _params(ambiguity_move="scored").nbv)
    assert len(scored) > 4 and {round(np.degrees(c.angle_rad)) for c in scored} >= {-45, 45}
    # an occlusion region is scored over every candidate whatever ambiguity_move says
    occ = replace(region, kind="occlusion", leaf_ids=(1, 2))
    assert len(region_candidates(occ, np.eye(4), _params().nbv)) == len(scored)
    with pytest.raises(PlannerConfigError, match="nbv.ambiguity_move"):
        _params(ambiguity_move="sideways")


def test_a_face_on_merged_plane_gets_the_paper_rules_own_fallback_axis():
    # n ∥ m̂: n × m̂ is noise, so the paper's rule (paper45, incr10) takes its degenerate-axis
    # fallback; the scored NBV's paper move must use the same axis, not the noisy cross product.
    m = np.array([0.0, 0.0, 0.2])
    far = np.array([1.0, 0.0, 0.0])
    region = replace(_ambiguity_region(m, [0.01, 0.0, -1.0]), far_direction=far)
    params = _params().nbv
    first = region_candidates(region, np.eye(4), params)[0]
    axis, _, rule = choose_axis(region, replace(params, axis_rule="paper", sign_rule="paper"))
    assert rule == "far_side" and first.axis_rule == "far_side"
    assert np.allclose(first.axis_world, axis)


def test_an_ambiguity_pivot_aimed_at_before_gets_every_candidate():
    region = _ambiguity_region([0.02, -0.01, 0.2], [0.1, 0.3, -1.0])
    params = _params().nbv
    assert len(region_candidates(region, np.eye(4), params)) == 2
    again = region_candidates(region, np.eye(4), params, served_before=True)
    assert len(again) > 4 and not any(c.fallback for c in again)
    assert {round(np.degrees(c.angle_rad)) for c in again} >= {-45, -10, 10, 45}


class _AngleScorer:
    """A predictor that values small rotations most (what the volume predicts when the pair's
    parallax is invisible to it), so that only the ranking rule can pick the paper's move."""

    def region_mask(self, region, T_world_camera, leaves_by_id=None):
        return None

    def predict_many(self, poses, masks, cells):
        return [{"s": 1.0 - _turn_rad(T)} for T in poses]

    def score(self, terms):
        return terms["s"]

    def clearance_m(self, T_world_camera, candidate):
        return 1.0


def test_the_papers_move_wins_over_a_better_score_and_its_step_serves_when_refused():
    region = _ambiguity_region([0.02, -0.01, 0.2], [0.1, 0.3, -1.0])
    params = _params().nbv
    best, _, n = choose_scored([region], np.eye(4), _AngleScorer(), params)
    assert n == 2 and np.isclose(best.angle_rad, np.radians(45.0))

    def small_moves_only(T, pivot):
        return _turn_rad(T) < np.radians(20)

    best, notes, _ = choose_scored([region], np.eye(4), _AngleScorer(), params, small_moves_only)
    assert best is not None and np.isclose(best.angle_rad, np.radians(10.0)) and best.fallback
    assert any("+45deg" in note for note in notes)
    # Aimed at before: every candidate, ranked by the score alone.
    best, _, n = choose_scored([region], np.eye(4), _AngleScorer(), params, served_before={0})
    assert n > 2 and np.isclose(abs(best.angle_rad), np.radians(10.0))


@pytest.mark.parametrize("name", ["plant", "occlusion"])
@pytest.mark.parametrize("incidence_deg", [0.0, 70.0])
def test_compiled_view_prediction_agrees_with_the_vectorised_reference(name, incidence_deg):
    """The candidates' predicted terms (rays marched and tallied in one compiled loop) against
    the same rays marched and tallied as whole arrays, footprints ⟂ the ray and on the nearest
    observed surface's plane."""
    from planner_sim import sim_frame

    from helpers import volume_reference as ref

    _, _, r, fl = sim_frame(name, 7)
    planner = Planner(
        PlannerParams().with_overrides({"nbv.surface_incidence_max_deg": incidence_deg})
    )
    res = planner.plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    assert res.regions and planner.volume is not None
    scorer = ViewScorer(
        planner.volume, r.K, r.distortion, *r.depth_m.shape, planner.params.nbv, None
    )
    poses, masks = [], []
    for region in res.regions[:3]:
        mask = scorer.region_mask(region, r.T_world_camera)
        for c in region_candidates(region, r.T_world_camera, planner.params.nbv):
            poses.append(c.T_world_camera)
            masks.append(mask)
    for cells in (8, 16):
        got = scorer.predict_many(poses, masks, cells)
        want = ref.predict_terms(scorer, poses, masks, cells)
        keys = ("target_m2", "frontier_m2", "unknown_m3", "known_rays")
        table = np.array([[g[k] for k in keys] for g in got])
        table[:, 2] /= planner.volume.voxel_m**3
        np.testing.assert_allclose(table, want, rtol=1e-12, atol=1e-15)
        assert table[:, 0].max() > 0 and table[:, 1].max() > 0


def test_near_samples_agrees_with_a_kd_tree():
    """Voxel centres within one voxel side of a sample, against SciPy's KD-tree."""
    from scipy.spatial import cKDTree

    from plantnbv.planner import kernels
    from plantnbv.planner.volume import OccupancyVolume

    vol = OccupancyVolume([0.0, 0.0, 0.0], [0.1, 0.08, 0.06])
    rng = np.random.default_rng(4)
    ids = np.sort(rng.choice(vol.n_voxels, size=vol.n_voxels // 3, replace=False))
    c = vol.centers(ids)
    samples = rng.uniform([0.0, 0.0, 0.0], [0.1, 0.08, 0.06], size=(200, 3))
    got = kernels.near_samples(
        samples, ids, c, vol.origin_m, vol.voxel_m, np.asarray(vol.shape, np.int64), vol.n_voxels
    )
    dd, _ = cKDTree(samples).query(c, distance_upper_bound=vol.voxel_m)
    np.testing.assert_array_equal(got, np.isfinite(dd))
    assert 0 < got.sum() < len(ids)


def test_frontier_voxels_take_the_normal_of_the_nearest_observed_plane():
    from plantnbv.planner import kernels
    from plantnbv.planner.volume import FREE, OCCUPIED, UNKNOWN

    shape = np.array([12, 12, 12], np.int64)
    state = np.full(12**3, UNKNOWN, np.uint8).reshape(12, 12, 12)
    state[:, :, :4] = FREE
    state[2:10, 2:10, 4] = OCCUPIED  # a sheet facing +z
    frontier = np.zeros_like(state, bool)
    frontier[5, 5, 5] = frontier[5, 5, 6] = True  # just above it
    frontier[9, 9, 11] = True  # beyond the radius of every occupied voxel
    out = kernels.frontier_normals(state.ravel(), shape, frontier.ravel(), 2).reshape(12, 12, 12, 3)
    for k in (5, 6):
        assert np.allclose(np.abs(out[5, 5, k]), [0.0, 0.0, 1.0], atol=1e-6)
    assert np.all(out[9, 9, 11] == 0.0)
    assert np.all(out[~frontier] == 0.0)


def test_a_rays_new_area_is_its_footprint_on_the_observed_surfaces_plane():
    """With the incidence on, every ray's area is its footprint divided by |cos θ| (clamped): no
    term shrinks, none grows by more than 1 / cos(max incidence); off, the footprint alone."""
    p, _, res = _plan()
    assert res.goal is not None
    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    assert p.params.nbv.surface_incidence_max_deg == 0.0  # off by default
    cap = 70.0
    on = replace(p.params.nbv, surface_incidence_max_deg=cap)
    sc_on = ViewScorer(p.volume, K, None, 200, 200, on, pts)
    sc_off = ViewScorer(p.volume, K, None, 200, 200, p.params.nbv, pts)
    assert len(sc_off.normals) == 0 and len(sc_on.normals) == len(sc_on.state)
    leaves = {lf.id: lf for lf in res.leaves}
    grew = 0
    for sign in (1.0, -1.0):
        T = rotate_pose_about(
            np.eye(4), np.array([0.0, 1.0, 0.0]), sign * np.radians(45.0), res.goal.pivot_world_m
        )
        t_on = sc_on.predict(T, sc_on.region_mask(res.goal.region, np.eye(4), leaves))
        t_off = sc_off.predict(T, sc_off.region_mask(res.goal.region, np.eye(4), leaves))
        for key in ("target_m2", "frontier_m2"):
            assert t_off[key] - 1e-12 <= t_on[key] <= t_off[key] / np.cos(np.radians(cap)) + 1e-12
            grew += t_on[key] > t_off[key] * 1.01
        assert t_on["known_rays"] == t_off["known_rays"]  # the same rays meet the same voxels
    assert grew > 0  # an oblique view of the leaves' planes counts more surface than footprint


@pytest.mark.parametrize("deg", [-1.0, 90.0, 120.0])
def test_an_incidence_cap_outside_0_to_90_degrees_is_refused(deg):
    with pytest.raises(PlannerConfigError, match="nbv.surface_incidence_max_deg"):
        _params(surface_incidence_max_deg=deg)
