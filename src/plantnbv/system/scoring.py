"""Scores of one loop run against the simulator's ground truth (docs/evaluation.md defines them).

Definitions (all from ground truth, never from the planner's own estimate of itself):

* **views** — frames taken for the plant, the start view included; **moves** = views − 1.
* **observed area of a leaf after k moves** — the union over views 0..k of the leaf's visible
  surface samples (the simulator's fixed samples on each leaf, occlusion by everything in the
  scene and the field of view taken into account) times the area each sample stands for. A run
  that stopped before k moves keeps its last union.
* **area gain** — ``(A_k − A_0) / A_0`` for the target leaf (the one hidden at the start).
* **resolved within k** — the merged pair is told apart (:func:`plantnbv.system.metrics.pair_resolved`)
  in at least one of the views 0..k. ``k = 0`` is the start view.
* **leaf count error** — ``|fused leaves − observable leaves|`` after the loop; a leaf is
  observable when it covers at least ``min_leaf_pixels`` pixels (the planner's minimum leaf size)
  in at least one of the views taken.
* **SBD** — CVPPP symmetric best Dice of the last view's labels against the ground-truth leaf ids,
  mixed pixels excluded, leaves under ``min_leaf_pixels`` ignored; "last view" is the last view
  that shows some leaf of the plant with ``min_leaf_pixels`` (a view of nothing scores nothing:
  it neither helps nor hides the segmentation of the views before it). Pose errors use the same
  view.
* **pose error** — per leaf of the last view matched to a ground-truth leaf by its dominant label:
  the angle between the planner's plane normal and the true normal [deg] and the distance of the
  planner's centroid to the true leaf centroid [mm]; averaged over the matched leaves.
* **joint travel** — Σ over moves of Σ_j |Δq_j| along the executed trajectory [rad].
"""

from __future__ import annotations

import math

import numpy as np

from plantnbv.system.loop import LoopRun, _attr
from plantnbv.system.metrics import (
    dominant_labels,
    normal_angle_deg,
    pair_resolved,
    relative_gain,
    segmentation_score,
)

K_MAX = 3
MIN_LEAF_PIXELS = 60


def _truth_vec(truth, *names):
    v = _attr(truth, *names)
    return None if v is None else np.asarray(v, dtype=np.float64).ravel()


def resolved_in_view(run: LoopRun, j: int) -> bool:
    """The merged pair told apart in view ``j`` (False when the plant has no merged pair)."""
    if len(run.merged_leaf_ids) != 2:
        return False
    v = run.views[j]
    return pair_resolved(
        v.gt_leaf_id, v.labels, run.merged_leaf_ids, label_to_track=v.label_to_track or None
    )


def observable_leaves(run: LoopRun, min_pixels: int = MIN_LEAF_PIXELS) -> set[int]:
    out: set[int] = set()
    ids = set(run.leaf_ids)
    for v in run.views:
        lab, cnt = np.unique(v.gt_leaf_id[v.gt_leaf_id > 0], return_counts=True)
        out.update(
            int(i) for i, c in zip(lab, cnt, strict=True) if c >= min_pixels and int(i) in ids
        )
    return out


def last_view_with_leaves(run: LoopRun, min_pixels: int = MIN_LEAF_PIXELS) -> int:
    """Index of the last view in which some leaf of the plant covers ``min_pixels`` (−1: none)."""
    ids = np.asarray(run.leaf_ids)
    for j in range(run.n_views - 1, -1, -1):
        g = run.views[j].gt_leaf_id
        _, cnt = np.unique(g[np.isin(g, ids)], return_counts=True)
        if cnt.size and cnt.max() >= min_pixels:
            return j
    return -1


def pose_errors(run: LoopRun, view_index: int = -1) -> tuple[float, float, int]:
    """Mean normal error [deg], mean centroid error [mm] and matched leaves, in one view."""
    if not run.views:
        return math.nan, math.nan, 0
    v = run.views[view_index]
    by_id = {int(_attr(lf, "id")): lf for lf in v.leaves}
    dom = dominant_labels(v.gt_leaf_id, v.labels, [i for i in run.leaf_ids], MIN_LEAF_PIXELS)
    n_err, c_err = [], []
    for lid, label in dom.items():
        if label == 0 or label not in by_id or lid not in run.truth:
            continue
        lf, tr = by_id[label], run.truth[lid]
        n_true = _truth_vec(tr, "normal", "normal_world")
        c_true = _truth_vec(tr, "centroid_world", "centroid_m", "centroid")
        n_est = np.asarray(_attr(lf, "normal"), dtype=np.float64)
        c_est = np.asarray(_attr(lf, "centroid_m", "centroid"), dtype=np.float64)
        if n_true is not None:
            n_err.append(normal_angle_deg(n_est, n_true))
        if c_true is not None:
            c_err.append(1e3 * float(np.linalg.norm(c_est - c_true)))
    n = max(len(n_err), len(c_err))
    mean = lambda xs: float(np.mean(xs)) if xs else math.nan  # noqa: E731
    return mean(n_err), mean(c_err), n


