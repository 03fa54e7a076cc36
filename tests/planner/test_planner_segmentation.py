"""Planar leaf segmentation: synthetic clouds with known planes, then simulator frames."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import SegmentationParams
from plantnbv.planner.errors import PlannerConfigError, PlannerInputError
from plantnbv.planner.metrics import difference_in_count, match_to_truth, symmetric_best_dice
from plantnbv.planner.segmentation import segment_leaves


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def test_two_planes_with_a_step_are_two_leaves_with_their_planes():
    f = syn.occlusion_scene(noise_m=0.0005, seed=1)
    r = segment_leaves(f.depth_m, f.flags, f.K)
    assert len(r.leaves) == 2
    truth = {1: np.array([0.0, 0.15, -1.0]), 2: np.array([0.2, 0.0, -1.0])}
    match = match_to_truth(r.labels, f.gt_leaf_id)
    for leaf in r.leaves:
        n_true = truth[match[leaf.id]] / np.linalg.norm(truth[match[leaf.id]])
        assert _angle_deg(leaf.normal, n_true) < 1.0
        assert leaf.normal @ leaf.centroid_m < 0  # oriented towards the camera
        assert abs(leaf.normal @ leaf.centroid_m + leaf.offset_m) < 1e-9
        assert leaf.rms_m < 0.001
        assert len(leaf.outline_m) > 50
    assert symmetric_best_dice(r.labels, f.gt_leaf_id) > 0.95
    # Jump-edge pixels are never part of a leaf.
    assert not np.any(r.labels[(f.flags & 2) != 0])


def test_area_of_a_frontal_and_a_tilted_ellipse():
    for tilt in (0.0, 40.0):
        n = syn.tilted(tilt)
        f = syn.render([syn.SynthLeaf((0.0, 0.0, 0.18), n, (0.03, 0.02))], noise_m=0.0)
        r = segment_leaves(f.depth_m, f.flags, f.K)
        assert len(r.leaves) == 1
        true_area = np.pi * 0.03 * 0.02
        # The flagged outline (1–2 px) is missing from the observed area: within 12 % below.
        assert 0.88 * true_area < r.leaves[0].area_m2 <= 1.01 * true_area, tilt


PLANES_ONLY = SegmentationParams(split_on_evidence=False)


def test_plane_test_merges_two_touching_parallel_leaves_but_strict_params_or_evidence_split():
    f = syn.ambiguity_scene()
    merged = segment_leaves(f.depth_m, f.flags, f.K, params=PLANES_ONLY)
    assert len(merged.leaves) == 1  # the paper's rule: prefer merging
    strict = segment_leaves(
        f.depth_m,
        f.flags,
        f.K,
        params=SegmentationParams(merge_dist_m=0.001, split_on_evidence=False),
    )
    assert len(strict.leaves) == 2
    # the curtain between them is a 5 mm step at 0.5 mm noise: two leaves by default
    assert len(segment_leaves(f.depth_m, f.flags, f.K).leaves) == 2


def test_noise_does_not_split_a_single_leaf():
    for seed in range(3):
        f = syn.single_leaf_scene(noise_m=0.0015, seed=seed)
        r = segment_leaves(f.depth_m, f.flags, f.K)
        assert len(r.leaves) == 1, seed


def test_bad_inputs():
    f = syn.single_leaf_scene()
    with pytest.raises(PlannerInputError):
        segment_leaves(f.depth_m[0], f.flags, f.K)
    with pytest.raises(PlannerInputError):
        segment_leaves(f.depth_m, f.flags[:10], f.K)
    with pytest.raises(PlannerInputError):
        segment_leaves(f.depth_m, f.flags.astype(float), f.K)
    with pytest.raises(PlannerInputError):
        segment_leaves(f.depth_m, f.flags, np.eye(2))
    nan = np.full_like(f.depth_m, np.nan)
    assert segment_leaves(nan, f.flags, f.K).leaves == []
    allj = np.full_like(f.flags, 3)
    assert segment_leaves(f.depth_m, allj, f.K).leaves == []
    with pytest.raises(PlannerConfigError):
        SegmentationParams(normal_angle_deg=120)


def _sim_frame(name: str, seed: int):
    from planner_sim import sim_frame

    return sim_frame(name, seed)


# Thresholds measured on seeds 0–4 (docs/planner.md): occlusion SBD 0.976–0.984, single leaf
# 0.992–0.995, normal error ≤ 5°, centroid error ≤ 8.3 mm (the occluded leaf's centroid is
# that of its visible part).
@pytest.mark.parametrize("name,min_sbd", [("occlusion", 0.95), ("single_leaf", 0.97)])
@pytest.mark.parametrize("seed", [0, 3])
def test_sim_segmentation_against_ground_truth(name, min_sbd, seed):
    from plantnbv.planner.core import Planner

    _, rd, r, fl = _sim_frame(name, seed)
    res = Planner().plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
    assert symmetric_best_dice(res.labels, gt) >= min_sbd
    assert abs(difference_in_count(res.labels, gt)) == 0
    truth = rd.leaf_truth()
    match = match_to_truth(res.labels, gt)
    for lw in res.leaves_world:
        t = truth[match[lw.id]]
        assert _angle_deg(lw.normal, t.normal_world) < 7.0
        assert np.linalg.norm(lw.centroid_m - t.centroid_world) < 0.012


def test_sim_ambiguity_is_merged_by_the_plane_test_and_split_by_the_curtain_step():
    _, _, r, fl = _sim_frame("ambiguity", 0)
    gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
    res = segment_leaves(r.depth_m, fl, r.K, r.distortion, params=PLANES_ONLY)
    assert len(res.leaves) == 1
    assert difference_in_count(res.labels, gt) == -1
    res = segment_leaves(r.depth_m, fl, r.K, r.distortion)
    assert difference_in_count(res.labels, gt) == 0
    assert symmetric_best_dice(res.labels, gt) > 0.95


def test_an_earlier_ambiguity_pivot_makes_the_merge_strict_near_it_only():
    """Split hints (pivots of ambiguity regions of earlier views) keep two parallel leaves at
    different depths apart near the pivot; far from it, and for a single leaf, nothing changes."""
    # two parallel overlapping leaves 15 mm apart (the sim's ambiguity gap is 10–25 mm)
    f = syn.render(
        [
            syn.SynthLeaf((-0.018, 0.0, 0.180), (0.0, 0.0, -1.0), (0.03, 0.02)),
            syn.SynthLeaf((0.022, 0.003, 0.195), (0.0, 0.0, -1.0), (0.03, 0.02), 0.2),
        ],
        noise_m=0.0005,
        seed=0,
        edge_gap_m=0.003,
    )
    P = PLANES_ONLY  # the hint mechanism alone (the curtain evidence would split anyway)
    base = segment_leaves(f.depth_m, f.flags, f.K, params=P)
    assert len(base.leaves) == 1
    # the pivot: the median of the jump-edge points between the two leaves (camera frame; the
    # leaves' outlines against the wall 10 cm behind are left out)
    jump = (f.flags & 2) != 0
    z = base.points_m[..., 2]
    pivot = np.median(base.points_m[jump & (z > 0.175) & (z < 0.2)], axis=0)
    split = segment_leaves(f.depth_m, f.flags, f.K, params=P, split_hints=pivot[None])
    assert len(split.leaves) == 2
    normals = [lf.normal for lf in split.leaves]
    assert _angle_deg(normals[0], normals[1]) < 3.0  # two parallel planes, not a tilted compromise
    far = segment_leaves(
        f.depth_m, f.flags, f.K, params=P, split_hints=(pivot + [0.0, 0.0, 0.5])[None]
    )
    assert len(far.leaves) == 1
    for seed in range(3):
        s = syn.single_leaf_scene(noise_m=0.0015, seed=seed)
        one = segment_leaves(s.depth_m, s.flags, s.K)
        centre = np.nanmedian(one.points_m[one.labels > 0], axis=0)
        hinted = segment_leaves(s.depth_m, s.flags, s.K, split_hints=centre[None])
        assert len(hinted.leaves) == 1, seed


def test_regions_with_background_between_them_are_not_merged():
    """Merging bridges jump-edge curtains, not background (out-of-box) pixels."""
    f = syn.ambiguity_scene()
    flags = f.flags.copy()
    jump = (flags & 2) != 0
    grown = jump.copy()
    for _ in range(2):  # widen the curtain, and mark it background
        grown |= np.roll(grown, 1, 0) | np.roll(grown, -1, 0)
    flags[grown & ((flags & 1) != 0)] |= 4
    res = segment_leaves(f.depth_m, flags, f.K)
    assert len(res.leaves) == 2
