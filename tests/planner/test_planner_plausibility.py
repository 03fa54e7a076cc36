"""Frames that decode fine but cannot be a plant are rejected with a reason; the model is bounded."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import FusionParams, PlannerParams, SegmentationParams
from plantnbv.planner.core import Planner
from plantnbv.planner.fusion import FusedModel, SegmentObservation
from plantnbv.planner.plausibility import (
    NOT_A_PLANT,
    implausible_frame,
    implausible_segmentation,
)
from plantnbv.planner.segmentation import segment_leaves


def _random_depth(rng, lo_m, hi_m, shape=(200, 200), block_px=1):
    """Uniform random depths, constant over ``block_px``² blocks, flagged VALID everywhere."""
    n = shape[0] // block_px + 1, shape[1] // block_px + 1
    depth = np.kron(rng.uniform(lo_m, hi_m, n), np.ones((block_px, block_px)))
    return depth[: shape[0], : shape[1]].copy(), np.ones(shape, np.uint8)


@pytest.mark.parametrize(
    "lo_m,hi_m,block_px,why",
    [
        (0.1, 1.0, 1, "implausible depth noise"),
        (0.15, 0.3, 1, "implausible depth noise"),
        (0.18, 0.22, 1, "implausible depth noise"),
        (0.15, 0.35, 2, "no plane support"),
    ],
)
def test_random_depth_frames_are_not_fused_and_say_why(lo_m, hi_m, block_px, why):
    rng = np.random.default_rng(7)
    p = Planner()
    for _ in range(5):
        depth, flags = _random_depth(rng, lo_m, hi_m, block_px=block_px)
        res = p.plan(depth, flags, syn.CAMCUBE_K, np.eye(4))
        assert res.goal is None and res.reason.startswith(NOT_A_PLANT), res.reason
        assert why in res.reason
        assert not res.done  # one bad frame does not end the plant
        assert res.leaves == [] and not res.labels.any()
    assert p.fused.tracks == {} and p.views_used == 0


def test_real_frames_pass_and_the_planner_still_plans_after_an_attack():
    rng = np.random.default_rng(3)
    p = Planner()
    for _ in range(3):
        p.plan(*_random_depth(rng, 0.1, 1.0), syn.CAMCUBE_K, np.eye(4))
    f = syn.occlusion_scene(noise_m=0.0015, seed=2)
    assert implausible_frame(f.depth_m, f.flags, SegmentationParams()) == ""
    res = p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert res.goal is not None and len(res.leaves) == 2
    assert p.fused.leaf_count == 2


def test_infinite_depths_flagged_valid_are_ignored_without_warnings(recwarn):
    """A foreign edge may pass ±inf depths marked VALID: the planner treats them as invalid."""
    f = syn.occlusion_scene(noise_m=0.0015, seed=2)
    depth, flags = f.depth_m.astype(np.float32), f.flags.copy()
    bad = np.zeros(depth.shape, bool)
    bad[10:20, 10:60] = True
    bad[30, :] = True
    depth[10:20, 10:60], depth[30, :] = np.inf, -np.inf
    flags[bad] |= 1  # VALID
    assert implausible_frame(depth, flags, SegmentationParams()) == ""
    res = Planner().plan(depth, flags, f.K, np.eye(4))
    assert res.goal is not None and len(res.leaves) == 2
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_each_physical_test_gives_its_reason():
    params = SegmentationParams()
    f = syn.single_leaf_scene(noise_m=0.0015, seed=0)
    few = np.full_like(f.depth_m, np.nan)
    few[100:105, 100:106] = 0.2
    assert "too few valid pixels (30 < 60)" in implausible_frame(few, f.flags, params)
    noisy, flags = _random_depth(np.random.default_rng(0), 0.1, 1.0)
    assert "implausible depth noise" in implausible_frame(noisy, flags, params)
    # Random depths constant over 2×2 blocks: half the neighbour pairs agree, so the noise test
    # passes, but the pixels form no surfaces.
    blocks, flags = _random_depth(np.random.default_rng(0), 0.15, 0.35, block_px=2)
    assert implausible_frame(blocks, flags, params) == ""
    seg = segment_leaves(blocks, flags, syn.CAMCUBE_K)
    assert seg.leaves  # a few spurious planes ...
    assert "no plane support" in implausible_segmentation(seg, params)  # ... on 3 % of them
    seg = segment_leaves(f.depth_m, f.flags, f.K)
    assert implausible_segmentation(seg, params) == ""
    # The thresholds are parameters.
    assert implausible_frame(noisy, flags, SegmentationParams(max_relative_noise=1.0)) == ""


def _obs(lid, x0_m, size_m, z_m=0.3):
    g = np.arange(0.0, size_m, 0.002)
    xs, ys = np.meshgrid(x0_m + g, g)
    pts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z_m)], axis=1)
    return SegmentObservation(lid, np.array([0.0, 0.0, 1.0]), -z_m, pts.mean(axis=0), pts)


def test_the_fused_model_is_bounded_and_evicts_the_weakest():
    model = FusedModel(FusionParams(max_tracks=10))
    big = [_obs(1, 0.0, 0.03)]  # one real leaf, seen in every view
    for view in range(6):
        # five new small disjoint patches per view, each on its own plane (never matched)
        junk = [
            _obs(2 + k, 0.1 + 0.02 * k, 0.006, z_m=0.35 + 0.05 * view + 0.01 * k) for k in range(5)
        ]
        model.integrate(big + junk)
        assert len(model.tracks) <= 10
    assert model.evicted == 1 + 6 * 5 - 10
    leaf = max(model.tracks.values(), key=lambda t: t.area_m2)
    assert len(leaf.views) == 6 and leaf.track_id == 1  # the real leaf survives
    # the planner's model is bounded by the same parameter
    params = PlannerParams().with_overrides({"fusion.max_tracks": 3})
    assert Planner(params).fused.params.max_tracks == 3


def test_curved_leaves_are_smooth_surfaces_though_planes_take_few_of_their_pixels():
    import dataclasses

    from plantnbv.planner.plausibility import smooth_surface_share

    params = SegmentationParams()
    # A cylinder of 5 cm radius seen from 25 cm, with 1.5 mm depth noise.
    rng = np.random.default_rng(1)
    v, u = np.mgrid[0:200, 0:200]
    x = (u - 100) / syn.CAMCUBE_K[0, 0] * 0.2
    depth = 0.25 - np.sqrt(np.clip(0.05**2 - x**2, 0, None)) + rng.normal(0, 0.0015, x.shape)
    depth[np.abs(x) > 0.045] = np.nan
    flags = np.where(np.isfinite(depth), 1, 0).astype(np.uint8)
    seg = segment_leaves(depth, flags, syn.CAMCUBE_K)
    assert smooth_surface_share(seg.points_m, seg.usable, params.max_relative_noise) > 0.8
    none_planar = dataclasses.replace(seg, labels=np.zeros_like(seg.labels))
    assert implausible_segmentation(none_planar, params) == ""
    # Random depths in 2×2 blocks: neither planes nor smooth surfaces.
    blocks, bflags = _random_depth(np.random.default_rng(0), 0.15, 0.35, block_px=2)
    bseg = segment_leaves(blocks, bflags, syn.CAMCUBE_K)
    assert smooth_surface_share(bseg.points_m, bseg.usable, params.max_relative_noise) < 0.1
