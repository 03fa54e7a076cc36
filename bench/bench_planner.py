"""Planner benchmarks → docs/bench/planner.md.

1. A whole plan per 200×200 simulator frame (segmentation, regions, volume update, NBV; median,
   p95) for ``ours`` and for the paper's rule alone, side by side in the same run with two
   Open3D baselines on the same frames (normals + repeated ``segment_plane``; normals +
   ``detect_planar_patches``), comparing time and SBD (CVPPP) against ground truth; the stage
   times of ``ours``.
2. The volume's alternative: Open3D's TSDF integration (``ScalableTSDFVolume``) of the same
   frames: its time, and what it can answer.
3. What the goal view adds, by ground truth (the renderer's ``visible_samples``): the plant's
   surface newly seen (share of the plant's sampled leaf surface) and the target leaf's newly
   seen area, for ``ours``, ``paper45``, ``incr10``, a random 45° rotation through the same
   pivot (mean of 24) and the best of those 24. Seeds from 1001 (the evaluation's seeds 1-100
   were not used for any choice).

Run: ``.venv/bin/python bench/bench_planner.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.planner.metrics import symmetric_best_dice

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "planner.md"


def _frames(names, seeds, **scene_params):
    """Start-view frames of seeded scenes (``scene_params`` go to ``make_scene``)."""
    from plantnbv.edge.filters import FilterParams, compute_flags
    from plantnbv.edge.sim import CameraModel, Renderer, make_scene

    cam = CameraModel.camcube3()
    out = []
    for name in names:
        for seed in seeds:
            scene = make_scene(name, seed=seed, **scene_params)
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


OURS = "ours: whole plan (segmentation + regions + volume + scored NBV)"
PAPER = "paper45: segmentation + regions + volume + the paper's rule"
O3D_PLANE = "Open3D normals + repeated segment_plane"
O3D_PATCH = "Open3D normals + detect_planar_patches"


def bench_segmentation(frames, reps):
    rows = {OURS: ([], []), PAPER: ([], []), O3D_PLANE: ([], []), O3D_PATCH: ([], [])}
    stages: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {OURS: [], PAPER: []}
    for fr in frames:
        r, fl = fr["r"], fr["flags"]
        gt = np.where((fl & 4) == 0, r.gt_leaf_id, 0)
        for key, strategy in ((OURS, "ours"), (PAPER, "paper45")):
            planner = Planner(PlannerParams().with_overrides({"nbv.strategy": strategy}))

            def plan(planner=planner, r=r, fl=fl):
                return planner.plan(
                    r.depth_m, fl, r.K, r.T_world_camera, r.distortion, fuse=False, commit=False
                )

            plan()  # warm-up (caches of rays, the volume's grid)
            for _ in range(reps):
                c0 = time.thread_time()
                res = plan()
                cpu[key].append(time.thread_time() - c0)
                rows[key][0].append(res.plan_time_s)
                if key == OURS:
                    for k, v in res.timings_s.items():
                        stages.setdefault(k, []).append(v)
            rows[key][1].append(symmetric_best_dice(res.labels, gt))
        for key, fn in ((O3D_PLANE, o3d_segment_plane), (O3D_PATCH, o3d_planar_patches)):
            lab, ts = _timeit(lambda fn=fn, fr=fr: fn(fr), max(1, reps // 3))
            rows[key][0].extend(ts)
            rows[key][1].append(symmetric_best_dice(lab, gt))
    return rows, stages, cpu


def bench_tsdf(frames):
    """Open3D TSDF integration of the same frames (pinhole, 6 mm voxels): seconds per frame."""
    import open3d as o3d

    ts = []
    for fr in frames:
        r = fr["r"]
        H, W = r.depth_m.shape
        K = r.K
        intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        depth = np.where(np.isfinite(r.depth_m), r.depth_m, 0.0).astype(np.float32)
        gray = np.zeros((H, W, 3), np.uint8)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(gray),
            o3d.geometry.Image(depth),
            depth_scale=1.0,
            depth_trunc=1.0,
            convert_rgb_to_intensity=False,
        )
        extr = np.linalg.inv(r.T_world_camera)
        for _ in range(3):
            vol = o3d.pipelines.integration.ScalableTSDFVolume(
                voxel_length=0.006,
                sdf_trunc=0.018,
                color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
            )
            t0 = time.perf_counter()
            vol.integrate(rgbd, intr, extr)
            ts.append(time.perf_counter() - t0)
    return np.array(ts)


def _truth(rd, plant, T):
    vis = rd.visible_samples(T)
    return {int(i): vis[int(i)] for i in plant.leaf_ids}


def _target_leaf(res, r, scene_target) -> int:
    """Ground-truth id of the leaf the goal serves (the scene's target leaf when it has one)."""
    if scene_target is not None and int(scene_target) >= 0:
        return int(scene_target)
    reg = res.goal.region
    lab = reg.leaf_ids[1] if reg.kind == "occlusion" else reg.leaf_ids[0]
    g = np.asarray(r.gt_leaf_id)[res.labels == lab]
    g = g[g > 0]
    return int(np.bincount(g).argmax()) if len(g) else -1


def _clearance_m(res, T) -> float:
    """Distance of the goal camera to the frame's observed points [m]."""
    from plantnbv.common.geometry import transform_points

    pts = res.points_m[np.all(np.isfinite(res.points_m), axis=-1)]
    pw = transform_points(T, pts)
    return float(np.min(np.linalg.norm(pw - res.goal.T_world_camera[:3, 3], axis=1)))


STRATS = ("ours", "paper45", "incr10", "random45", "best_of_24")


def goal_view_row(fr: dict, overrides: dict | None = None) -> dict | None:
    """What each strategy's goal view adds from one start-view frame (None: ``ours`` has no goal).

    Args:
        fr: the frame (:func:`_frames`).
        overrides: planner parameter overrides (``{"nbv.X": value}``) for every strategy.

    Returns:
        Per strategy of ``STRATS``: (coverage added, target leaf's new area [m²], clearance [m]);
        ``random45`` is the mean of 24 random 45° rotations through the pivot of ``ours``,
        ``best_of_24`` their best; ``random_all``: the 24 coverages; ``target``: the leaf id.
    """
    from plantnbv.common.geometry import rotate_pose_about

    r, fl, rd, plant = fr["r"], fr["flags"], fr["rd"], fr["plant"]
    T = np.asarray(r.T_world_camera, dtype=np.float64)
    ids = [int(i) for i in plant.leaf_ids]
    area = {i: rd.sample_area_m2(i) for i in ids}
    vis0 = _truth(rd, plant, T)
    total = sum(len(vis0[i]) * area[i] for i in ids)

    def gain(T2):
        v = _truth(rd, plant, T2)
        new = {i: float((v[i] & ~vis0[i]).sum()) * area[i] for i in v}
        return sum(new.values()) / total, new

    row: dict = {}
    ours = None
    box = np.asarray(plant.box_world, dtype=np.float64)
    for strategy in STRATS[:3]:
        p = Planner(PlannerParams().with_overrides({**(overrides or {}), "nbv.strategy": strategy}))
        res = p.plan(r.depth_m, fl, r.K, T, r.distortion, box_world_m=box)
        if res.goal is None:
            continue
        cov, new = gain(res.goal.T_world_camera)
        tl = _target_leaf(res, r, getattr(plant, "target_leaf_id", None))
        row[strategy] = (cov, new.get(tl, np.nan), _clearance_m(res, T))
        if strategy == "ours":
            ours, row["target"] = res, tl
    if ours is None:
        return None
    pivot = ours.goal.pivot_world_m
    m = pivot - T[:3, 3]
    rng = np.random.default_rng(fr["seed"])
    rand = []
    for _ in range(24):
        u = rng.normal(size=3)
        u -= (u @ m) * m / (m @ m)
        T2 = rotate_pose_about(T, u / np.linalg.norm(u), np.radians(45.0), pivot)
        cov, new = gain(T2)
        rand.append((cov, new.get(row["target"], np.nan)))
    rand = np.array(rand)
    row["random45"] = (float(rand[:, 0].mean()), float(np.nanmean(rand[:, 1])), np.nan)
    row["best_of_24"] = (float(rand[:, 0].max()), float(np.nanmax(rand[:, 1])), np.nan)
    row["random_all"] = rand[:, 0]
    return row


def bench_goal_views(kinds, seeds):
    """Per scene kind, per seed: what each strategy's goal view adds (module docstring)."""
    out = {}
    for kind in kinds:
        rows = [row for fr in _frames([kind], seeds) if (row := goal_view_row(fr)) is not None]
        out[kind] = rows
    return out


def _med(rows, strategy, k):
    v = [row[strategy][k] for row in rows if strategy in row]
    return float(np.nanmedian(v)) if v else float("nan")


def goal_view_lines(goal_views, seeds) -> list[str]:
    lines = [
        "### What the goal view adds (ground truth)",
        "",
        f"Start view of each scene, seeds {seeds[0]}–{seeds[-1]}, noise on, the scene's box; one "
        "goal per strategy, no arm (teleported). Coverage: the plant's leaf surface newly seen "
        "by the goal view, as a share of the plant's sampled leaf surface (median over seeds). "
        "Target: the target leaf's newly seen area (the scene's target leaf, else the leaf the "
        "goal of `ours` serves) [cm², median]. `random45`: the mean of 24 random 45° rotations "
        "about axes ⟂ the view ray through the pivot of `ours`; `best_of_24`: the best of "
        "them. Gap closed: (ours − random45) / (best − random45) of the medians (target ≥ 0.6).",
        "",
        "| scene | seeds with a goal | ours | paper45 | incr10 | random45 | best_of_24 | gap closed "
        "| ours target cm² | paper45 | random45 | best | gap closed | ours min clearance cm "
        "| paper45 goals < 5 cm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, rows in goal_views.items():
        if not rows:
            lines.append(f"| {kind} | 0 | | | | | | | | | | | | | |")
            continue
        cov = {s: _med(rows, s, 0) for s in STRATS}
        tgt = {s: _med(rows, s, 1) * 1e4 for s in STRATS}
        gc = (cov["ours"] - cov["random45"]) / max(cov["best_of_24"] - cov["random45"], 1e-12)
        gt = (tgt["ours"] - tgt["random45"]) / max(tgt["best_of_24"] - tgt["random45"], 1e-12)
        clear = [row["ours"][2] for row in rows]
        unsafe = sum(1 for row in rows if "paper45" in row and row["paper45"][2] < 0.05)
        n_paper = sum(1 for row in rows if "paper45" in row)
        lines.append(
            f"| {kind} | {len(rows)} | "
            + " | ".join(f"{cov[s] * 100:.1f} %" for s in STRATS)
            + f" | {gc:.2f} | "
            + " | ".join(f"{tgt[s]:.2f}" for s in ("ours", "paper45", "random45", "best_of_24"))
            + f" | {gt:.2f} | {min(clear) * 100:.1f} | {unsafe}/{n_paper} |"
        )
    return lines


def main(argv=None) -> str:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ns = ap.parse_args(argv)
    seeds = range(2) if ns.quick else range(5)
    reps = 3 if ns.quick else 9
    kinds = ["occlusion", "ambiguity", "single_leaf", "random"]
    try:
        from plantnbv.edge.sim import make_scene

        make_scene("plant", seed=1001)
        kinds.append("plant")
    except Exception:  # noqa: BLE001 - an older simulator without the plant kind
        pass
    frames = _frames(kinds, seeds)
    seg, stages, cpu = bench_segmentation(frames, reps)
    tsdf = bench_tsdf(frames)
    gv_seeds = list(range(1001, 1004 if ns.quick else 1016))
    goal_views = bench_goal_views(
        [k for k in kinds if k in ("occlusion", "random", "plant")], gv_seeds
    )

    lines = [
        "## Planner",
        "",
        f"Simulator frames: {', '.join(kinds)} × seeds {list(seeds)} ({len(frames)} frames, "
        f"200×200, edge filter 10°/8-neighbour with the scene box); {reps} repetitions per "
        f"frame for ours and paper45, {max(1, reps // 3)} for the baselines; this machine "
        "(2 cores, shared with other work while measured: absolute times vary with the load, "
        "the rows of one run are comparable).",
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
        "The planner rows exclude fusion (the fused leaf model); the Open3D rows include normal "
        "estimation and label assignment and have no volume and no NBV. CPU time of the "
        "planning thread (less sensitive to the machine's load than the wall clock), median / "
        "p95 ms: "
        + "; ".join(
            f"{k.split(':')[0]} {np.median(v) * 1e3:.2f} / {np.percentile(v, 95) * 1e3:.2f}"
            for k, v in cpu.items()
        )
        + f" (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end).",
        "",
        "Stages of `ours` (median ms): "
        + ", ".join(f"{k} {np.median(v) * 1e3:.2f}" for k, v in stages.items())
        + ".",
        "",
        "### Volume: Open3D TSDF on the same frames",
        "",
        f"`ScalableTSDFVolume` (6 mm voxels, 18 mm truncation, pinhole K) integrating one frame: "
        f"median {np.median(tsdf) * 1e3:.2f} ms, p95 {np.percentile(tsdf, 95) * 1e3:.2f} ms "
        f"({len(tsdf)} integrations), against the numpy grid's volume stage above. The TSDF "
        "stores voxels only within the truncation band of measured surfaces: it cannot tell "
        "free space from never-seen space away from them, which the NBV's prediction needs, "
        "and it does not model lens distortion or mixed pixels.",
        "",
    ]
    lines += goal_view_lines(goal_views, gv_seeds)
    text = "\n".join(lines) + "\n"
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
