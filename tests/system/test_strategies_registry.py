"""The strategy registry: exactly the named strategies, one mapping to the planner's rules."""

from __future__ import annotations

import numpy as np
import pytest

from plantnbv.planner.config import PlannerParams
from plantnbv.system.errors import LoopConfigError
from plantnbv.system.evaluate import STRATEGIES
from plantnbv.system.strategies import (
    ABLATIONS,
    PLANNER_RULES,
    BestOfN,
    PlannerGoal,
    all_strategies,
    get_strategies,
    perpendicular_fan,
)

NAMED = {"none", "paper45", "incr10", "ours", "random45", "orbit", "best_of_n"}


def test_registry_holds_exactly_the_named_strategies_and_the_sanity_check():
    table = all_strategies()
    assert set(table) == NAMED | {"broken"}
    assert tuple(table) == STRATEGIES  # the evaluation runs them all, in the report's order
    assert all(s.name == n for n, s in table.items())
    with pytest.raises(LoopConfigError, match="unknown strategy 'paper90'"):
        get_strategies(["ours", "paper90"])


def test_planner_driven_strategies_take_their_rules_from_one_mapping():
    table = all_strategies()
    assert set(PLANNER_RULES) == {"ours", "paper45", "incr10"}
    for name in PLANNER_RULES:
        st = table[name]
        assert isinstance(st, PlannerGoal) and st.nbv == PLANNER_RULES[name]
        # the planner accepts the rule (a wrong field or value would raise here)
        st.make_planner(max_views=4)
    assert table["ours"].use_reachability and not table["paper45"].use_reachability
    # the baselines perceive (and pick their pivot) as ours does
    for name in ("random45", "orbit", "best_of_n", "none"):
        assert table[name].nbv == PLANNER_RULES["ours"]
    p45 = table["paper45"].make_planner(max_views=4).params.nbv
    p10 = table["incr10"].make_planner(max_views=4).params.nbv
    assert p45 != p10 and p45 != PlannerParams().nbv


def test_best_of_n_size_and_its_fan_of_axes():
    b = all_strategies(best_of_n=24)["best_of_n"]
    assert isinstance(b, BestOfN) and b.n_samples == 24
    d = np.array([0.3, -0.2, 0.9])
    axes = perpendicular_fan(d, 24, 0.7)
    assert axes.shape == (24, 3)
    assert np.allclose(np.linalg.norm(axes, axis=1), 1.0)
    assert np.allclose(axes @ d, 0.0)
    # evenly spaced: consecutive axes 15° apart, all distinct
    ang = np.degrees(np.arccos(np.clip(np.sum(axes * np.roll(axes, -1, 0), axis=1), -1, 1)))
    assert np.allclose(ang, 15.0)


def test_ablations_of_ours_run_by_name_and_switch_one_term_off_each():
    table = all_strategies(ablations=True)
    assert set(all_strategies()) == NAMED | {"broken"}  # not in the default evaluation
    got = {s.name: s for s in get_strategies([n for n, _, _ in ABLATIONS])}
    assert got["ours_no_target"].nbv["weight_target"] == 0.0
    assert got["ours_no_frontier"].nbv["weight_frontier"] == 0.0
    assert got["ours_prior"].nbv["frontier_prior"] is True
    assert got["ours_scored_ambiguity"].make_planner().params.nbv.ambiguity_move == "scored"
    assert table["ours"].make_planner().params.nbv.ambiguity_move == "paper"
    for name, st in got.items():
        assert isinstance(st, PlannerGoal) and st.use_reachability and name in table
        nbv = st.make_planner().params.nbv  # the planner accepts every override
        assert nbv.strategy == "ours"


def test_no_split_twins_perceive_without_the_split_and_move_as_their_base():
    table = all_strategies(ablations=True)
    for name in NAMED:
        base, twin = table[name], table[f"{name}_no_split"]
        assert type(twin) is type(base) and twin.nbv == base.nbv
        assert twin.use_reachability == base.use_reachability
        assert base.make_planner().params.segmentation.split_on_evidence
        params = twin.make_planner(max_views=3).params
        assert not params.segmentation.split_on_evidence
        assert params.nbv == base.make_planner(max_views=3).params.nbv
    assert "broken_no_split" not in table
    assert table["best_of_n_no_split"].n_samples == table["best_of_n"].n_samples


def test_the_scored_planner_proposes_a_coverage_view_when_no_region_is_left():
    from helpers import planner_synthetic as syn
    from plantnbv.planner.core import Planner

    leaves = [
        syn.SynthLeaf((-0.035, 0.0, 0.21), (0.0, 0.0, -1.0), (0.03, 0.03)),
        syn.SynthLeaf((0.035, 0.0, 0.21), (0.0, 0.0, -1.0), (0.03, 0.03)),
    ]  # two leaves side by side, nothing hidden: no jump-edge region
    f = syn.render(leaves, noise_m=0.0)
    for strategy, expected in (("ours", True), ("paper45", False)):
        params = PlannerParams().with_overrides({"nbv.strategy": strategy})
        planner = Planner(params)
        res = planner.plan(f.depth_m, f.flags, f.K, np.eye(4))
        assert len(res.leaves) == 2 and not res.regions_world
        if expected:  # flagged with its own kind and strategy, and charged to the budget
            assert res.goal.region.kind == "coverage" and res.strategy == "ours_coverage"
            assert res.reason.startswith("coverage: ours") and planner.views_used == 1
            assert res.score > 0 and not res.done
            assert planner.target_track(res) == -1  # it aims at no leaf
        else:  # the paper's rule keeps its stop
            assert res.reason.startswith("no candidate region")
            assert res.goal is None and planner.views_used == 0
