"""The fusion's cheaper building blocks give exactly what the NumPy/SciPy calls they replace give."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from plantnbv.common.geometry import cross3
from plantnbv.planner import fusion
from plantnbv.planner.segmentation import planes_from_moments


def _reference_moments(p):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    sums = [x, y, z, x * x, x * y, x * z, y * y, y * z, z * z]
    return np.array([len(p)] + [s.sum() for s in sums])


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 127, 128, 129, 1000, 8192, 9001])
def test_moments_are_the_per_column_sums_bit_for_bit(n):
    p = np.random.default_rng(n).normal(0.3, 0.05, (n, 3))
    assert np.array_equal(fusion._moments(p), _reference_moments(p))


def test_set_operations_equal_numpys():
    rng = np.random.default_rng(1)
    for size in (0, 1, 2, 50, 3000):
        keys = rng.integers(-500, 500, size).astype(np.int64) * 2097153
        u = fusion._unique_sorted(keys)
        assert np.array_equal(u, np.unique(keys)) and u.dtype == np.int64
        other = np.unique(rng.integers(-500, 500, 200).astype(np.int64) * 2097153)
        assert np.array_equal(fusion._union_sorted(other, u), np.union1d(other, u))
        found = fusion._found_in(other, u)
        assert found.sum() == len(np.intersect1d(u, other, assume_unique=True))


def test_cross_and_dots_equal_numpys():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(cross3(x, y), np.cross(x, y))
        assert np.array_equal(cross3(x, [1.0, 0.0, 0.0]), np.cross(x, [1.0, 0.0, 0.0]))
    assert np.array_equal(fusion._row_dots(a, b), [x @ y for x, y in zip(a, b, strict=True)])
    outer = fusion._outer_dots(a[:40], b[:15])
    assert np.array_equal(outer, [[x @ y for x in a[:40]] for y in b[:15]])


def test_batched_planes_equal_one_by_one():
    rng = np.random.default_rng(3)
    m = np.array(
        [
            _reference_moments(rng.normal(0.3, [0.05, 0.04, 0.002], (50 + 7 * k, 3)))
            for k in range(9)
        ]
    )
    batch = planes_from_moments(m)
    for k in range(len(m)):
        one = planes_from_moments(m[k][None])
        assert all(np.array_equal(b[k], o[0]) for b, o in zip(batch, one, strict=True))


def test_median_equals_numpys():
    rng = np.random.default_rng(4)
    for n in range(1, 120):
        x = rng.random(n)
        assert fusion._median(x) == float(np.median(x))


def test_spacing_bounds_bound_the_spacing_and_the_boxes_are_exact():
    rng = np.random.default_rng(5)
    pts = []
    for n in (1, 2, 3, 49, 50, 99, 100, 101, 700, 2500):
        x, y = np.meshgrid(np.arange(40) * 0.0013, np.arange(-(-n // 40)) * 0.0013)
        grid = np.stack([x.ravel(), y.ravel(), 0.3 + 0.002 * x.ravel() ** 2], axis=1)[:n]
        pts.append(grid + rng.normal(0.0, 0.0003, grid.shape))
    lo, hi, bound = fusion._boxes_and_spacing_bounds(pts, 50)
    for q, lo_k, hi_k, b in zip(pts, lo, hi, bound, strict=True):
        assert np.array_equal(lo_k, q.min(axis=0)) and np.array_equal(hi_k, q.max(axis=0))
        exact = fusion.point_spacing_m(q, 50, cKDTree(q) if len(q) else None)
        assert exact <= b
        assert b == pytest.approx(fusion._spacing_bound_m(q, 50), rel=1e-12)
