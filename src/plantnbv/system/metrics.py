"""Metrics of the closed loop against the simulator's ground truth (pure functions).

Segmentation: the CVPPP leaf-segmentation measures of Scharr et al., "Leaf segmentation in plant
phenotyping: a collation study", Machine Vision and Applications 27:585–606, 2016, Sec. 3.3:

* ``Dice(A, B) = 2|A ∩ B| / (|A| + |B|)``;
* best Dice ``BD(Lᵃ, Lᵇ) = 1/M Σᵢ maxⱼ Dice(Lᵃᵢ, Lᵇⱼ)`` over the M leaves of ``Lᵃ``;
* symmetric best Dice ``SBD = min(BD(Lᵃʳ, Lᵍᵗ), BD(Lᵍᵗ, Lᵃʳ))``;
* difference in count ``DiC = #Lᵃʳ − #Lᵍᵗ`` and its absolute value ``|DiC|``.

All are computed from one contingency table of (ground-truth id, predicted label) pixel counts,
so one pass over the image gives every Dice coefficient.

Disambiguation (our definition, docs/evaluation.md): two ground-truth leaves ``a`` and ``b`` that
a plane fit merged are *resolved* in a view when each has a *dominant* planner label — the label
that covers the largest share of its labelled pixels, and at least ``min_share`` of them and
``min_pixels`` pixels — and the two dominant labels differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plantnbv.system.errors import LoopError


def _check_pair(gt: np.ndarray, pred: np.ndarray, mask: np.ndarray | None):
    gt = np.asarray(gt)
    pred = np.asarray(pred)
    if gt.shape != pred.shape or gt.ndim != 2:
        raise LoopError(
            f"label images must be equal (H, W) arrays, got {gt.shape} and {pred.shape}"
        )
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != gt.shape:
            raise LoopError(f"mask shape {mask.shape} does not match the labels {gt.shape}")
    return gt, pred, mask


def contingency(
    gt: np.ndarray, pred: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel counts of every (ground-truth leaf, predicted leaf) pair.

    Args:
        gt: (H, W) integer ground-truth leaf id, 0 = no leaf.
        pred: (H, W) integer predicted label, 0 = none.
        mask: optional (H, W) bool, pixels to count (default: all).

    Returns:
        ``(gt_ids, pred_ids, table)`` with the non-zero ids present (sorted) and
        ``table[i, j]`` = pixels with ``gt == gt_ids[i]`` and ``pred == pred_ids[j]``; the
        table has an extra last row and column for label 0, so row/column sums are the sizes.
    """
    gt, pred, mask = _check_pair(gt, pred, mask)
    g = gt.ravel().astype(np.int64)
    p = pred.ravel().astype(np.int64)
    if mask is not None:
        sel = mask.ravel()
        g, p = g[sel], p[sel]
    gt_ids = np.unique(g[g > 0])
    pred_ids = np.unique(p[p > 0])
    gi = np.where(g > 0, np.searchsorted(gt_ids, g), len(gt_ids))
    pi = np.where(p > 0, np.searchsorted(pred_ids, p), len(pred_ids))
    n_g, n_p = len(gt_ids) + 1, len(pred_ids) + 1
    table = np.bincount(gi * n_p + pi, minlength=n_g * n_p).reshape(n_g, n_p)
    return gt_ids, pred_ids, table


