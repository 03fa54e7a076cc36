"""One leaf cut into several planes is one fused leaf; two touching leaves that differ stay two."""

from __future__ import annotations

import numpy as np

from plantnbv.planner.config import FusionParams
from plantnbv.planner.fusion import (
    FusedModel,
    SegmentObservation,
    group_continuous,
    surfaces_continue,
)

NOISE_M = 0.001  # depth noise of the simulated ToF at the working distance
STEP_M = 0.0013  # point spacing at the working distance


def _grid(x0, x1, y0=-0.015, y1=0.015):
    x, y = np.meshgrid(np.arange(x0, x1, STEP_M), np.arange(y0, y1, STEP_M))
    return x.ravel(), y.ravel()


def _noisy(rng, x, y, z):
    return np.stack([x, y, 0.3 + z + rng.normal(0.0, NOISE_M, x.size)], axis=1)


def _cupped_halves(rng, radius_m=0.04):
    """A blade bent about the y axis (radius ``radius_m``), cut at x = 0 into two halves."""
    out = []
    for x0, x1 in ((-0.025, 0.0), (0.0, 0.025)):
        x, y = _grid(x0, x1)
        out.append(_noisy(rng, x, y, radius_m - np.sqrt(radius_m**2 - x**2)))
    return out


def _creased_pair(rng, angle_deg=50.0):
    """Two flat blades meeting along x = 0 at ``angle_deg`` (a crease, not a curve)."""
    t = np.tan(np.radians(angle_deg) / 2)
    out = []
    for x0, x1 in ((-0.025, 0.0), (0.0, 0.025)):
        x, y = _grid(x0, x1)
        out.append(_noisy(rng, x, y, np.abs(x) * t))
    return out


def _stepped_pair(rng, step_m=0.004):
    """Two parallel blades side by side in the image, the second ``step_m`` further away."""
    xa, ya = _grid(-0.025, 0.0)
    xb, yb = _grid(0.0, 0.025)
    return [_noisy(rng, xa, ya, 0.0 * xa), _noisy(rng, xb, yb, np.full(xb.size, step_m))]


def _obs(lid, pts):
    q = pts - pts.mean(0)
    n = np.linalg.eigh(q.T @ q)[1][:, 0]
    n = n if n[2] < 0 else -n  # towards the camera at the origin
    c = pts.mean(0)
    return SegmentObservation(lid, n, float(-n @ c), c, pts)


def test_a_curved_blade_cut_in_two_continues_across_the_cut():
    rng = np.random.default_rng(3)
    hits = [surfaces_continue(*_cupped_halves(rng), FusionParams()) for _ in range(10)]
    assert sum(hits) >= 9


def test_a_crease_between_two_leaves_is_a_break():
    rng = np.random.default_rng(4)
    hits = [surfaces_continue(*_creased_pair(rng), FusionParams()) for _ in range(10)]
    assert sum(hits) <= 1


def test_a_depth_step_between_two_leaves_is_a_break():
    rng = np.random.default_rng(5)
    hits = [surfaces_continue(*_stepped_pair(rng), FusionParams()) for _ in range(10)]
    assert sum(hits) == 0


def test_patches_apart_do_not_touch():
    rng = np.random.default_rng(6)
    a, b = _cupped_halves(rng)
    assert not surfaces_continue(a, b + [0.01, 0.0, 0.0], FusionParams())


def test_the_fused_model_counts_a_curved_blade_once_and_two_creased_leaves_twice():
    rng = np.random.default_rng(7)
    fm = FusedModel()
    a, b = _cupped_halves(rng)
    ids = fm.integrate([_obs(1, a), _obs(2, b)])
    assert ids[1] == ids[2] and fm.leaf_count == 1
    fm2 = FusedModel()
    c, d = _creased_pair(rng)
    ids2 = fm2.integrate([_obs(1, c), _obs(2, d)])
    assert ids2[1] != ids2[2] and fm2.leaf_count == 2


def test_the_curved_blade_seen_again_stays_one_leaf():
    rng = np.random.default_rng(8)
    fm = FusedModel()
    a, b = _cupped_halves(rng)
    first = fm.integrate([_obs(1, a), _obs(2, b)])
    a2, b2 = _cupped_halves(rng)  # a second view of the same blade, fresh noise
    again = fm.integrate([_obs(5, a2), _obs(6, b2)])
    assert again[5] == again[6] == first[1] and fm.leaf_count == 1


def test_continuity_off_keeps_the_segments_apart():
    rng = np.random.default_rng(9)
    fm = FusedModel(FusionParams(continuity_alpha=0.0))
    a, b = _cupped_halves(rng)
    ids = fm.integrate([_obs(1, a), _obs(2, b)])
    assert ids[1] != ids[2]


def _cupped_thirds(rng, radius_m=0.04):
    """The bent blade of :func:`_cupped_halves` cut into three pieces along x."""
    out = []
    for x0, x1 in ((-0.03, -0.01), (-0.01, 0.01), (0.01, 0.03)):
        x, y = _grid(x0, x1)
        out.append(_noisy(rng, x, y, radius_m - np.sqrt(radius_m**2 - x**2)))
    return out


def test_a_curtain_between_two_segments_keeps_them_apart():
    rng = np.random.default_rng(10)
    a, b = _cupped_halves(rng)
    obs = [_obs(1, a), _obs(2, b)]
    assert group_continuous(obs, FusionParams()) == [[0, 1]]
    assert sorted(group_continuous(obs, FusionParams(), separated=[(2, 1)])) == [[0], [1]]
    fm = FusedModel()
    ids = fm.integrate(obs, separated=[(1, 2)])
    assert ids[1] != ids[2] and fm.leaf_count == 2


def test_a_curtain_is_not_bridged_through_a_third_segment():
    rng = np.random.default_rng(11)
    obs = [_obs(lid, p) for lid, p in zip((1, 2, 3), _cupped_thirds(rng), strict=True)]
    assert group_continuous(obs, FusionParams()) == [[0, 1, 2]]
    groups = group_continuous(obs, FusionParams(), separated=[(1, 3)])
    where = {i: k for k, g in enumerate(groups) for i in g}
    assert where[0] != where[2] and sorted(i for g in groups for i in g) == [0, 1, 2]
    # Pairs naming leaves the view does not hold are ignored.
    assert group_continuous(obs, FusionParams(), separated=[(1, 9), (4, 4)]) == [[0, 1, 2]]
