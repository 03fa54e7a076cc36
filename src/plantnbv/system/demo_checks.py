"""The demo's verdicts: ground-truth checks of each scene, and of the recording.

The outcome of a scene is checked against the simulator's ground truth, re-rendered at the poses
of the frames the planner planned from (the Segmentation's ``T_world_camera``):

* occlusion: the hidden leaf's observed area (union of its visible surface samples over the
  planned views) grew by at least ``min_gain`` (relative);
* ambiguity: the two leaves the start view merged were split: in some later planned view each
  has its own dominant label (:func:`plantnbv.system.metrics.pair_resolved`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.messages import Frame, NBVGoal, Segmentation
from plantnbv.common.record.info import session_info
from plantnbv.system.loop import PlantWorld
from plantnbv.system.metrics import pair_resolved
from plantnbv.system.rounds import plant_report


@dataclass
class SceneLog:
    """What the demo saw of one scene.

    Attributes:
        scene: the scene name.
        segs: (Segmentation, the Frame it was computed from, if still held) per planned view.
        goals: the goals the planner sent.
        arm_events: (monotonic time, status, goal seq, message) of each arm status change.
        planner_status: the planner's last status counters.
    """

    scene: str
    segs: list[tuple[Segmentation, Frame | None]] = field(default_factory=list)
    goals: list[NBVGoal] = field(default_factory=list)
    arm_events: list[tuple[float, str, int, str]] = field(default_factory=list)
    planner_status: dict[str, float] = field(default_factory=dict)


@dataclass
class Check:
    """One verdict line of the demo."""

    name: str
    ok: bool
    detail: str


@dataclass
class SceneOutcome:
    """The checks of a scene, its report, and what its figure shows."""

    checks: list[Check]
    report: dict[str, Any]
    split_view: int | None = None  # ambiguity: the first planned view with the pair split


def _occlusion_check(poses: list[np.ndarray], areas: list[float], tgt: int, min_gain: float):
    a0, a1 = areas[0], areas[-1]
    gain = (a1 - a0) / a0 if a0 > 0 else 0.0
    return Check(
        "occlusion: hidden leaf's observed area grew",
        len(poses) > 1 and gain >= min_gain,
        f"leaf {tgt}: {a0 * 1e4:.2f} cm² at the start view → {a1 * 1e4:.2f} cm² after "
        f"{len(poses) - 1} move(s) ({100 * gain:+.0f} %, need ≥ {100 * min_gain:.0f} %; "
        "ground truth)",
    )


def _ambiguity_check(log: SceneLog, world: PlantWorld, poses: list[np.ndarray]):
    a, b = world.merged_leaf_ids[:2]
    pair = (int(a), int(b))
    split_at = None
    merged_at_start = None
    for k, (s, _frame) in enumerate(log.segs):
        rr = world.renderer.render(poses[k], seed=0, noise=False)
        ok = pair_resolved(rr.gt_leaf_id, np.asarray(s.labels), pair)
        if k == 0:
            merged_at_start = not ok
        if ok and split_at is None:
            split_at = k
    # Told apart in any planned view: after a move (the paper's second view), or already at
    # the start view, where the jump-edge curtain inside the merged plane splits it (split on
    # evidence; docs/design.md).
    if split_at is None:
        how = "never split"
    elif split_at == 0:
        how = "split at the start view by the jump-edge curtain inside the plane"
    else:
        how = f"split in view {split_at}, after {split_at} move(s)"
    check = Check(
        "ambiguity: merged leaves were split",
        split_at is not None,
        f"leaves {list(pair)}: merged at the start view: {merged_at_start}; {how}"
        f" ({len(poses)} views; ground-truth leaf ids vs the planner's labels)",
    )
    return check, split_at


def check_scene(log: SceneLog, seed: int, min_gain: float) -> SceneOutcome:
    """Ground-truth checks of one scene from what the planner planned on; and its report."""
    if not log.segs:
        return SceneOutcome([Check(f"{log.scene}: planner planned", False, "no Segmentation")], {})
    world = PlantWorld.make(log.scene, seed)
    poses = [np.asarray(s.T_world_camera) for s, _ in log.segs]
    tgt = world.target_leaf_id
    areas: list[float] = []
    if tgt >= 0:
        union = None
        for T in poses:
            seen = world.visible(T)[tgt]
            union = seen.copy() if union is None else (union | seen)
            areas.append(float(union.sum()) * world.sample_area_m2(tgt))
    checks: list[Check] = []
    split_at = None
    if log.scene == "occlusion":
        checks.append(_occlusion_check(poses, areas, tgt, min_gain))
    if log.scene == "ambiguity":
        check, split_at = _ambiguity_check(log, world, poses)
        checks.append(check)
    last = log.segs[-1][0]
    fused = [
        {
            "track_id": lf.track_id if lf.track_id >= 0 else lf.id,
            "area_m2": lf.area_m2,
            "normal": lf.normal.tolist(),
            "centroid_m": lf.centroid_m.tolist(),
            "views": [len(log.segs) - 1],
        }
        for lf in last.leaves
    ]
    truth = {
        "leaves_in_plant": len(world.leaf_ids),
        "target_leaf": tgt,
        "target_area_cm2_per_view": [round(a * 1e4, 3) for a in areas],
    }
    rep = plant_report(log.scene, seed, 0, len(poses), fused, last.reason, truth, 0.0)
    rep["leaf_count_fused"] = int(log.planner_status.get("leaves_fused", len(fused)))
    rep["goals"] = len({g.seq for g in log.goals})
    rep["leaves_source"] = "last Segmentation (world frame); leaf = fused track id"
    return SceneOutcome(checks, rep, split_at)


def check_recording(mcap: Path) -> Check:
    """The session recording exists, is complete and holds the planner's output."""
    if not mcap.exists() or mcap.stat().st_size == 0:
        return Check("recording written", False, f"{mcap} missing or empty")
    try:
        info = session_info(mcap)
    except Exception as exc:  # noqa: BLE001 - report, do not crash
        return Check("recording written", False, f"{mcap}: unreadable: {exc}")
    counts = {ch["topic"]: int(ch["count"]) for ch in info.get("channels", [])}
    n = int(info.get("message_count", 0))
    have_goal = any(k.endswith("planner/goal") and v for k, v in counts.items())
    have_seg = any(k.endswith("planner/segmentation") and v for k, v in counts.items())
    return Check(
        "recording written",
        n > 0 and have_seg and bool(info.get("complete", False)),
        f"{mcap.name}: {mcap.stat().st_size / 1e6:.1f} MB, {n} messages, "
        f"complete: {info.get('complete')}, segmentations: {have_seg}, goals: {have_goal}",
    )
