"""The in-process closed loop on the simulator: the paper's two situations, scored by ground truth.

Margins were measured on these seeds (docs/evaluation.md has the distributions): on the canonical
occlusion scene the hidden leaf's observed area grows by 59 % (6.7 cm²) with one move of `ours`.
"""

from __future__ import annotations

import numpy as np
import pytest

import plantnbv.system.loop as loop_mod
from plantnbv.system.errors import LoopConfigError
from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
from plantnbv.system.metrics import pair_resolved
from plantnbv.system.scoring import score_run
from plantnbv.system.strategies import all_strategies

STRATEGIES = all_strategies(best_of_n=8)


@pytest.fixture(scope="module")
def occlusion():
    return PlantWorld.make("occlusion", 0)


@pytest.fixture(scope="module")
def ambiguity():
    return PlantWorld.make("ambiguity", 0)


def test_occluded_leaf_area_grows_within_three_views(occlusion):
    run = run_loop(occlusion, STRATEGIES["ours"], LoopConfig(max_views=3), seed=0)
    tgt = run.target_leaf_id
    assert tgt > 0 and run.n_views <= 3
    a0 = run.observed_area_m2(tgt, 0)
    a_end = run.observed_area_m2(tgt)
    assert a0 > 0
    # measured +59 %; the margin leaves room for noise seeds and arm residuals
    assert a_end >= 1.25 * a0, (a0, a_end, [v.reason for v in run.views])
    # the union never shrinks and the camera really moved (FK of the reached configuration)
    areas = [run.observed_area_m2(tgt, k) for k in range(run.n_views)]
    assert all(b >= a for a, b in zip(areas, areas[1:], strict=False))
    moves = [v.move for v in run.views if v.move is not None]
    assert moves and moves[0].joint_travel_rad > 0
    assert not np.allclose(run.views[1].T_world_camera, run.views[0].T_world_camera)


def test_no_move_and_broken_score_below_the_planner(occlusion):
    scores = {
        name: score_run(run_loop(occlusion, STRATEGIES[name], LoopConfig(max_views=3), seed=0))
        for name in ("none", "ours", "broken")
    }
    assert scores["none"]["views"] == 1 and scores["none"]["target_gain_abs_cm2"] == 0.0
    assert scores["broken"]["target_gain_abs_cm2"] < 0.5 * scores["ours"]["target_gain_abs_cm2"]


def test_ambiguity_leaf_count_reaches_true_count(ambiguity):
    run = run_loop(ambiguity, STRATEGIES["ours"], LoopConfig(max_views=4), seed=0)
    pair = run.merged_leaf_ids
    assert len(pair) == 2
    first = run.views[0]
    # One plane fits both leaves at the start view, but the curtain between them is a step far
    # above the noise: split on evidence may separate them there already (docs/planner.md).
    if pair_resolved(first.gt_leaf_id, first.labels, pair):
        assert first.n_fused >= 2
    last = run.views[-1]
    sc = score_run(run)
    assert sc["resolved_3"], [v.reason for v in run.views]
    assert last.n_fused >= 2, [v.reason for v in run.views]


def test_rotate_pose_about_keeps_the_pivot_distance():
    """The strategies' moves use the common rotation helper: a pure rotation about the pivot."""
    from plantnbv.common.geometry import look_at, rotate_pose_about

    rng = np.random.default_rng(3)
    T = look_at([0.3, 0.1, 0.4], [0.55, 0.0, 0.15])
    pivot = np.array([0.55, 0.0, 0.15])
    for _ in range(20):
        axis = rng.normal(size=3)
        T2 = rotate_pose_about(T, axis, rng.uniform(-1, 1), pivot)
        assert np.linalg.norm(T2[:3, 3] - pivot) == pytest.approx(np.linalg.norm(T[:3, 3] - pivot))
        # the pivot keeps its coordinates in the camera frame (a pure rotation about it)
        p_c1 = np.linalg.inv(T) @ np.r_[pivot, 1]
        p_c2 = np.linalg.inv(T2) @ np.r_[pivot, 1]
        assert np.allclose(p_c1, p_c2)


def test_leaves_a_curtain_separates_are_two_fused_leaves():
    # Stacked pair (ambiguity seed 56): at the start view the pair is cut into segments with an
    # occlusion curtain between them; the continuity rule once joined them into one leaf.
    world = PlantWorld.make("ambiguity", 56)
    run = run_loop(world, STRATEGIES["none"], LoopConfig(max_views=1), seed=56)
    first = run.views[0]
    curtains = [r.leaf_ids for r in first.regions if r.kind == "occlusion"]
    assert curtains, [v.reason for v in run.views]
    for a, b in curtains:
        assert first.label_to_track[a] != first.label_to_track[b], (a, b, first.label_to_track)
    assert first.n_fused >= 2


def test_the_loop_hands_its_arc_setting_to_the_arm_bridge(occlusion, monkeypatch):
    """``LoopConfig.arc_step_rad`` reaches every reachability check and move plan (0: no arc)."""
    with pytest.raises(LoopConfigError, match="arc_step_rad"):
        LoopConfig(arc_step_rad=-0.1)
    seen: list[float] = []
    real_check, real_plan = loop_mod.check_reachability, loop_mod.plan_goal

    def check(*a, **k):
        seen.append(k["arc_step_rad"])
        return real_check(*a, **k)

    def plan(*a, **k):
        seen.append(k["arc_step_rad"])
        return real_plan(*a, **k)

    monkeypatch.setattr(loop_mod, "check_reachability", check)
    monkeypatch.setattr(loop_mod, "plan_goal", plan)
    run = run_loop(occlusion, STRATEGIES["ours"], LoopConfig(max_views=2, arc_step_rad=0.0), 0)
    assert len(run.views) == 2 and run.views[0].move is not None  # the move to the 2nd view
    assert len(seen) >= 2 and set(seen) == {0.0}
