"""Jump-edge regions: the paper's two situations and the outline case."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import PlannerParams, RegionParams
from plantnbv.planner.core import Planner
from plantnbv.planner.regions import find_regions
from plantnbv.planner.segmentation import segment_leaves

# The plane test alone (no split on curtain evidence): the paper's merged pair, which the
# ambiguity classification is about.
PLANES_ONLY = PlannerParams().with_overrides({"segmentation.split_on_evidence": False})


def _regions(f, seg_params=None, **kw):
    seg = segment_leaves(f.depth_m, f.flags, f.K, params=seg_params)
    return seg, find_regions(f.flags, seg.labels, seg.points_m, seg.leaves, **kw)


def test_synthetic_occlusion_region_between_the_two_planes():
    f = syn.occlusion_scene()
    seg, regs = _regions(f)
    occ = [r for r in regs if r.kind == "occlusion"]
    assert len(occ) == 1
    r = occ[0]
    assert r.n_points >= 20
    front, back = r.leaf_ids
    # The occluder is the nearer plane (leaf at 17 cm), the occluded one is at 20 cm.
    assert seg.leaves[front - 1].centroid_m[2] < seg.leaves[back - 1].centroid_m[2]
    assert np.allclose(r.normal, seg.leaves[front - 1].normal)
    # The median lies between the two planes along its ray.
    z = r.median_point_m[2]
    assert 0.17 < z < 0.205
    # The far side is the occluded leaf's side (+x in this scene).
    assert r.far_direction[0] > 0.9
    assert np.allclose(r.median_point_m, np.median(r.points_m, axis=0))


def test_synthetic_ambiguity_region_inside_the_merged_plane():
    f = syn.ambiguity_scene()
    seg, regs = _regions(f, PLANES_ONLY.segmentation)
    assert len(seg.leaves) == 1
    amb = [r for r in regs if r.kind == "ambiguity"]
    assert len(amb) == 1 and amb[0].leaf_ids == (1,)
    assert amb[0].far_direction[0] > 0.9  # the deeper leaf is at +x
    # The 5 mm step across that curtain is ten times the noise: with the split on evidence
    # (default) the pair is two leaves and the curtain an occlusion between them.
    seg, regs = _regions(f)
    assert len(seg.leaves) == 2
    assert [r.kind for r in regs] == ["occlusion"]


def test_single_leaf_has_only_an_outline():
    f = syn.single_leaf_scene()
    _, regs = _regions(f)
    assert regs == []
    _, regs = _regions(f, keep_outlines=True)
    assert regs and all(r.kind == "outline" for r in regs)


def test_min_points_threshold_is_a_parameter():
    f = syn.occlusion_scene()
    _, regs = _regions(f)
    n = max(r.n_points for r in regs)
    _, none = _regions(f, params=RegionParams(min_points=n + 1))
    assert none == []


def _sim(name, seed=0):
    from planner_sim import sim_frame

    scene, _, r, fl = sim_frame(name, seed)
    return scene.plants[0], r, fl


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sim_occlusion_scene_gives_occlusion_region_and_goal(seed):
    plant, r, fl = _sim("occlusion", seed)
    res = Planner().plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    occ = [g for g in res.regions if g.kind == "occlusion"]
    assert occ, res.reason
    assert res.goal is not None and res.goal.region.kind == "occlusion"
    # The occluded leaf of the region is the scene's target leaf (ground truth at its pixels).
    occluded = res.goal.region.leaf_ids[1]
    ids, counts = np.unique(r.gt_leaf_id[res.labels == occluded], return_counts=True)
    assert ids[np.argmax(counts)] == plant.target_leaf_id


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_sim_ambiguity_scene_gives_ambiguity_region_inside_merged_plane(seed):
    plant, r, fl = _sim("ambiguity", seed)
    res = Planner(PLANES_ONLY).plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    amb = [g for g in res.regions if g.kind == "ambiguity"]
    assert amb, res.reason
    leaf = amb[0].leaf_ids[0]
    covered = set(np.unique(r.gt_leaf_id[res.labels == leaf])) - {0}
    assert set(plant.merged_leaf_ids) <= covered
    assert res.goal is not None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_sim_ambiguity_pair_split_on_evidence_at_the_start_view(seed):
    """The simulator's pairs are 10–25 mm apart, far above the ~1 mm noise: the curtain between
    them is a step, so the start view already has two leaves, unless a side is too thin to fit
    (then the pair stays merged and its ambiguity region is served as before)."""
    plant, r, fl = _sim("ambiguity", seed)
    res = Planner().plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
    covered = [set(np.unique(gt[res.labels == lf.id])) - {0} for lf in res.leaves]
    pair = set(plant.merged_leaf_ids)
    if any(pair <= c for c in covered):
        assert any(g.kind == "ambiguity" for g in res.regions), res.reason
    else:
        assert len(res.leaves) >= 2
        assert any(g.kind == "occlusion" for g in res.regions), res.reason
    assert res.goal is not None


def test_sim_single_leaf_gives_no_goal():
    _, r, fl = _sim("single_leaf")
    res = Planner(PlannerParams()).plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
    assert res.goal is None and res.regions == []
    assert "no candidate region" in res.reason


def test_compiled_pixel_classification_agrees_with_the_vectorised_reference():
    """The eight line searches per jump-edge pixel, against all of them advancing together."""
    from planner_sim import sim_frame

    from helpers import segmentation_reference as ref
    from plantnbv.planner.regions import classify_pixels
    from plantnbv.planner.segmentation import segment_leaves

    for name, seed in (("plant", 5), ("occlusion", 2), ("ambiguity", 3)):
        _, _, r, fl = sim_frame(name, seed)
        seg = segment_leaves(r.depth_m, fl, r.K, r.distortion, with_outlines=False)
        jump = (fl & 2) != 0
        transparent = (seg.labels == 0) & ((fl & 1) != 0) & ((fl & 4) == 0) & ~jump
        for window, tr in ((6, transparent), (3, None)):
            got = classify_pixels(seg.labels, jump, window, transparent=tr)
            want = ref.classify_pixels(seg.labels, jump, window, transparent=tr)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
            kinds = set(got[2].tolist())
            assert 1 in kinds or 2 in kinds  # occlusion or ambiguity pixels were classified
