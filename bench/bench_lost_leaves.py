"""Why observable leaves are never segmented → docs/bench/fusion_count.md ("Lost leaves").

Runs the closed loop (noise on, 4 views, one strategy) on ``plant`` seeds, then, for every
observable leaf (≥ 60 ground-truth pixels in some view, src/plantnbv/system/scoring.py) that is
the majority leaf of no planner segment in any view, replays the segmentation's stages on the
view where the leaf has the most usable pixels and reports the first stage that loses it:

* ``usable<60``: fewer than 60 usable pixels (the rest jump-edge or otherwise excluded), so the
  leaf is observable only through pixels the planner never uses;
* ``sliver``: fewer than ``min_leaf_pixels / 2`` pixels have a normal (the whole 5×5 window
  must be usable), so no region of the leaf can survive;
* ``absorbed``: most of its pixels with a normal went to a region whose majority is another leaf;
* ``small``: its own regions after merging stay below ``min_leaf_pixels / 2`` (fragments) or
  its segment below ``min_leaf_pixels`` after filling.

Run: ``.venv/bin/python bench/bench_lost_leaves.py [--first-seed 1000] [--seeds 24]
[--strategy ours]``.
"""

from __future__ import annotations

import argparse
import collections

import cv2
import numpy as np

MIN_LEAF_PIXELS = 60


def _majorities(labels: np.ndarray, gt: np.ndarray) -> dict[int, int]:
    """Majority ground-truth leaf of every label (0 = background)."""
    return {
        int(k): int(np.bincount(gt[labels == k]).argmax()) for k in np.unique(labels[labels > 0])
    }


def _stages(view, p):
    """Usable mask, normal mask and merged region labels of one view (the planner's stages)."""
    from plantnbv.common.geometry import pixel_rays
    from plantnbv.planner import kernels
    from plantnbv.planner import segmentation as seg

    im = view.images
    depth, fl, K = seg.check_frame_arrays(im["depth_m"], im["flags"], im["K"])
    H, W = depth.shape
    rays = pixel_rays(K, im["distortion"], H, W)
    measured = np.isfinite(depth) & (depth > 0) & ((fl & seg.VALID) != 0)
    usable = measured & ((fl & p.exclude_flags) == 0)
    passable = measured & ((fl & seg.OUT_OF_BOX) == 0)
    jump = measured & ((fl & seg.JUMP_EDGE) != 0)
    pts = depth[..., None] * rays
    rx, ry = np.ascontiguousarray(rays[..., 0]), np.ascontiguousarray(rays[..., 1])
    Z = np.where(usable, depth, 0.0)
    zs = seg.smooth_depth(depth, usable, p.smoothing_sigma_px)
    nx, ny, nz = (np.full((H, W), np.nan, np.float32) for _ in range(3))
    lab = np.empty((H, W), np.int32)
    n = kernels.grow_regions(
        zs, usable, rx.astype(np.float32), ry.astype(np.float32), p.normal_step_px,
        float(np.cos(np.radians(p.normal_angle_deg))), p.point_plane_dist_m,
        max(3, p.min_leaf_pixels // 6), nx, ny, nz, lab,
    )  # fmt: skip
    flat = lab.ravel()
    mom = kernels.label_moments(
        flat, np.flatnonzero(flat), (Z * rx).ravel(), (Z * ry).ravel(), Z.ravel(), n + 1
    )
    rep = seg.merge_regions(lab, mom, p, passable, None, jump, pts)
    return usable, np.isfinite(nx), rep[lab]


def lost_leaves(seed: int, strategy_name: str) -> tuple[str, int, int, list[tuple]]:
    """(leaf type, observable, segmented, lost rows) of one plant.

    A row is (seed, leaf, view, stage, leaf shape, pixels, usable, with a normal, largest own
    region after merging, widest point [px]).
    """
    from plantnbv.planner.config import SegmentationParams
    from plantnbv.system.loop import LoopConfig, PlantWorld, run_loop
    from plantnbv.system.strategies import all_strategies

    p = SegmentationParams()
    world = PlantWorld.make("plant", seed)
    shapes = {lf.id: lf.shape for lf in world.scene.leaves}
    kinds = sorted(set(shapes.values()))
    plant_type = kinds[0] if len(kinds) == 1 else "mixed"
    cfg = LoopConfig(max_views=4, keep_images=True)
    run = run_loop(world, all_strategies()[strategy_name], cfg, seed=seed)
    seen: set[int] = set()
    segmented: set[int] = set()
    for v in run.views:
        ids, counts = np.unique(v.gt_leaf_id[v.gt_leaf_id > 0], return_counts=True)
        seen |= {int(i) for i, c in zip(ids, counts, strict=True) if c >= MIN_LEAF_PIXELS}
        segmented |= set(_majorities(v.labels, v.gt_leaf_id).values())
    stages = [_stages(v, p) for v in run.views]
    rows = []
    fragment = max(3, p.min_leaf_pixels // 2)
    for lid in sorted(seen - segmented):
        usable_px = [
            int(((v.gt_leaf_id == lid) & st[0]).sum())
            for v, st in zip(run.views, stages, strict=True)
        ]
        k = int(np.argmax(usable_px))
        v, (_, has_n, merged) = run.views[k], stages[k]
        m = v.gt_leaf_id == lid
        n_normal = int((m & has_n).sum())
        maj = _majorities(merged, v.gt_leaf_id)
        own = [int((merged == r).sum()) for r, g in maj.items() if g == lid]
        taken = sum(int(((merged == r) & m).sum()) for r, g in maj.items() if g != lid)
        if usable_px[k] < MIN_LEAF_PIXELS:
            stage = "usable<60"
        elif n_normal < fragment:
            stage = "sliver"
        elif taken >= max(fragment, n_normal // 2):
            stage = "absorbed"
        else:
            stage = "small"
        # The widest point of the leaf's visible part: twice its largest inscribed radius [px].
        width_px = 2.0 * float(cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 3).max())
        rows.append(
            (
                seed,
                lid,
                k,
                stage,
                shapes.get(lid, "?"),
                int(m.sum()),
                usable_px[k],
                n_normal,
                max(own, default=0),
                width_px,
            )
        )
    return plant_type, len(seen), len(segmented & seen), rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--strategy", default="ours")
    a = ap.parse_args()
    per_type: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0, 0])
    rows: list[tuple] = []
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        kind, o, s, r = lost_leaves(seed, a.strategy)
        rows += r
        for i, x in enumerate((o, s, len(r))):
            per_type[kind][i] += x
        print(f"plant {seed} ({kind}): observable {o} segmented {s} lost {len(r)}", flush=True)
    obs = sum(t[0] for t in per_type.values())
    segd = sum(t[1] for t in per_type.values())
    print(f"observable {obs}, segmented {segd} ({segd / max(obs, 1):.1%}), lost {len(rows)}")
    for kind, (o, s, n) in sorted(per_type.items()):
        print(
            f"  plants of {kind} leaves: observable {o}, segmented {s} ({s / max(o, 1):.0%}), lost {n}"
        )
    for stage, n in collections.Counter(r[3] for r in rows).most_common():
        sub = np.array([r[5:] for r in rows if r[3] == stage], float)
        med = np.median(sub, axis=0)
        shapes = collections.Counter(r[4] for r in rows if r[3] == stage)
        print(
            f"  {stage}: {n} ({n / max(len(rows), 1):.0%}); median pixels {med[0]:.0f}, usable "
            f"{med[1]:.0f}, with a normal {med[2]:.0f}, widest {med[4]:.1f} px; "
            f"{dict(shapes.most_common())}"
        )


if __name__ == "__main__":
    main()
