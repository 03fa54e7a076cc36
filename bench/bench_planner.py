"""Planner benchmarks → docs/bench/planner.md.

1. Segmentation + regions + NBV per 200×200 simulator frame (median, p95), side by side in the
   same run with two Open3D baselines on the same frames (normals + repeated ``segment_plane``;
   normals + ``detect_planar_patches``), comparing time and SBD (CVPPP) against ground truth.
2. The NBV's open choices (sign rule, axis rule, angle) measured by re-rendering at the goal:
   the occluded leaf's visible pixels after / before, and the share of ambiguity scenes whose
   merged plane is split in the next view.

Run: ``.venv/bin/python bench/bench_planner.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.planner.metrics import symmetric_best_dice

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "planner.md"


def _frames(names, seeds):
    from plantnbv.edge.filters import FilterParams, compute_flags
    from plantnbv.edge.sim import CameraModel, Renderer, make_scene

    cam = CameraModel.camcube3()
    out = []
    for name in names:
        for seed in seeds:
            scene = make_scene(name, seed=seed)
            rd = Renderer(scene, cam)
            plant = scene.plants[0]
            r = rd.render(plant.start_pose_world_camera, seed=seed)
            box = plant.box_world
            fp = FilterParams(
                box_min_m=tuple(box[0]),
                box_max_m=tuple(box[1]),
                threshold_deg=10.0,
                neighbourhood=8,
            )
            fl = compute_flags(
                r.depth_m,
                r.amplitude,
                r.K,
                r.distortion,
                r.T_world_camera,
                fp,
                saturated=r.saturated,
            )
            out.append(dict(name=name, seed=seed, r=r, flags=fl, rd=rd, plant=plant, fp=fp))
    return out


def _usable_points(fr):
    from plantnbv.common.geometry import pixel_rays

    r, fl = fr["r"], fr["flags"]
    rays = pixel_rays(r.K, r.distortion, *r.depth_m.shape)
    pts = r.depth_m[..., None].astype(np.float64) * rays
    use = ((fl & 1) != 0) & ((fl & (2 | 4 | 8 | 16)) == 0) & np.isfinite(r.depth_m)
    return pts, use


def o3d_segment_plane(fr, dist=0.003, max_planes=10, min_points=60):
    """Baseline: normals + repeated RANSAC ``segment_plane`` on the usable points."""
    import open3d as o3d

    pts, use = _usable_points(fr)
    idx = np.flatnonzero(use.ravel())
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.reshape(-1, 3)[idx]))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=10))
    labels = np.zeros(use.size, np.uint16)
    rest = np.arange(len(idx))
    for k in range(1, max_planes + 1):
        if len(rest) < min_points:
            break
        sub = pcd.select_by_index(rest.tolist())
        _, inl = sub.segment_plane(distance_threshold=dist, ransac_n=3, num_iterations=200)
        if len(inl) < min_points:
            break
        inl = np.asarray(inl)
        labels[idx[rest[inl]]] = k
        rest = np.delete(rest, inl)
    return labels.reshape(use.shape)


def o3d_planar_patches(fr):
    """Baseline: normals + ``detect_planar_patches``; points labelled by the patch box they fall in."""
    import open3d as o3d

    pts, use = _usable_points(fr)
    idx = np.flatnonzero(use.ravel())
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.reshape(-1, 3)[idx]))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=10))
    boxes = pcd.detect_planar_patches(
        normal_variance_threshold_deg=60,
        coplanarity_deg=75,
        outlier_ratio=0.75,
        min_plane_edge_length=0.0,
        min_num_points=60,
        search_param=o3d.geometry.KDTreeSearchParamKNN(knn=30),
    )
    labels = np.zeros(use.size, np.uint16)
    for k, box in enumerate(boxes, start=1):
        inside = np.asarray(box.get_point_indices_within_bounding_box(pcd.points))
        if len(inside):
            free = labels[idx[inside]] == 0
            labels[idx[inside][free]] = k
    return labels.reshape(use.shape)


def _timeit(fn, reps):
    ts = []
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, ts


def bench_segmentation(frames, reps):
    rows = {
        "ours (segmentation + regions + NBV)": ([], []),
        "Open3D normals + repeated segment_plane": ([], []),
        "Open3D normals + detect_planar_patches": ([], []),
    }
    for fr in frames:
        r, fl = fr["r"], fr["flags"]
        gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
        planner = Planner()

        def ours(planner=planner, r=r, fl=fl):
            res = planner.plan(
                r.depth_m, fl, r.K, r.T_world_camera, r.distortion, fuse=False, commit=False
            )
            return res.labels, res.plan_time_s

        (lab, _), _ = _timeit(ours, 1)  # warm-up (caches of rays)
        plan_times = []
        for _ in range(reps):
            lab, t = ours()
            plan_times.append(t)
        rows["ours (segmentation + regions + NBV)"][0].extend(plan_times)
        rows["ours (segmentation + regions + NBV)"][1].append(symmetric_best_dice(lab, gt))
        for key, fn in (
            ("Open3D normals + repeated segment_plane", o3d_segment_plane),
            ("Open3D normals + detect_planar_patches", o3d_planar_patches),
        ):
            lab, ts = _timeit(lambda fn=fn, fr=fr: fn(fr), max(1, reps // 3))
            rows[key][0].extend(ts)
            rows[key][1].append(symmetric_best_dice(lab, gt))
    return rows


def _visible(rd, T, leaf_id, seed):
    r = rd.render(T, seed=seed)
    return int((r.gt_leaf_id == leaf_id).sum())


def bench_choices(occ_frames, amb_frames):
    from plantnbv.edge.filters import compute_flags

    variants = {
        "paper axis, paper sign, 45°": {"nbv.sign_rule": "paper"},
        "paper axis, reveal sign, 45° (default)": {},
        "far-side axis, 45°": {"nbv.axis_rule": "far_side"},
        "paper axis, reveal sign, 10°": {"nbv.angle_deg": 10.0},
        "far-side axis, 10°": {"nbv.axis_rule": "far_side", "nbv.angle_deg": 10.0},
    }
    out = {}
    for label, ov in variants.items():
        params = PlannerParams().with_overrides(ov) if ov else PlannerParams()
        gains, resolved, n_goal_occ, n_goal_amb = [], 0, 0, 0
        for fr in occ_frames:
            r, fl, rd, plant = fr["r"], fr["flags"], fr["rd"], fr["plant"]
            res = Planner(params).plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
            before = int((r.gt_leaf_id == plant.target_leaf_id).sum())
            if res.goal is None or before == 0:
                gains.append(1.0)
                continue
            n_goal_occ += 1
            gains.append(_visible(rd, res.goal.T_world_camera, plant.target_leaf_id, 1) / before)
        for fr in amb_frames:
            r, fl, rd, plant = fr["r"], fr["flags"], fr["rd"], fr["plant"]
            p = Planner(params)
            res = p.plan(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
            if res.goal is None:
                continue
            n_goal_amb += 1
            r2 = rd.render(res.goal.T_world_camera, seed=1)
            fl2 = compute_flags(
                r2.depth_m,
                r2.amplitude,
                r2.K,
                r2.distortion,
                r2.T_world_camera,
                fr["fp"],
                saturated=r2.saturated,
            )
            p.plan(r2.depth_m, fl2, r2.K, r2.T_world_camera, r2.distortion)
            if p.fused.splits or p.fused.leaf_count >= 2:
                resolved += 1
        out[label] = (np.array(gains), n_goal_occ, resolved, n_goal_amb, len(amb_frames))
    return out


def main(argv=None) -> str:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ns = ap.parse_args(argv)
    seeds = range(2) if ns.quick else range(5)
    reps = 3 if ns.quick else 9
    frames = _frames(["occlusion", "ambiguity", "single_leaf", "random"], seeds)
    seg = bench_segmentation(frames, reps)
    occ_seeds = range(3) if ns.quick else range(10)
    occ = _frames(["occlusion"], occ_seeds)
    amb = _frames(["ambiguity"], occ_seeds)
    choices = bench_choices(occ, amb)

    lines = [
        "## Planner",
        "",
        f"Simulator frames: occlusion, ambiguity, single_leaf, random × seeds "
        f"{list(seeds)} ({len(frames)} frames, 200×200, edge filter 10°/8-neighbour with the "
        f"scene box); {reps} repetitions per frame for ours, {max(1, reps // 3)} for the "
        "baselines; this machine (2 cores, shared with other work while measured).",
        "",
        "| method | median ms | p95 ms | mean SBD | min SBD |",
        "|---|---|---|---|---|",
    ]
    for key, (ts, sbd) in seg.items():
        ts = np.array(ts) * 1e3
        lines.append(
            f"| {key} | {np.median(ts):.2f} | {np.percentile(ts, 95):.2f} | "
            f"{np.mean(sbd):.3f} | {np.min(sbd):.3f} |"
        )
    lines += [
        "",
        "Ours excludes fusion (the fused model, ~1 ms) and includes segmentation, regions "
        "and the NBV; the Open3D rows include normal estimation and label assignment.",
        "",
        "### NBV choices (re-rendered at the goal)",
        "",
        f"Occlusion scenes seeds {list(occ_seeds)}: occluded (target) leaf's visible pixels "
        "after / before (1.0 when no goal). Ambiguity scenes: merged plane split (fused "
        "model) in the next view.",
        "",
        "| variant | goals (occl.) | median gain | mean gain | min gain | ambiguity resolved |",
        "|---|---|---|---|---|---|",
    ]
    for label, (g, ng, res, nga, na) in choices.items():
        lines.append(
            f"| {label} | {ng}/{len(g)} | {np.median(g):.2f} | {np.mean(g):.2f} | "
            f"{np.min(g):.2f} | {res}/{na} ({nga} goals) |"
        )
    text = "\n".join(lines) + "\n"
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