def dice_matrix(table: np.ndarray) -> np.ndarray:
    """Dice coefficient of every (gt, pred) leaf pair from a :func:`contingency` table."""
    inter = table[:-1, :-1].astype(np.float64)
    size_g = table[:-1, :].sum(axis=1).astype(np.float64)
    size_p = table[:, :-1].sum(axis=0).astype(np.float64)
    denom = size_g[:, None] + size_p[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(denom > 0, 2.0 * inter / denom, 0.0)
    return d


@dataclass(frozen=True)
class SegmentationScore:
    """CVPPP scores of one segmentation (Scharr et al. 2016).

    Attributes:
        sbd: symmetric best Dice in [0, 1] (1 = perfect).
        bd_pred_gt: best Dice of the predicted leaves against the ground truth.
        bd_gt_pred: best Dice of the ground-truth leaves against the prediction.
        dic: difference in count, predicted minus ground truth.
        n_gt: ground-truth leaves counted.
        n_pred: predicted leaves.
    """

    sbd: float
    bd_pred_gt: float
    bd_gt_pred: float
    dic: int
    n_gt: int
    n_pred: int

    @property
    def abs_dic(self) -> int:
        return abs(self.dic)


def segmentation_score(
    gt: np.ndarray, pred: np.ndarray, mask: np.ndarray | None = None, min_gt_pixels: int = 1
) -> SegmentationScore:
    """SBD, best Dice both ways and DiC of a predicted leaf labelling.

    Args:
        gt: (H, W) ground-truth leaf ids (0 = none).
        pred: (H, W) predicted labels (0 = none).
        mask: pixels to score (e.g. everything but the ground truth's mixed pixels).
        min_gt_pixels: ground-truth leaves with fewer pixels in the mask are ignored (their
            pixels count as background); 1 keeps every leaf, as in CVPPP.

    Returns:
        :class:`SegmentationScore`. Empty ground truth and prediction score 1; one empty side
        scores 0.
    """
    gt, pred, mask = _check_pair(gt, pred, mask)
    if min_gt_pixels > 1:
        ids, counts = np.unique(gt[mask] if mask is not None else gt, return_counts=True)
        small = ids[(ids > 0) & (counts < min_gt_pixels)]
        if small.size:
            gt = np.where(np.isin(gt, small), 0, gt)
    gt_ids, pred_ids, table = contingency(gt, pred, mask)
    n_g, n_p = len(gt_ids), len(pred_ids)
    if n_g == 0 and n_p == 0:
        return SegmentationScore(1.0, 1.0, 1.0, 0, 0, 0)
    if n_g == 0 or n_p == 0:
        return SegmentationScore(0.0, 0.0, 0.0, n_p - n_g, n_g, n_p)
    d = dice_matrix(table)
    bd_gt_pred = float(d.max(axis=1).mean())
    bd_pred_gt = float(d.max(axis=0).mean())
    return SegmentationScore(
        min(bd_gt_pred, bd_pred_gt), bd_pred_gt, bd_gt_pred, n_p - n_g, n_g, n_p
    )


def dominant_labels(
    gt: np.ndarray,
    pred: np.ndarray,
    leaf_ids,
    min_pixels: int = 20,
    min_share: float = 0.5,
) -> dict[int, int]:
    """The planner label that stands for each ground-truth leaf in one view.

    Args:
        gt: (H, W) ground-truth leaf ids.
        pred: (H, W) planner labels (0 = none).
        leaf_ids: the ground-truth leaves of interest.
        min_pixels: the dominant label must cover at least this many of the leaf's pixels.
        min_share: ... and at least this share of the leaf's *labelled* pixels.

    Returns:
        ``{leaf_id: label}``, label 0 when the leaf has no dominant label in this view.
    """
    gt = np.asarray(gt)
    pred = np.asarray(pred)
    out: dict[int, int] = {}
    for lid in leaf_ids:
        sel = pred[(gt == lid) & (pred > 0)]
        if sel.size == 0:
            out[int(lid)] = 0
            continue
        labels, counts = np.unique(sel, return_counts=True)
        k = int(np.argmax(counts))
        ok = counts[k] >= min_pixels and counts[k] >= min_share * sel.size
        out[int(lid)] = int(labels[k]) if ok else 0
    return out


def pair_resolved(
    gt: np.ndarray,
    pred: np.ndarray,
    pair: tuple[int, int],
    min_pixels: int = 20,
    min_share: float = 0.5,
    label_to_track: dict[int, int] | None = None,
) -> bool:
    """Whether two merged ground-truth leaves are told apart by the planner in one view.

    Args:
        gt: (H, W) ground-truth leaf ids of the view.
        pred: (H, W) planner labels of the view.
        pair: the two ground-truth leaf ids the start view merged.
        min_pixels, min_share: see :func:`dominant_labels`.
        label_to_track: optional map from a view's label to the fused model's leaf (track) id:
            then the two leaves must map to different fused leaves.

    Returns:
        True when both leaves have a dominant label and the labels (tracks) differ.
    """
    dom = dominant_labels(gt, pred, pair, min_pixels, min_share)
    a, b = dom[int(pair[0])], dom[int(pair[1])]
    if a == 0 or b == 0:
        return False
    if label_to_track is not None:
        ta, tb = label_to_track.get(a, -1), label_to_track.get(b, -1)
        if ta >= 0 and tb >= 0:
            return ta != tb
    return a != b


def normal_angle_deg(n_a, n_b) -> float:
    """Angle between two plane normals in degrees, orientation ignored (0..90)."""
    a = np.asarray(n_a, dtype=np.float64)
    b = np.asarray(n_b, dtype=np.float64)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        raise LoopError(f"normals must be non-zero, got {a.tolist()} and {b.tolist()}")
    c = abs(float(a @ b)) / (na * nb)
    return math.degrees(math.acos(min(1.0, c)))


def relative_gain(after: float, before: float) -> float:
    """``(after − before) / before``; ``inf`` when nothing was seen before but something after."""
    if before > 0:
        return (after - before) / before
    return math.inf if after > 0 else 0.0


def nearest_distance_m(
    queries_m: np.ndarray, points_m: np.ndarray, chunk: int = 200_000
) -> np.ndarray:
    """Euclidean distance from each query point to the nearest of ``points_m`` (brute force).

    Uses ``|p − q|² = |p|² + |q|² − 2 p·q`` in chunks of ``points_m``, so a few dozen queries
    against millions of surface samples stay one matrix product per chunk.

    Args:
        queries_m: (M, 3) points [m].
        points_m: (N, 3) points [m].
        chunk: points per block.

    Returns:
        (M,) distances [m]; ``inf`` for every query when ``points_m`` is empty.
    """
    q = np.asarray(queries_m, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    best = np.full(len(q), np.inf)
    if len(q) == 0 or len(p) == 0:
        return best
    qq = (q * q).sum(axis=1)
    for i in range(0, len(p), chunk):
        b = p[i : i + chunk]
        d2 = (b * b).sum(axis=1)[:, None] + qq[None, :] - 2.0 * (b @ q.T)
        np.minimum(best, d2.min(axis=0), out=best)
    return np.sqrt(np.maximum(best, 0.0))


def coverage_curve(
    visible_per_view: list[dict[int, np.ndarray]],
    sample_area_m2: dict[int, float],
    true_area_m2: float,
) -> list[float]:
    """Share of a plant's surface seen so far, after each view (union over the views).

    Args:
        visible_per_view: per view, per leaf id, which of the leaf's fixed surface samples are
            visible (the renderer's ``visible_samples``).
        sample_area_m2: per leaf id, the area one of its samples stands for [m²].
        true_area_m2: the plant's true leaf area [m²] (the denominator).

    Returns:
        One share in [0, 1] per view, non-decreasing; element k is the union of views 0..k.
    """
    if not true_area_m2 > 0:
        raise LoopError(f"true_area_m2={true_area_m2!r}: expected > 0")
    union: dict[int, np.ndarray] = {}
    out: list[float] = []
    for vis in visible_per_view:
        for lid, m in vis.items():
            m = np.asarray(m, dtype=bool)
            union[lid] = m.copy() if lid not in union else (union[lid] | m)
        seen = sum(float(m.sum()) * sample_area_m2.get(lid, 0.0) for lid, m in union.items())
        out.append(seen / true_area_m2)
    return out
