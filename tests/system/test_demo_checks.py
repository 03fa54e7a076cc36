"""The demo's ambiguity verdict: the merged pair told apart in any planned view."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from plantnbv.system.demo_checks import SceneLog, _ambiguity_check

GT = np.zeros((40, 40), np.int32)
GT[5:35, 5:20] = 3
GT[5:35, 20:35] = 7  # the two ground-truth leaves of the merged pair


def _world():
    renderer = SimpleNamespace(render=lambda T, seed, noise: SimpleNamespace(gt_leaf_id=GT))
    return SimpleNamespace(merged_leaf_ids=(3, 7), renderer=renderer)


def _log(label_images):
    segs = [(SimpleNamespace(labels=lab), None) for lab in label_images]
    return SceneLog("ambiguity", segs=segs)


MERGED = np.where(GT > 0, 1, 0)
SPLIT = np.where(GT == 3, 1, np.where(GT == 7, 2, 0))


def test_split_after_a_move_passes_and_names_the_view():
    check, split_at = _ambiguity_check(_log([MERGED, SPLIT]), _world(), [np.eye(4)] * 2)
    assert check.ok and split_at == 1
    assert "merged at the start view: True" in check.detail and "view 1" in check.detail


def test_split_at_the_start_view_by_the_curtain_passes():
    check, split_at = _ambiguity_check(_log([SPLIT, SPLIT]), _world(), [np.eye(4)] * 2)
    assert check.ok and split_at == 0
    assert "start view by the jump-edge curtain" in check.detail


def test_never_split_fails():
    check, split_at = _ambiguity_check(_log([MERGED, MERGED, MERGED]), _world(), [np.eye(4)] * 3)
    assert not check.ok and split_at is None
    assert "never split" in check.detail
