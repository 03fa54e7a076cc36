"""Split merged leaves on evidence: a jump-edge curtain with a depth step above the noise."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.planner.config import SegmentationParams
from plantnbv.planner.metrics import difference_in_count, symmetric_best_dice
from plantnbv.planner.segmentation import curtain_step, segment_leaves

LOOSE = dict(merge_dist_m=0.008)  # a merge tolerance loose enough to swallow the pair


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def _stacked_pair(noise_m, seed, gap_m=0.015):
    """Two overlapping leaves, normals 2° apart, ~15° to the optical axis, ``gap_m`` apart."""
    n_front, n_back = np.array(syn.tilted(15.0)), np.array(syn.tilted(17.0))
    c_front = np.array([-0.012, 0.0, 0.200])
    c_back = c_front + np.array([0.03, 0.003, 0.0]) - gap_m * n_front
    leaves = [
        syn.SynthLeaf(tuple(c_front), tuple(n_front), (0.03, 0.02)),
        syn.SynthLeaf(tuple(c_back), tuple(n_back), (0.03, 0.02), 0.2),
    ]
    return syn.render(leaves, noise_m=noise_m, seed=seed), (n_front, n_back)


@pytest.mark.parametrize("noise_m", [0.0005, 0.0015])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_stacked_nearly_parallel_pair_is_split_on_the_curtain_step(noise_m, seed):
    f, normals = _stacked_pair(noise_m, seed)
    merged = segment_leaves(
        f.depth_m, f.flags, f.K, params=SegmentationParams(split_on_evidence=False, **LOOSE)
    )
    assert len(merged.leaves) == 1  # the plane test alone swallows the pair
    for params in (SegmentationParams(**LOOSE), SegmentationParams()):
        split = segment_leaves(f.depth_m, f.flags, f.K, params=params)
        assert len(split.leaves) == 2
        assert symmetric_best_dice(split.labels, f.gt_leaf_id) > 0.9
        # each leaf keeps its own plane (not a tilted compromise)
        by_depth = sorted(split.leaves, key=lambda lf: lf.centroid_m[2])
        for lf, n in zip(by_depth, normals, strict=True):
            assert _angle_deg(lf.normal, n) < 2.0


def _ray_grid(K, size=200):
    v, u = np.mgrid[0:size, 0:size].astype(float)
    return (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]


def _outline(mask):
    """The pixels of ``mask`` with a 4-neighbour outside it."""
    inner = np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1)
    return mask & ~inner


def _ellipse_leaf_before_a_wall(z, rx, ry, noise_m, seed):
    """The ellipse (semi-axes 35 × 25 mm) of the surface ``z`` on rays ``rx, ry`` as a leaf
    before a wall at 0.4 m (out of box), its outline flagged as jump edges.

    Returns:
        ``(depth, flags, x, leaf)``: the noisy depth, the flags, the surface's x [m] and the
        leaf mask.
    """
    x, y = z * rx, z * ry
    leaf = (x / 0.035) ** 2 + (y / 0.025) ** 2 <= 1.0
    rng = np.random.default_rng(seed)
    depth = np.where(leaf, z + rng.normal(0.0, noise_m, z.shape), 0.4)
    flags = np.ones(z.shape, np.uint8)
    flags[~leaf] |= 4
    flags[_outline(leaf)] |= 2
    return depth, flags, x, leaf


def _curved_leaf_frame(radius_m, noise_m, seed, false_line_x_m=None, z0_m=0.2):
    """A leaf bent about the y axis (z = z0 + x²/2R), an ellipse of semi-axes 35 × 25 mm seen
    from the front, before a wall at 0.4 m (out of box); its outline flagged as jump edges, and
    optionally a false jump-edge line (2 px wide) across it at ``x = false_line_x_m``."""
    K = syn.CAMCUBE_K
    rx, ry = _ray_grid(K)
    a = rx**2 / (2.0 * radius_m) if np.isfinite(radius_m) else np.zeros_like(rx)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(a > 1e-12, (1.0 - np.sqrt(1.0 - 4.0 * a * z0_m)) / (2.0 * a), z0_m)
    depth, flags, x, leaf = _ellipse_leaf_before_a_wall(z, rx, ry, noise_m, seed)
    if false_line_x_m is not None:
        col = int(np.nanargmin(np.abs(x[100] - false_line_x_m)))
        line = np.zeros_like(leaf)
        line[:, col : col + 2] = True
        flags[line & leaf] |= 2
    return depth, flags, K


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_noisy_flat_leaf_crossed_by_a_false_jump_edge_line_stays_one(seed):
    depth, flags, K = _curved_leaf_frame(np.inf, 0.0015, seed, false_line_x_m=0.008)
    r = segment_leaves(depth, flags, K)
    assert len(r.leaves) == 1
    assert r.leaves[0].n_pixels > 0.9 * ((flags & 6) == 0).sum()


@pytest.mark.parametrize("radius_m", [0.08, 0.05, 0.03])
@pytest.mark.parametrize("line_x_m", [0.012, -0.02])
def test_a_curved_leaf_is_not_split_by_its_curvature(radius_m, line_x_m):
    """The tangent planes on both sides of a false line across a bent leaf meet at the line."""
    depth, flags, K = _curved_leaf_frame(radius_m, 0.001, 0, false_line_x_m=line_x_m)
    on = segment_leaves(depth, flags, K)
    off = segment_leaves(depth, flags, K, params=SegmentationParams(split_on_evidence=False))
    assert len(on.leaves) == len(off.leaves)  # the evidence rule adds no split
    line = ((flags & 2) != 0) & ((flags & 4) == 0)
    line[:, :2] = line[:, -2:] = False
    cols = np.flatnonzero(line.sum(axis=0) > 20)
    leaf = (flags & 6) == 0
    c0, c1 = cols.min(), cols.max()
    line[:, :c0] = line[:, c1 + 1 :] = False  # the false line only, not the outline
    side_a = leaf.copy()
    side_a[:, : c0 - 8] = False
    side_a[:, c0:] = False
    side_b = leaf.copy()
    side_b[:, : c1 + 1] = False
    side_b[:, c1 + 9 :] = False
    pts = on.points_m
    st = curtain_step(pts[side_a], pts[side_b], pts[line])
    assert st is not None and st.z_score < 3.0, st
    # the same geometry with the right side pushed 15 mm back is a step
    stepped = pts[side_b] * ((pts[side_b][:, 2:3] + 0.015) / pts[side_b][:, 2:3])
    assert curtain_step(pts[side_a], stepped, pts[line]).z_score > 3.0


def test_single_leaf_scenes_with_noise_stay_one_leaf():
    for seed in range(4):
        f = syn.single_leaf_scene(noise_m=0.0015, seed=seed)
        assert len(segment_leaves(f.depth_m, f.flags, f.K).leaves) == 1, seed


def _plane_points(n, d, rx, ry, noise_m, rng):
    r = np.stack([rx, ry, np.ones_like(rx)], axis=-1)
    z = -d / (r @ n)
    z = z + rng.normal(0.0, noise_m, z.shape)
    return r * z[..., None]


def test_curtain_step_measures_the_gap_against_the_measured_noise():
    rng = np.random.default_rng(0)
    n = np.array(syn.tilted(15.0))
    xa, ya = np.meshgrid(np.linspace(-0.08, -0.01, 15), np.linspace(-0.05, 0.05, 20))
    xb, yb = np.meshgrid(np.linspace(0.01, 0.08, 15), np.linspace(-0.05, 0.05, 20))
    curtain = np.stack([np.zeros(20), np.linspace(-0.05, 0.05, 20), np.ones(20)], axis=1)
    pa = _plane_points(n, 0.2 * abs(n[2]), xa.ravel(), ya.ravel(), 0.001, rng)
    for gap_m in (0.0, 0.015):
        pb = _plane_points(n, (0.2 + gap_m) * abs(n[2]), xb.ravel(), yb.ravel(), 0.001, rng)
        st = curtain_step(pa, pb, curtain)
        assert abs(st.step_m - gap_m) < 0.002
        assert 0.5e-3 < st.noise_m < 2e-3  # the noise measured from the residuals (1 mm)
        assert (st.z_score > 3.0) == (gap_m > 0), st
    # A sliver (points on one line) has an undetermined tilt: no evidence either way.
    line = pa[:15]  # one row of the grid
    line = line[np.argsort(line[:, 0])]
    sliver = np.concatenate([line, line + rng.normal(0, 1e-4, line.shape)])
    pb = _plane_points(n, 0.215 * abs(n[2]), xb.ravel(), yb.ravel(), 0.001, rng)
    st = curtain_step(sliver, pb, curtain)
    assert st is None or st.z_score < 3.0 or np.isfinite(st.z_score)
    assert curtain_step(pa[:5], pb, curtain) is None


@pytest.mark.parametrize("seed", [202, 204])
def test_sim_stacked_pairs_merged_by_the_plane_test_are_split_at_the_start_view(seed):
    sim = pytest.importorskip("plantnbv.edge.sim")
    filters = pytest.importorskip("plantnbv.edge.filters")
    scene = sim.make_scene("ambiguity", seed=seed, family="stacked")
    plant = scene.plants[0]
    r = sim.Renderer(scene, sim.CameraModel.camcube3()).render(
        plant.start_pose_world_camera, seed=seed
    )
    fp = filters.FilterParams(
        box_min_m=tuple(plant.box_world[0]),
        box_max_m=tuple(plant.box_world[1]),
        threshold_deg=10.0,
        neighbourhood=8,
    )
    fl = filters.compute_flags(
        r.depth_m, r.amplitude, r.K, r.distortion, r.T_world_camera, fp, saturated=r.saturated
    )
    gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
    planes_only = segment_leaves(
        r.depth_m, fl, r.K, r.distortion, params=SegmentationParams(split_on_evidence=False)
    )
    assert difference_in_count(planes_only.labels, gt) == -1  # one plane swallows the pair
    split = segment_leaves(r.depth_m, fl, r.K, r.distortion)
    assert difference_in_count(split.labels, gt) == 0
    assert symmetric_best_dice(split.labels, gt) > 0.9


def _folded_leaf_frame(half_angle_deg, noise_m, seed, crease_line=True, z0_m=0.2):
    """An ellipse leaf (35 × 25 mm) folded along its midrib (the y axis): each half tilted by
    ``half_angle_deg`` away from the camera; its outline, and optionally the fold (2 px wide),
    flagged as jump edges (as the edge filter flags a sharp fold)."""
    K = syn.CAMCUBE_K
    rx, ry = _ray_grid(K)
    z = z0_m / (1.0 - np.tan(np.radians(half_angle_deg)) * np.abs(rx))  # z = z0 + t·|x|
    depth, flags, _, leaf = _ellipse_leaf_before_a_wall(z, rx, ry, noise_m, seed)
    if crease_line:
        u = np.arange(z.shape[1])[None, :].repeat(z.shape[0], 0)
        flags[leaf & (np.abs(u - K[0, 2]) < 1.0)] |= 2
    return depth, flags, K


@pytest.mark.parametrize("half_angle_deg", [10.0, 20.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_leaf_folded_at_a_flagged_midrib_is_one_leaf_with_the_crease_rule(half_angle_deg, seed):
    depth, flags, K = _folded_leaf_frame(half_angle_deg, 0.001, seed)
    # the halves' normals differ by 20-40°: more than the plane test's merge angle
    assert len(segment_leaves(depth, flags, K).leaves) == 2
    crease = SegmentationParams(crease_max_deg=45.0)
    r = segment_leaves(depth, flags, K, params=crease)
    assert len(r.leaves) == 1
    assert r.leaves[0].n_pixels > 0.8 * ((flags & 6) == 0).sum()


@pytest.mark.parametrize("seed", [0, 1])
def test_the_crease_rule_keeps_a_stacked_pair_and_an_occlusion_apart(seed):
    f, _ = _stacked_pair(0.0015, seed)
    crease = SegmentationParams(crease_max_deg=45.0)
    assert len(segment_leaves(f.depth_m, f.flags, f.K, params=crease).leaves) == 2
    # a fold whose far half is pushed 15 mm back (a leaf behind the other's edge) stays two
    depth, flags, K = _folded_leaf_frame(15.0, 0.001, seed)
    rx, _ = _ray_grid(K)
    depth = np.where((rx > 0) & ((flags & 4) == 0), depth + 0.015, depth)
    assert len(segment_leaves(depth, flags, K, params=crease).leaves) == 2


def test_cross_normals_segment_a_narrow_leaf():
    """A strip 6 px wide (4 usable inside its flagged rim) has no usable 5×5 window: no normal,
    no leaf; with normals along its row and column runs it is one leaf."""
    K = syn.CAMCUBE_K
    depth = np.full((200, 200), 0.4)
    flags = np.full((200, 200), 1 | 4, np.uint8)
    leaf = np.zeros((200, 200), bool)
    leaf[60:140, 100:106] = True
    depth[leaf] = 0.25 + np.random.default_rng(0).normal(0.0, 0.001, leaf.sum())
    flags[leaf] = 1
    flags[_outline(leaf)] |= 2
    assert segment_leaves(depth, flags, K).leaves == []
    r = segment_leaves(depth, flags, K, params=SegmentationParams(normal_support="cross"))
    assert len(r.leaves) == 1 and r.leaves[0].n_pixels > 0.4 * (leaf & (flags == 1)).sum()
