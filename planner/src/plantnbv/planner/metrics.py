"""Segmentation metrics against ground truth: the CVPPP leaf-segmentation measures.

Symmetric Best Dice and Difference in Count as defined for the CVPPP leaf segmentation
challenge (Scharr et al., "Leaf segmentation in plant phenotyping: a collation study", Machine
Vision and Applications 27, 2016, Sec. 3.2):
``Dice(a, b) = 2|a ∩ b| / (|a| + |b|)``, ``BD(L^a, L^b) = 1/M Σ_i max_j Dice(L^a_i, L^b_j)``,
``SBD = min(BD(L^ar, L^gt), BD(L^gt, L^ar))``, ``DiC = #L^ar − #L^gt``.
"""

from __future__ import annotations

import numpy as np


def _overlaps(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(a).ravel().astype(np.int64)
    b = np.asarray(b).ravel().astype(np.int64)
    ua, ia = np.unique(a, return_inverse=True)
    ub, ib = np.unique(b, return_inverse=True)
    inter = np.zeros((len(ua), len(ub)))
    np.add.at(inter, (ia, ib), 1.0)
    keep_a, keep_b = ua > 0, ub > 0
    return inter[np.ix_(keep_a, keep_b)], np.bincount(ia)[keep_a], np.bincount(ib)[keep_b]


def best_dice(a: np.ndarray, b: np.ndarray) -> float:
    """BD(a, b): mean over the objects of ``a`` of their best Dice with an object of ``b``."""
    inter, na, nb = _overlaps(a, b)
    if len(na) == 0:
        return 1.0 if len(nb) == 0 else 0.0
    if len(nb) == 0:
        return 0.0
    dice = 2.0 * inter / (na[:, None] + nb[None, :])
    return float(dice.max(axis=1).mean())


def symmetric_best_dice(labels: np.ndarray, gt: np.ndarray) -> float:
    """SBD of a label image against ground truth (0 = background in both)."""
    return min(best_dice(labels, gt), best_dice(gt, labels))


def difference_in_count(labels: np.ndarray, gt: np.ndarray) -> int:
    """DiC: number of objects in ``labels`` minus in ``gt`` (0 = background)."""
    return int(len(np.unique(labels[labels > 0])) - len(np.unique(gt[gt > 0])))


def match_to_truth(labels: np.ndarray, gt: np.ndarray) -> dict[int, int]:
    """Each segment's ground-truth leaf of largest overlap ``{label: gt_id}``."""
    inter, _, _ = _overlaps(labels, gt)
    la = np.unique(labels[labels > 0])
    lb = np.unique(gt[gt > 0])
    if len(la) == 0 or len(lb) == 0:
        return {}
    return {int(la[i]): int(lb[int(np.argmax(inter[i]))]) for i in range(len(la))}
