"""The jump-edge angle test on analytic depth images (planes, steps, flying pixels)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers.camcube import CAMCUBE_D as DIST_CAMCUBE
from helpers.camcube import CAMCUBE_K as K_CAMCUBE
from plantnbv.common.geometry import pixel_rays, rotation_about_axis
from plantnbv.edge.errors import InputError
from plantnbv.edge.jump_edge import (
    AGGREGATIONS,
    STEEP_LINES,
    STEEP_SPAN_PX,
    JumpEdgeParams,
    depth_noise_from_amplitude,
    detect_jump_edges,
    detect_jump_edges_loop,
    triangle_angles_deg,
)

H = W = 200


def plane_depth(normal, distance_m, K=K_CAMCUBE, dist=DIST_CAMCUBE, max_incidence_deg=None):
    """z-depth of the plane {p : n·p = distance} seen through every pixel ray (NaN: not hit)."""
    rays = pixel_rays(K, dist, H, W)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = distance_m / denom
    depth = np.where(t > 0, t, np.nan)
    if max_incidence_deg is not None:
        cos_inc = np.abs(denom) / np.linalg.norm(rays, axis=-1)
        depth[cos_inc < math.cos(math.radians(max_incidence_deg))] = np.nan
    return depth


@pytest.mark.parametrize("tilt_deg", [0, 15, 30, 45, 60, 70, 75])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (1, 1, 0)])
def test_tilted_plane_has_no_jump_edges(tilt_deg, axis):
    # A plane whose normal is tilted by tilt_deg from the optical axis; pixels where the local
    # incidence exceeds 75° are made invalid (at the CamCube's ±20° field of view a 75° tilt is
    # beyond the horizon on one side of the image).
    n = rotation_about_axis(np.array(axis, float), math.radians(tilt_deg)) @ np.array([0, 0, -1.0])
    depth = plane_depth(-n, 0.25, max_incidence_deg=75.0)
    assert np.count_nonzero(np.isfinite(depth)) > 2000
    for agg in AGGREGATIONS:
        for nb in (4, 8):
            mask = detect_jump_edges(
                depth, K_CAMCUBE, DIST_CAMCUBE, JumpEdgeParams(neighbourhood=nb, aggregation=agg)
            )
            assert not mask.any(), (tilt_deg, axis, agg, nb, np.argwhere(mask)[:5])


def test_steep_plane_beyond_threshold_is_flagged_by_any():
    # Control for the test above: the plain angle test (steep test off) does fire on a surface
    # seen at 88° incidence; the steep-surface test takes those flags off again, except where its
    # stencil leaves the image and near the horizon (tens of metres: range no longer linear).
    n = rotation_about_axis(np.array([1.0, 0, 0]), math.radians(88.0)) @ np.array([0, 0, -1.0])
    K_narrow = np.array([[2000.0, 0, 100.0], [0, 2000.0, 100.0], [0, 0, 1.0]])
    depth = plane_depth(-n, 0.25, K=K_narrow, dist=None)
    plain = JumpEdgeParams(aggregation="any", min_jump_m=0.0, steep_ratio=0.0)
    mask = detect_jump_edges(depth, K_narrow, None, plain)
    assert mask[np.isfinite(depth)].mean() > 0.9
    for agg in AGGREGATIONS:
        steep = detect_jump_edges(
            depth, K_narrow, None, JumpEdgeParams(aggregation=agg, min_jump_m=0.0)
        )
        m = STEEP_SPAN_PX + STEEP_LINES
        near = np.zeros_like(steep)
        near[m:-m, m:-m] = depth[m:-m, m:-m] < 20.0
        assert near.sum() > 20000 and not steep[near].any(), agg


@pytest.mark.parametrize("incidence_deg", [80.0, 84.0])
@pytest.mark.parametrize("noise_mm", [0.0, 2.0])
def test_steep_plane_unflagged_while_a_depth_step_keeps_its_flags(incidence_deg, noise_mm):
    # Left half: a plane seen at 80–84° (range noise as a ToF camera has there); right half: a
    # frontal plane 3 cm behind a frontal plane, with a column of mixed pixels between them.
    rng = np.random.default_rng(int(incidence_deg) + int(noise_mm))
    rays = pixel_rays(K_CAMCUBE, None, H, W)
    u = rays[100, 50] / np.linalg.norm(rays[100, 50])  # the plane is seen at incidence_deg here
    # Its normal: the ray turned by the incidence about the image's vertical axis, the side that
    # puts the horizon to the right (towards the step).
    n = rotation_about_axis(np.array([0.0, 1, 0]), -math.radians(incidence_deg)) @ -u
    steep = plane_depth(n, float(n @ (0.25 * u)), dist=None)
    cos_inc = np.abs(rays @ n) / np.linalg.norm(rays, axis=-1)
    incidence = np.degrees(np.arccos(cos_inc))
    step = np.full((H, W), 0.22)
    step[:, 151:] = 0.25
    step[:, 150] = 0.22 + rng.uniform(0.2, 0.8, H) * 0.03
    depth = np.where(np.arange(W)[None, :] < 100, steep, step)
    depth = depth * (1.0 + rng.normal(0.0, noise_mm * 1e-3 / 0.25, depth.shape))
    plain = detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(steep_ratio=0.0))
    mask = detect_jump_edges(depth, K_CAMCUBE, None)
    inner = np.zeros((H, W), bool)
    inner[10:-10, 10:90] = np.isfinite(depth[10:-10, 10:90])
    inner &= (incidence > 78.0) & (incidence < 86.0)  # steeper is a few cm from the horizon
    assert inner.sum() > 1500
    assert plain[inner].mean() > 0.3  # the plain angle test flags the steep plane ...
    assert mask[inner].mean() < 0.03  # ... the steep-surface test does not
    edge = np.zeros((H, W), bool)
    edge[10:-10, 150] = True
    assert mask[edge].mean() >= 0.97 * plain[edge].mean() and mask[edge].mean() > 0.9


def _step_image(alphas):
    """Left: plane at 0.2 m; right: 0.4 m; column 100: mixed pixels at 0.2 + α·0.2 m."""
    depth = np.full((H, W), 0.2)
    depth[:, 101:] = 0.4
    depth[:, 100] = 0.2 + np.asarray(alphas) * 0.2
    return depth


@pytest.mark.parametrize("neighbourhood", [4, 8])
def test_step_flags_the_mixed_pixels_not_the_pure_ones(neighbourhood):
    rng = np.random.default_rng(3)
    alphas = rng.uniform(0.1, 0.9, size=H)
    depth = _step_image(alphas)
    mask = detect_jump_edges(
        depth, K_CAMCUBE, DIST_CAMCUBE, JumpEdgeParams(neighbourhood=neighbourhood)
    )
    expected = np.zeros((H, W), bool)
    expected[:, 100] = True
    assert np.array_equal(mask, expected)


def test_step_without_mixed_pixels_and_any_flags_both_sides():
    # "any" (max over neighbours) flags the pure pixels on both sides of a step: that is why
    # "both" is the default.
    depth = _step_image(np.full(H, 0.5))
    any_mask = detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(aggregation="any"))
    assert any_mask[:, 99:102].all()
    assert not any_mask[:, :99].any() and not any_mask[:, 102:].any()


def test_diagonal_step_with_mixed_pixels():
    v, u = np.mgrid[0:H, 0:W]
    depth = np.where(u < v, 0.2, 0.45)
    depth = depth.astype(np.float64)
    depth[u == v] = 0.3
    mask = detect_jump_edges(depth, K_CAMCUBE, DIST_CAMCUBE, JumpEdgeParams(neighbourhood=8))
    inner = (u == v) & (u > 0) & (u < W - 1)
    assert mask[inner].all()
    assert not mask[u != v].any()


def test_isolated_flying_pixel_is_flagged_alone():
    depth = plane_depth([0, 0, 1.0], 0.3)
    depth[80, 120] = 0.25  # in front of the plane
    depth[150, 40] = 0.36  # behind it
    mask = detect_jump_edges(depth, K_CAMCUBE, DIST_CAMCUBE)
    assert mask[80, 120] and mask[150, 40]
    assert np.count_nonzero(mask) == 2
    off = detect_jump_edges(depth, K_CAMCUBE, DIST_CAMCUBE, JumpEdgeParams(isolated=False))
    assert not off.any()


def test_small_steps_below_min_jump_are_not_edges():
    # At 0.15 m neighbouring CamCube points are 0.55 mm apart: a 2.5 mm step is seen at ~12°,
    # grazing for a 15° threshold, but below the (default) 3 mm minimum jump.
    depth = np.full((H, W), 0.15)
    depth[:, 100:] = 0.1525
    p_any = JumpEdgeParams(threshold_deg=15.0, aggregation="any")
    assert not detect_jump_edges(depth, K_CAMCUBE, None, p_any).any()
    on = detect_jump_edges(
        depth,
        K_CAMCUBE,
        None,
        JumpEdgeParams(threshold_deg=15.0, aggregation="any", min_jump_m=0.0),
    )
    assert on[:, 99:101].all() and np.count_nonzero(on) == 2 * H


def test_invalid_pixels_are_never_flagged_and_invalid_as_far():
    depth = np.full((H, W), 0.2)
    depth[:, 120:] = np.nan  # no return behind the edge
    depth[:, 119] = 0.3  # flying pixel between leaf and "nothing"
    base = detect_jump_edges(depth, K_CAMCUBE, None)
    assert not base[:, 120:].any()
    assert not base[:, 119].any()  # only a nearer neighbour: not "both"
    far = detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(invalid_as_far=True))
    assert far[:, 119].all() and np.count_nonzero(far) == H


def test_angles_match_geometry_on_a_frontal_plane():
    depth = np.full((20, 30), 0.5)
    K = np.array([[100.0, 0, 15.0], [0, 100.0, 10.0], [0, 0, 1.0]])
    xi = triangle_angles_deg(depth, K, None, 8)
    assert np.isnan(xi[0, 0, 3]) and np.isnan(xi[-1, -1, 0])
    centre = xi[10, 15]
    # frontal plane: the angle at p_i towards a neighbour is 90° + φ/2 off perpendicular,
    # i.e. within the apex angle (< 1°) of 90°.
    assert np.all(np.abs(centre - 90.0) < 1.0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    agg=st.sampled_from(AGGREGATIONS),
    nb=st.sampled_from([4, 8]),
    threshold=st.floats(2.0, 30.0),
    min_jump=st.sampled_from([0.0, 0.004, 0.02]),
    isolated=st.booleans(),
    invalid_as_far=st.booleans(),
    steep_ratio=st.sampled_from([0.0, 0.35, 0.7]),
    slope=st.sampled_from([0.0, 0.006]),
    noise_sigmas=st.sampled_from([0.0, 3.0]),
)
def test_vectorised_matches_plain_loop(
    seed, agg, nb, threshold, min_jump, isolated, invalid_as_far, steep_ratio, slope, noise_sigmas
):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 14), rng.integers(1, 14)
    # piecewise-constant depth layers plus noise and holes: plenty of steps of every size
    layers = rng.choice([0.2, 0.22, 0.3, 0.5], size=(h, w))
    depth = layers + rng.normal(0, rng.choice([0.0, 0.002, 0.01]), size=(h, w))
    depth += slope * np.arange(w)[None, :]  # a steep ramp: the steep-surface test has work
    depth[rng.random((h, w)) < 0.1] = np.nan
    K = np.array([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1.0]])
    dist = None if seed % 2 else [-0.2, 0.1, 0.001, -0.001, 0.0]
    p = JumpEdgeParams(
        threshold_deg=threshold,
        neighbourhood=nb,
        aggregation=agg,
        min_jump_m=min_jump,
        isolated=isolated,
        invalid_as_far=invalid_as_far,
        steep_ratio=steep_ratio,
        noise_sigmas=noise_sigmas,
    )
    sigma = rng.choice([0.0005, 0.003], size=(h, w))
    vec = detect_jump_edges(depth, K, dist, p, sigma)
    ref = detect_jump_edges_loop(depth, K, dist, p, sigma)
    # float32 vs float64 may disagree only for pairs within rounding of the threshold
    assert np.count_nonzero(vec != ref) <= max(1, depth.size // 100)


def test_float32_and_float64_inputs_agree():
    rng = np.random.default_rng(0)
    depth = _step_image(rng.uniform(0.1, 0.9, size=H)) + rng.normal(0, 0.001, (H, W))
    a = detect_jump_edges(depth, K_CAMCUBE, DIST_CAMCUBE)
    b = detect_jump_edges(depth.astype(np.float32), K_CAMCUBE, DIST_CAMCUBE)
    assert np.count_nonzero(a != b) <= 2


@pytest.mark.parametrize(
    "kwargs",
    [
        {"threshold_deg": 0.0},
        {"threshold_deg": 95.0},
        {"threshold_deg": float("nan")},
        {"neighbourhood": 6},
        {"aggregation": "median"},
        {"min_jump_m": -0.1},
        {"steep_ratio": 1.0},
        {"steep_ratio": -0.1},
        {"noise_sigmas": -1.0},
        {"noise_sigmas": float("nan")},
    ],
)
def test_bad_parameters_raise(kwargs):
    with pytest.raises(InputError):
        JumpEdgeParams(**kwargs)


def test_bad_inputs_raise_input_error():
    with pytest.raises(InputError, match="depth_m"):
        detect_jump_edges(np.zeros((4, 4, 3)), K_CAMCUBE)
    with pytest.raises(InputError, match="dtype"):
        detect_jump_edges(np.zeros((4, 4), dtype=np.int32), K_CAMCUBE)
    with pytest.raises(InputError, match="singular|K"):
        detect_jump_edges(np.ones((4, 4)), np.zeros((3, 3)))
    with pytest.raises(InputError, match="3x3"):
        detect_jump_edges(np.ones((4, 4)), np.eye(4))


def test_all_nan_and_tiny_images():
    assert not detect_jump_edges(np.full((H, W), np.nan), K_CAMCUBE, DIST_CAMCUBE).any()
    assert not detect_jump_edges(np.ones((1, 1)), K_CAMCUBE).any()
    assert detect_jump_edges(np.ones((1, 5)), K_CAMCUBE).shape == (1, 5)


def _noisy_far_frame(seed: int, c_m: float = 1.3):
    """A frontal plane at 0.45 m with a plane 8 cm nearer on its left and a column of mixed
    pixels between them (a real step), with ToF-like noise σ = c / A: amplitude 300 (σ ≈ 4.3 mm,
    a dark leaf far away) on the top half, 1200 (σ ≈ 1.1 mm) on the bottom half."""
    rng = np.random.default_rng(seed)
    depth = np.full((H, W), 0.45)
    depth[:, :100] = 0.37
    depth[:, 100] = 0.37 + rng.uniform(0.3, 0.7, H) * 0.08
    amp = np.full((H, W), 300.0)
    amp[100:] = 1200.0
    sigma = c_m / amp
    return depth + rng.normal(0.0, 1.0, (H, W)) * sigma, amp, sigma


def test_depth_noise_from_amplitude_measures_the_noise_of_the_frame():
    depth, amp, sigma = _noisy_far_frame(1)
    est, c = depth_noise_from_amplitude(depth, amp)
    # the step column and the amplitude border are a minority: the median ignores them
    assert c == pytest.approx(1.3, rel=0.1)
    assert np.allclose(est, sigma, rtol=0.1)
    depth[5, 5] = np.nan
    amp[6, 6] = 0.0
    est, _ = depth_noise_from_amplitude(depth, amp)
    assert np.isinf(est[5, 5]) and np.isinf(est[6, 6]) and np.isfinite(est[7, 7])
    none, c0 = depth_noise_from_amplitude(np.full((H, W), np.nan), amp)
    assert c0 == 0.0 and np.isinf(none).all()
    for shape in ((1, 1), (1, 5), (2, 7), (3, 3), (4, 9)):  # too small for a full ring, or one
        tiny, _ = depth_noise_from_amplitude(np.full(shape, 0.3), np.full(shape, 500.0))
        assert tiny.shape == shape and np.all(tiny < 1e-6)  # a noiseless plane: no noise
    with pytest.raises(InputError, match="amplitude"):
        depth_noise_from_amplitude(depth, amp[:10])


@pytest.mark.parametrize("seed", [2, 3])
def test_noise_test_drops_the_flags_of_noise_and_keeps_the_real_step(seed):
    depth, amp, _ = _noisy_far_frame(seed)
    est, _ = depth_noise_from_amplitude(depth, amp)
    plain = detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(noise_sigmas=0.0))
    noisy = detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(), est)
    far_plane = np.zeros((H, W), bool)
    far_plane[5:95, 110:195] = True  # plain surface, σ ≈ 4.3 mm
    assert plain[far_plane].sum() > 50  # the angle test alone flags the noise ...
    assert noisy[far_plane].sum() <= 2  # ... the noise test does not
    # the mixed pixels of the step, ≥ 2.4 cm from either side: > 3 σ of the pair's noise
    assert noisy[5:195, 100].mean() > 0.95
    assert plain[5:195, 100].mean() > 0.95
    # without a noise image the test is off, whatever noise_sigmas says
    assert np.array_equal(detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams()), plain)
    with pytest.raises(InputError, match="noise_std_m"):
        detect_jump_edges(depth, K_CAMCUBE, None, JumpEdgeParams(), est[:10])
