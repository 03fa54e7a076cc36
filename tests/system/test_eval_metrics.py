"""The CVPPP segmentation scores and the disambiguation test on hand-built label images."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plantnbv.system.errors import LoopError
from plantnbv.system.metrics import (
    normal_angle_deg,
    pair_resolved,
    relative_gain,
    segmentation_score,
)


def test_sbd_hand_computed():
    gt = np.zeros((4, 8), int)
    gt[:, :4] = 1  # 16 px
    gt[:, 4:] = 2  # 16 px
    pred = np.zeros_like(gt)
    pred[:, :6] = 7  # 24 px: covers all of 1 and half of 2
    s = segmentation_score(gt, pred)
    d11 = 2 * 16 / (16 + 24)  # gt 1 vs pred 7
    d21 = 2 * 8 / (16 + 24)  # gt 2 vs pred 7
    assert s.bd_gt_pred == pytest.approx((d11 + d21) / 2)
    assert s.bd_pred_gt == pytest.approx(d11)
    assert s.sbd == pytest.approx(min(d11, (d11 + d21) / 2))
    assert s.dic == -1 and s.abs_dic == 1


def test_sbd_perfect_and_empty():
    gt = np.zeros((10, 10), int)
    gt[2:5, 2:5] = 3
    gt[6:9, 6:9] = 4
    pred = np.where(gt == 3, 11, np.where(gt == 4, 12, 0))
    assert segmentation_score(gt, pred).sbd == pytest.approx(1.0)
    assert segmentation_score(gt, np.zeros_like(gt)).sbd == 0.0
    z = np.zeros((5, 5), int)
    assert segmentation_score(z, z).sbd == 1.0


def test_min_gt_pixels_ignores_tiny_leaves():
    gt = np.zeros((10, 10), int)
    gt[:5] = 1
    gt[9, 9] = 2  # one pixel
    pred = np.where(gt == 1, 5, 0)
    assert segmentation_score(gt, pred).sbd < 0.75
    assert segmentation_score(gt, pred, min_gt_pixels=2).sbd == pytest.approx(1.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sbd_properties(seed):
    rng = np.random.default_rng(seed)
    gt = rng.integers(0, 4, (12, 12))
    pred = rng.integers(0, 5, (12, 12))
    s = segmentation_score(gt, pred)
    assert 0.0 <= s.sbd <= 1.0
    # symmetric in its arguments, invariant to relabelling
    assert segmentation_score(pred, gt).sbd == pytest.approx(s.sbd)
    perm = np.array([0, 9, 3, 8, 2])
    assert segmentation_score(gt, perm[pred]).sbd == pytest.approx(s.sbd)
    assert segmentation_score(gt, gt).sbd == pytest.approx(1.0)


def test_pair_resolved():
    gt = np.zeros((10, 20), int)
    gt[:, :10] = 1
    gt[:, 10:] = 2
    merged = np.where(gt > 0, 1, 0)
    split = gt.copy()
    assert not pair_resolved(gt, merged, (1, 2))
    assert pair_resolved(gt, split, (1, 2))
    # split in the view but both mapped to one fused leaf: not resolved
    assert not pair_resolved(gt, split, (1, 2), label_to_track={1: 5, 2: 5})
    assert pair_resolved(gt, split, (1, 2), label_to_track={1: 5, 2: 6})
    # one leaf not seen: not resolved
    assert not pair_resolved(gt, np.where(gt == 1, 1, 0), (1, 2))


def test_normal_angle_and_gain():
    assert normal_angle_deg([0, 0, 1], [0, 0, -1]) == pytest.approx(0.0)
    assert normal_angle_deg([0, 0, 1], [1, 0, 0]) == pytest.approx(90.0)
    with pytest.raises(LoopError):
        normal_angle_deg([0, 0, 0], [1, 0, 0])
    assert relative_gain(3.0, 2.0) == pytest.approx(0.5)
    assert relative_gain(0.0, 0.0) == 0.0


def test_shape_mismatch_is_a_clear_error():
    with pytest.raises(LoopError, match="equal"):
        segmentation_score(np.zeros((3, 3)), np.zeros((3, 4)))
