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
* **coverage after k moves** — the plant's surface seen so far: Σ over its leaves of the observed
  area (above) divided by the plant's true leaf area. **Coverage added by a move** is the
  difference across it (``coverage_added_1``: the first move, from the start view every strategy
  shares; ``coverage_added_m{k}``: move k, counted only when made).
* **target leaves** — the scene's hidden leaf where it names one (``occlusion``); otherwise the
  ground-truth leaves under the planner labels of the region its first goal serves (the leaves
  of each label's majority). **Target revealed area** after k moves is their observed area gained
  since the start view [cm²].
* **goal clearance** — for each executed move, the distance from the reached camera centre to the
  nearest ground-truth leaf surface of the scene (``foliage``) and to the nearest surface observed
  before the move (``observed``: the samples seen in the views so far); the path clearance is the
  same minimum along the executed trajectory. A goal closer than 5 cm is flagged.
* **feasibility** — per run, the poses the strategy asked for, how many the arm bridge's check
  called reachable, how many it refused, and how many it executed.
* **relative count error** — ``|fused leaves − observable leaves| / observable leaves``.
"""

from __future__ import annotations

import math

import numpy as np

from plantnbv.system.loop import LoopRun
from plantnbv.system.metrics import (
    coverage_curve,
    dominant_labels,
    nearest_distance_m,
    normal_angle_deg,
    pair_resolved,
    relative_gain,
    segmentation_score,
)

K_MAX = 3
MIN_LEAF_PIXELS = 60
CLEARANCE_FLAG_M = 0.05  # a goal closer than this to foliage is flagged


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
    by_id = {int(lf.id): lf for lf in v.leaves}
    dom = dominant_labels(v.gt_leaf_id, v.labels, [i for i in run.leaf_ids], MIN_LEAF_PIXELS)
    n_err, c_err = [], []
    for lid, label in dom.items():
        if label == 0 or label not in by_id or lid not in run.truth:
            continue
        lf, tr = by_id[label], run.truth[lid]
        n_err.append(normal_angle_deg(lf.normal, tr.normal_world))
        c_err.append(1e3 * float(np.linalg.norm(np.asarray(lf.centroid_m) - tr.centroid_world)))
    n = max(len(n_err), len(c_err))
    mean = lambda xs: float(np.mean(xs)) if xs else math.nan  # noqa: E731
    return mean(n_err), mean(c_err), n


def target_leaves(run: LoopRun) -> list[int]:
    """The run's target leaves (see the definitions above); empty when there is none."""
    if run.target_leaf_id >= 0:
        return [run.target_leaf_id]
    v = run.views[0] if run.views else None
    if v is None or v.goal is None:
        return []
    ids = set(run.leaf_ids)
    out: list[int] = []
    for label in v.goal.region.leaf_ids:
        g = v.gt_leaf_id[(v.labels == label) & (v.gt_leaf_id > 0)]
        if g.size:
            lid = int(np.bincount(g).argmax())
            if lid in ids and lid not in out:
                out.append(lid)
    return out


def clearance_scores(run: LoopRun) -> dict:
    """Goal and path clearance of the executed moves, and the feasibility of the asked poses."""
    out: dict = {}
    attempts = [a for v in run.views for a in v.attempts]
    out["goals_proposed"] = len(attempts)
    out["goals_reachable"] = sum(1 for a in attempts if a.reachable)
    out["goals_refused"] = sum(1 for a in attempts if not a.executed)
    out["goals_executed"] = sum(1 for a in attempts if a.executed)
    foliage = run.foliage_m if run.foliage_m is not None else np.zeros((0, 3))
    goal_f, path_f, goal_o, path_o = [], [], [], []
    for k, v in enumerate(run.views):
        if v.move is None:
            continue
        goal = v.move.T_world_camera[:3, 3][None]
        path = np.vstack([v.move.path_camera_m, goal])
        observed = run.observed_points_m(k)
        goal_f.append(float(nearest_distance_m(goal, foliage)[0]))
        path_f.append(float(nearest_distance_m(path, foliage).min()))
        goal_o.append(float(nearest_distance_m(goal, observed)[0]))
        path_o.append(float(nearest_distance_m(path, observed).min()))
    for key, vals in (
        ("goal_clear_foliage", goal_f),
        ("path_clear_foliage", path_f),
        ("goal_clear_observed", goal_o),
        ("path_clear_observed", path_o),
    ):
        finite = [x for x in vals if math.isfinite(x)]
        out[f"{key}_min_cm"] = 100.0 * min(finite) if finite else math.nan
        out[f"{key}_under_5cm"] = sum(1 for x in finite if x < CLEARANCE_FLAG_M)
    return out


def coverage_scores(run: LoopRun) -> dict:
    """Plant coverage after each move, coverage added per move, target leaves' revealed area."""
    out: dict = {}
    true_area = sum(run.truth[lid].area_m2 for lid in run.leaf_ids if lid in run.truth)
    if true_area <= 0:
        return out
    cov = coverage_curve([v.visible for v in run.views], run.sample_area_m2, true_area)
    out["plant_true_area_cm2"] = true_area * 1e4
    out["coverage_0"] = cov[0]
    for k in range(1, K_MAX + 1):
        out[f"coverage_{k}"] = cov[min(k, len(cov) - 1)]
        if k < len(cov):
            out[f"coverage_added_m{k}"] = cov[k] - cov[k - 1]
    out["coverage_end"] = cov[-1]
    out["coverage_added_1"] = out["coverage_1"] - cov[0]
    out["coverage_added_loop"] = cov[-1] - cov[0]
    tgts = target_leaves(run)
    out["target_leaves"] = " ".join(str(i) for i in tgts)
    if tgts:
        a0 = sum(run.observed_area_m2(i, 0) for i in tgts)
        for k in range(1, K_MAX + 1):
            ak = sum(run.observed_area_m2(i, k) for i in tgts)
            out[f"target_revealed_{k}_cm2"] = (ak - a0) * 1e4
        out["target_revealed_cm2"] = (sum(run.observed_area_m2(i) for i in tgts) - a0) * 1e4
    return out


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
        "stop_cause": run.stop_cause,
        "refused_moves": run.refused_moves,
    }
    if not run.views:
        return out
    tgt = run.target_leaf_id
    if tgt >= 0:
        a0 = run.observed_area_m2(tgt, 0)
        true_area = run.truth[tgt].area_m2 if tgt in run.truth else None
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
    out["leaves_in_plant"] = len(run.leaf_ids)
    out["count_rel_error"] = abs(n_model - len(obs)) / len(obs) if obs else math.nan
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
    out["family"] = run.family
    out.update(coverage_scores(run))
    out.update(clearance_scores(run))
    return out