def score_run(run: LoopRun) -> dict:
    """Every metric of one run as a flat dict (JSON-able; NaN where undefined)."""
    out: dict = {
        "scene": run.scene_kind,
        "seed": run.seed,
        "plant": run.plant_index,
        "strategy": run.strategy,
        "views": run.n_views,
        "moves": max(0, run.n_views - 1),
        "stop_reason": run.stop_reason,
        "refused_moves": run.refused_moves,
    }
    if not run.views:
        return out
    tgt = run.target_leaf_id
    if tgt >= 0:
        a0 = run.observed_area_m2(tgt, 0)
        true_area = _attr(run.truth.get(tgt), "area_m2", "area")
        out["target_area_start_cm2"] = a0 * 1e4
        for k in range(1, K_MAX + 1):
            out[f"target_gain_{k}"] = relative_gain(run.observed_area_m2(tgt, k), a0)
        a_end = run.observed_area_m2(tgt)
        out["target_area_end_cm2"] = a_end * 1e4
        out["target_gain"] = relative_gain(a_end, a0)
        if true_area:
            out["target_share_start"] = a0 / float(true_area)
            out["target_share_end"] = a_end / float(true_area)
        for k in range(1, K_MAX + 1):
            out[f"target_gain_abs_{k}_cm2"] = (run.observed_area_m2(tgt, k) - a0) * 1e4
        out["target_gain_abs_cm2"] = (a_end - a0) * 1e4
    # the whole plant: Σ over its leaves of the observed union
    p0 = sum(run.observed_area_m2(lid, 0) for lid in run.leaf_ids)
    p_end = sum(run.observed_area_m2(lid) for lid in run.leaf_ids)
    out["plant_area_start_cm2"] = p0 * 1e4
    out["plant_area_end_cm2"] = p_end * 1e4
    out["plant_gain"] = relative_gain(p_end, p0)
    for k in range(1, K_MAX + 1):
        pk = sum(run.observed_area_m2(lid, k) for lid in run.leaf_ids)
        out[f"plant_gain_{k}"] = relative_gain(pk, p0)
    if len(run.merged_leaf_ids) == 2:
        res = [resolved_in_view(run, j) for j in range(run.n_views)]
        for k in range(0, K_MAX + 1):
            out[f"resolved_{k}"] = bool(any(res[: k + 1]))
        out["resolved"] = bool(any(res))
    obs = observable_leaves(run)
    last = run.views[-1]
    n_model = last.n_fused
    out["leaves_true"] = len(obs)
    out["leaves_model"] = n_model
    out["count_error"] = abs(n_model - len(obs))
    j = last_view_with_leaves(run)
    sv = run.views[j] if j >= 0 else last
    s_last = segmentation_score(sv.gt_leaf_id, sv.labels, ~sv.gt_mixed, MIN_LEAF_PIXELS)
    first = run.views[0]
    s_first = segmentation_score(first.gt_leaf_id, first.labels, ~first.gt_mixed, MIN_LEAF_PIXELS)
    out["sbd_start"] = s_first.sbd
    out["sbd"] = s_last.sbd
    out["abs_dic"] = s_last.abs_dic
    ne, ce, nm = pose_errors(run, j if j >= 0 else -1)
    out["normal_err_deg"] = ne
    out["centroid_err_mm"] = ce
    out["pose_matched"] = nm
    out["plan_ms"] = 1e3 * float(np.mean([v.plan_time_s for v in run.views]))
    out["filter_ms"] = 1e3 * float(np.mean([v.filter_time_s for v in run.views]))
    out["render_ms"] = 1e3 * float(np.mean([v.render_time_s for v in run.views]))
    moves = [v.move for v in run.views if v.move is not None]
    out["joint_travel_rad"] = float(sum(m.joint_travel_rad for m in moves))
    out["arm_plan_ms"] = 1e3 * float(np.mean([m.plan_time_s for m in moves])) if moves else math.nan
    out["motion_s"] = float(sum(m.duration_s for m in moves))
    return out
