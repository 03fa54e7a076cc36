"""The core planner: bad inputs give a null goal with a reason; the stop rule."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner, StopCode
from plantnbv.planner.errors import PlannerInputError


def _params(**nbv):
    """Parameters of the unscored rule (these tests pin its behaviour; ``ours`` is tested in
    test_planner_scoring.py)."""
    nbv.setdefault("strategy", "rule")
    return PlannerParams().with_overrides({f"nbv.{k}": v for k, v in nbv.items()})


def test_bad_inputs_give_a_null_goal_with_the_reason():
    f = syn.occlusion_scene()
    p = Planner()
    T = np.eye(4)
    nan = np.full_like(f.depth_m, np.nan)
    r = p.plan(nan, f.flags, f.K, T)
    assert r.reason == "no valid pixels" and r.stop_code is StopCode.NO_VALID_PIXELS
    assert p.plan(f.depth_m, np.zeros_like(f.flags), f.K, T).reason == "no valid pixels"
    allj = np.full_like(f.flags, 3)
    r = p.plan(f.depth_m, allj, f.K, T)
    assert r.reason == "every pixel a jump edge" and r.stop_code is StopCode.ALL_JUMP_EDGES
    boxed = np.full_like(f.flags, 5)  # all out of box
    r = p.plan(f.depth_m, boxed, f.K, T)
    assert r.goal is None and r.reason == "no planes" and r.stop_code is StopCode.NO_PLANES
    # A single leaf filling the view: one plane everywhere, no jump edges.
    flat = np.full_like(f.depth_m, 0.18)
    r = p.plan(flat, np.ones_like(f.flags), f.K, T)
    assert r.goal is None and len(r.leaves) == 1 and "no candidate region" in r.reason
    assert r.stop_code is StopCode.SINGLE_LEAF
    with pytest.raises(PlannerInputError):
        p.plan(f.depth_m, f.flags, f.K, np.full((4, 4), np.nan))


def test_one_leaf_in_view_of_a_plant_of_several_is_not_the_single_leaf_stop():
    # The fused model already holds two leaves: a view that shows only one of them (a merged
    # pair, or one leaf close up) is not "a single leaf filling the view"; ``ours`` looks on.
    f = syn.occlusion_scene()
    p = Planner()
    assert p.plan(f.depth_m, f.flags, f.K, np.eye(4)).goal is not None
    assert p.fused.leaf_count >= 2
    flat = np.full_like(f.depth_m, 0.18)
    r = p.plan(flat, np.ones_like(f.flags), f.K, np.eye(4))
    assert len(r.leaves) == 1 and r.stop_code is not StopCode.SINGLE_LEAF
    assert r.goal is not None and r.strategy == "ours_coverage", r.reason


def test_a_later_view_without_planes_gets_a_coverage_view_from_the_plant_seen_so_far():
    # The plant's leaves seen edge-on from its side, say: no plane in this frame, but the
    # plant is in the volume, so ``ours`` looks on with a coverage view and says why.
    f = syn.occlusion_scene()
    boxed = np.full_like(f.flags, 5)  # every pixel measured but out of the box: no planes
    fresh = Planner()
    r = fresh.plan(f.depth_m, boxed, f.K, np.eye(4))
    assert r.goal is None and r.stop_code is StopCode.NO_PLANES  # nothing seen before: stop
    p = Planner()
    assert p.plan(f.depth_m, f.flags, f.K, np.eye(4)).goal is not None
    used, frames = p.views_used, p.volume.frames
    r = p.plan(f.depth_m, boxed, f.K, np.eye(4))
    assert r.goal is not None and r.strategy == "ours_coverage", r.reason
    assert r.stop_code is StopCode.NONE and not r.done
    assert "no planes here" in r.reason and "this view: no planes" in r.notes
    assert p.views_used == used + 1 and p.volume.frames == frames + 1  # integrated, charged
    assert r.timings_s["nbv"] > 0.0 and r.timings_s["volume"] > 0.0
    # The paper's rules keep their stop; so does a spent view budget.
    paper = Planner(_params(strategy="paper45"))
    assert paper.plan(f.depth_m, f.flags, f.K, np.eye(4)).goal is not None
    r = paper.plan(f.depth_m, boxed, f.K, np.eye(4))
    assert r.goal is None and r.stop_code is StopCode.NO_PLANES
    spent = Planner(PlannerParams().with_overrides({"nbv.max_views": 1}))
    assert spent.plan(f.depth_m, f.flags, f.K, np.eye(4)).goal is not None
    r = spent.plan(f.depth_m, boxed, f.K, np.eye(4))
    assert r.goal is None and r.stop_code is StopCode.NO_PLANES


def test_goal_and_view_budget():
    f = syn.occlusion_scene()
    p = Planner(_params(max_views=1))
    r1 = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert r1.goal is not None and p.views_used == 1 and r1.stop_code is StopCode.NONE
    # every stage has its wall and its CPU time
    assert set(r1.cpu_timings_s) == set(r1.timings_s) == {
        "segmentation", "regions", "fusion", "volume", "nbv"
    }  # fmt: skip
    assert all(0.0 <= v < 60.0 for v in r1.cpu_timings_s.values())
    r2 = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert r2.goal is None and r2.done and "view budget spent" in r2.reason
    assert r2.stop_code is StopCode.VIEW_BUDGET


def test_a_pivot_is_served_at_most_max_serves_times():
    f = syn.occlusion_scene()
    p = Planner(_params(max_serves_per_pivot=2, max_views=10))
    reasons = [p.plan(f.depth_m, f.flags, f.K, np.eye(4), fuse=False).reason for _ in range(3)]
    assert reasons[0].startswith("occlusion") and reasons[1].startswith("occlusion")
    assert reasons[2] == "all regions served"


def test_target_seen_enough_is_decided_on_the_fused_model():
    # The same view again adds no surface to the occluded leaf: it is seen enough.
    f = syn.occlusion_scene()
    p = Planner(_params(max_views=10))
    first = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    target = p.target_track(first)
    assert first.goal is not None and p.fused.tracks[target].targeted == 1
    again = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert p.fused.seen_enough(target)
    assert again.goal is None and again.reason == "target leaf seen enough" and again.done


def test_unreachable_everything_gives_the_reason():
    f = syn.occlusion_scene()
    p = Planner(reachable=lambda T, pivot: False)
    r = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert r.goal is None and r.reason.startswith("unreachable") and r.notes
    assert p.views_used == 0


def test_angle_option_and_world_frame():
    f = syn.occlusion_scene()
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.1, 0.4]
    r = Planner(_params(angle_deg=10.0)).plan(f.depth_m, f.flags, f.K, T)
    assert np.isclose(abs(np.degrees(r.goal.angle_rad)), 10.0)
    assert np.allclose(r.goal.pivot_world_m, r.goal.region.median_point_m + T[:3, 3])
    assert np.allclose(r.leaves_world[0].centroid_m, r.leaves[0].centroid_m + T[:3, 3])
