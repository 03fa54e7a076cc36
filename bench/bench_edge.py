"""Edge benchmarks: filter time per 200×200 frame and the node's sustained output rate.

Run: ``python bench/bench_edge.py`` (writes docs/bench/edge.md). Measured in one run, side by side:

* the vectorised jump-edge test and the full flags (jump edges + box + amplitude) against the
  plain per-pixel loop reference (on a 50×50 crop, scaled by the pixel count) and Open3D's
  statistical outlier removal (the usual way flying pixels are removed) on the same frames;
* the edge node as a separate process streaming over loopback Zenoh: the simulator at a requested
  30 fps, and a replay of a recording of simulated frames, unthrottled (``--fast``).

``python bench/bench_edge.py --steep [--seeds N]`` runs only the steep-surface measurement
(writes docs/bench/edge_steep.md): the jump-edge filter with the steep-surface test off
(``steep_ratio=0``) and on (the default), on the start views of the ``plant``, ``ambiguity`` and
``occlusion`` scenes, noise on: pixel precision/recall against the simulator's mixed-pixel truth,
false flags on surfaces seen at more than 78° incidence, and what the planner makes of the flags
(its jump-edge regions of ≥ 20 points: how many, how many lie at a true depth edge, how many on
steep surfaces, and the goals).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from helpers.edge_process import edge_run_command  # noqa: E402
from helpers.masks import dilate  # noqa: E402

OUT = ROOT / "docs" / "bench" / "edge.md"


def timed(fn, repeats: int) -> np.ndarray:
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return np.asarray(out)


def sim_frames(n_per_kind: int = 3):
    from plantnbv.edge.sim import CameraModel, Renderer, make_scene

    cam = CameraModel.camcube3()
    frames = []
    for kind in ("occlusion", "ambiguity", "random"):
        for seed in range(n_per_kind):
            scene = make_scene(kind, seed)
            r = Renderer(scene, cam)
            res = r.render(scene.plants[0].start_pose_world_camera, seed=seed, noise=True)
            frames.append((res, scene.plants[0].box_world))
    return frames


def bench_filter(frames) -> list[str]:
    from plantnbv.edge.filters import FilterParams, compute_flags
    from plantnbv.edge.jump_edge import JumpEdgeParams, detect_jump_edges, detect_jump_edges_loop

    rows = []
    je, full, loop, sor = [], [], [], []
    for res, box in frames:
        p = FilterParams(box_min_m=box[0], box_max_m=box[1])
        je.append(timed(lambda r=res: detect_jump_edges(r.depth_m, r.K, r.distortion), 60))
        full.append(
            timed(
                lambda r=res, p=p: compute_flags(
                    r.depth_m, r.amplitude, r.K, r.distortion, r.T_world_camera, p, r.saturated
                ),
                60,
            )
        )
        crop = np.ascontiguousarray(res.depth_m[75:125, 75:125])
        scale = res.depth_m.size / crop.size
        loop.append(
            timed(lambda c=crop, r=res: detect_jump_edges_loop(c, r.K, r.distortion), 3) * scale
        )
    try:
        import open3d as o3d

        from plantnbv.common.geometry import backproject, pixel_rays

        for res, _box in frames:
            pts = backproject(res.depth_m, pixel_rays(res.K, res.distortion, 200, 200))
            pts = pts[np.isfinite(res.depth_m)].reshape(-1, 3)

            def run_sor(pts=pts):
                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
                pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)

            sor.append(timed(run_sor, 10))
    except ImportError:
        sor = []
    cat = {k: np.concatenate(v) for k, v in (("je", je), ("full", full), ("loop", loop))}
    rows.append("| method | median ms | p95 ms |")
    rows.append("|---|---|---|")
    rows.append(
        f"| jump-edge test, vectorised (numpy, float32) | {np.median(cat['je']):.3f} | "
        f"{np.percentile(cat['je'], 95):.3f} |"
    )
    rows.append(
        f"| all flags (jump edges + world box + amplitude + validation) | "
        f"{np.median(cat['full']):.3f} | {np.percentile(cat['full'], 95):.3f} |"
    )
    rows.append(
        f"| jump-edge test, plain Python loop (50×50 crop × 16) — baseline | "
        f"{np.median(cat['loop']):.1f} | {np.percentile(cat['loop'], 95):.1f} |"
    )
    if sor:
        s = np.concatenate(sor)
        rows.append(
            f"| Open3D `remove_statistical_outlier` (20 nb, 2σ) — baseline, deletes points | "
            f"{np.median(s):.2f} | {np.percentile(s, 95):.2f} |"
        )
    # does the vectorised test agree with the loop?
    res = frames[0][0]
    crop = np.ascontiguousarray(res.depth_m[60:140, 60:140])
    a = detect_jump_edges(crop, res.K, res.distortion, JumpEdgeParams())
    b = detect_jump_edges_loop(crop, res.K, res.distortion, JumpEdgeParams())
    rows.append("")
    rows.append(
        f"Vectorised vs loop on an 80×80 crop of a noisy frame: {int((a != b).sum())} of "
        f"{a.size} pixels differ (float32 rounding at the threshold)."
    )
    return rows


class FrameCounter:
    def __init__(self, port: int) -> None:
        from plantnbv.common import codec
        from plantnbv.common.keys import Keys
        from plantnbv.common.messages import Frame, Status
        from plantnbv.common.session import SessionConfig, open_session

        self.codec, self.Frame, self.Status = codec, Frame, Status
        self.session = open_session(SessionConfig.loopback(port))
        self.times: list[float] = []
        self.status = None
        self.bad = 0
        keys = Keys("default")
        self.subs = [
            self.session.declare_subscriber(keys.frame, self.on_frame),
            self.session.declare_subscriber(keys.status("edge"), self.on_status),
        ]

    def on_frame(self, sample) -> None:
        try:
            self.codec.decode(sample.payload.to_bytes(), self.Frame)
        except Exception:
            self.bad += 1
            return
        self.times.append(time.monotonic())

    def on_status(self, sample) -> None:
        self.status = self.codec.decode(sample.payload.to_bytes(), self.Status)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def run_node(args: list[str], seconds: float, warmup_frames: int = 5) -> dict:
    from plantnbv.common.session import free_tcp_port

    port = free_tcp_port()
    cmd = edge_run_command(port, *args)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    counter = FrameCounter(port)
    try:
        t_end = time.monotonic() + 90
        while len(counter.times) < warmup_frames and time.monotonic() < t_end:
            time.sleep(0.02)
        start = len(counter.times)
        time.sleep(seconds)
        window = counter.times[start:]
        rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
        time.sleep(1.1)
        st = counter.status
        return {
            "rate": rate,
            "frames": len(window),
            "bad": counter.bad,
            "node_fps": st.counters.get("fps", float("nan")) if st else float("nan"),
            "dropped": st.counters.get("dropped", float("nan")) if st else float("nan"),
            "filter_ms": st.counters.get("filter_ms", float("nan")) if st else float("nan"),
        }
    finally:
        counter.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def bench_node(frames) -> list[str]:
    from plantnbv.common.messages import Frame
    from plantnbv.edge.camera_replay import write_frames_mcap
    from plantnbv.edge.filters import compute_flags

    rows = [
        "| source | requested | sustained frames/s (subscriber) | node fps | dropped "
        "(node) | filter ms (node) |",
        "|---|---|---|---|---|---|",
    ]
    sim = run_node(["--camera", "sim", "--scene", "occlusion", "--rate", "30"], 6.0)
    rows.append(
        f"| simulator, occlusion scene | 30 fps | {sim['rate']:.1f} | {sim['node_fps']:.1f} | "
        f"{sim['dropped']:.0f} | {sim['filter_ms']:.2f} |"
    )
    sim5 = run_node(["--camera", "sim", "--scene", "occlusion", "--rate", "5"], 6.0)
    rows.append(
        f"| simulator, occlusion scene | 5 fps | {sim5['rate']:.1f} | {sim5['node_fps']:.1f} | "
        f"{sim5['dropped']:.0f} | {sim5['filter_ms']:.2f} |"
    )
    msgs = []
    for i in range(300):
        res, _ = frames[i % len(frames)]
        flags = compute_flags(res.depth_m, res.amplitude, res.K, res.distortion, res.T_world_camera)
        msgs.append(
            Frame(
                seq=i,
                stamp_ns=res.stamp_ns + i,
                camera_id="sim",
                width=200,
                height=200,
                K=res.K,
                distortion=res.distortion,
                depth_m=res.depth_m,
                amplitude=res.amplitude,
                flags=flags,
                T_world_camera=res.T_world_camera,
                arm_settled=True,
            )
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sim_frames.mcap"
        write_frames_mcap(path, msgs, rate_hz=30.0)
        rec = run_node(["--camera", "replay", "--file", str(path), "--loop"], 5.0)
        fast = run_node(["--camera", "replay", "--file", str(path), "--fast", "--loop"], 5.0)
    rows.append(
        f"| replay of 300 simulated frames (recorded at 30 fps) | recorded timing | "
        f"{rec['rate']:.1f} | {rec['node_fps']:.1f} | {rec['dropped']:.0f} | "
        f"{rec['filter_ms']:.2f} |"
    )
    rows.append(
        f"| replay, unthrottled (`--fast`) | as fast as possible | {fast['rate']:.1f} | "
        f"{fast['node_fps']:.1f} | {fast['dropped']:.0f} | {fast['filter_ms']:.2f} |"
    )
    rows.append("")
    rows.append(
        f"Undecodable frames at the subscriber: {sim['bad'] + sim5['bad'] + rec['bad'] + fast['bad']}."
        " The replay file was written by this script from simulated frames with the `mcap` writer "
        "(300 frames at 30 fps: longer than the sample sessions in `recordings/`)."
    )
    return rows


def _incidence_deg(rend, T: np.ndarray) -> np.ndarray:
    """Noise-free incidence angle [deg] of the surface at each pixel centre (NaN: nothing)."""
    from plantnbv.edge.sim import camera_rays

    rays = camera_rays(rend.camera)
    c = rend._cast(T[:3, 3], rays["centre"] @ T[:3, :3].T)
    cos = np.where(c["hit"], np.clip(c["cos"], 0.0, 1.0), np.nan)
    return np.degrees(np.arccos(cos)).reshape(rend.camera.height, rend.camera.width)


def _card_view(incidence_deg: float):
    """A flat 12 × 12 cm card (albedo 0.55) seen from 0.22 m at ``incidence_deg`` (a renderer,
    the pose)."""
    import math

    from plantnbv.common.geometry import look_at
    from plantnbv.edge.sim import Renderer
    from plantnbv.edge.sim.scene import Environment, LeafSpec, PlantSpec, Scene

    c = np.array([0.55, 0.0, 0.25])
    leaf = LeafSpec(
        id=1, plant_index=0, base_world=tuple(c - [0.06, 0.0, 0.0]), yaw_rad=0.0, pitch_rad=0.0,
        length_m=0.12, width_m=0.12, shape="rectangle", albedo=0.55,
    )  # fmt: skip
    a = math.radians(incidence_deg)
    T = look_at(c + 0.22 * np.array([math.sin(a), 0.0, math.cos(a)]), c, up_world=(0, 1, 0))
    plant = PlantSpec(
        index=0, pot_center_world=(0.55, 0.0, 0.0), roi_world=tuple(c), start_pose_world_camera=T,
        box_world=np.array([[0.4, -0.1, 0.1], [0.7, 0.1, 0.4]]), leaf_ids=(1,), has_pot=False,
    )  # fmt: skip
    scene = Scene("card", 0, (leaf,), (plant,), Environment(wall_x_m=None))
    return Renderer(scene), T


def bench_steep_card() -> list[str]:
    """Flags inside a card seen at a steep incidence, the steep-surface test off and on."""
    from scipy import ndimage

    from plantnbv.edge.jump_edge import JumpEdgeParams, detect_jump_edges

    rows = [
        "| card incidence | interior px | flagged, test off | flagged, test on | "
        "deep interior px | flagged, off | flagged, on |",
        "|---|---|---|---|---|---|---|",
    ]
    for inc in (75.0, 78.0, 80.0, 83.0, 85.0):
        rend, T = _card_view(inc)
        res = rend.render(T, seed=int(inc), noise=True)
        card = res.gt_leaf_id == 1
        interior = ndimage.binary_erosion(card, iterations=3)
        deep = ndimage.binary_erosion(card, iterations=8)  # the test's stencil stays on the card
        off = detect_jump_edges(res.depth_m, res.K, res.distortion, JumpEdgeParams(steep_ratio=0))
        on = detect_jump_edges(res.depth_m, res.K, res.distortion)
        rows.append(
            f"| {inc:.0f}° | {int(interior.sum())} | {(off & interior).mean() / max(interior.mean(), 1e-9):.0%} | "
            f"{(on & interior).mean() / max(interior.mean(), 1e-9):.0%} | {int(deep.sum())} | "
            f"{(off & deep).mean() / max(deep.mean(), 1e-9):.0%} | "
            f"{(on & deep).mean() / max(deep.mean(), 1e-9):.0%} |"
        )
    return rows


def bench_steep(n_seeds: int) -> list[str]:
    """The steep-surface test off and on: pixel scores and the planner's regions."""
    from plantnbv.common.messages import PixelFlag
    from plantnbv.edge.filters import FilterParams, compute_flags
    from plantnbv.edge.sim import Renderer, make_scene
    from plantnbv.planner.core import Planner

    jump_bit, out_bit = int(PixelFlag.JUMP_EDGE), int(PixelFlag.OUT_OF_BOX)
    from plantnbv.common.geometry import rotate_pose_about

    kinds = ("plant", "plant, 45° views", "ambiguity", "occlusion")
    frames = []
    for kind in ("plant", "ambiguity", "occlusion"):
        for seed in range(1, n_seeds + 1):
            scene = make_scene(kind, seed)
            rend = Renderer(scene)
            plant = scene.plants[0]
            T = plant.start_pose_world_camera
            res = rend.render(T, seed=seed, noise=True)
            frames.append((kind, res, plant.box_world, _incidence_deg(rend, T)))
            if kind != "plant":
                continue
            # The next views of a paper-style move: ±45° about the image's horizontal axis
            # through the ROI (more leaves are seen obliquely, some edge-on).
            for sign in (1.0, -1.0):
                T45 = rotate_pose_about(T, T[:3, 0], sign * np.pi / 4, np.array(plant.roi_world))
                if T45[2, 3] < 0.15:
                    continue
                res = rend.render(T45, seed=seed + 1000, noise=True)
                frames.append((kinds[1], res, plant.box_world, _incidence_deg(rend, T45)))
    rows = [
        "| scene | steep test | P | R | false flags in box | of them > 78° | regions ≥ 20 | "
        "at a true edge | on steep surfaces | goals | filter ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in kinds:
        for ratio in (0.0, FilterParams().steep_ratio):
            acc = dict(tp=0, flag=0, mixed=0, fp=0, fp_steep=0, reg=0, real=0, steep=0, goal=0)
            ms = []
            for k, res, box, inc in frames:
                if k != kind:
                    continue
                p = FilterParams(box_min_m=box[0], box_max_m=box[1], steep_ratio=ratio)

                def run(res=res, p=p):
                    return compute_flags(
                        res.depth_m, res.amplitude, res.K, res.distortion, res.T_world_camera,
                        p, res.saturated,
                    )  # fmt: skip

                ms.append(np.median(timed(run, 5)))
                flags = run()
                jump = (flags & jump_bit) != 0
                inbox = (flags & out_bit) == 0
                mixed = res.gt_mixed
                fp = jump & inbox & ~mixed
                acc["tp"] += int((jump & inbox & mixed).sum())
                acc["flag"] += int((jump & inbox).sum())
                acc["mixed"] += int((mixed & inbox).sum())
                acc["fp"] += int(fp.sum())
                acc["fp_steep"] += int((fp & (inc > 78.0)).sum())
                plan = Planner().plan(
                    res.depth_m, flags, res.K, res.T_world_camera, res.distortion,
                    fuse=False, commit=False,
                )  # fmt: skip
                near_edge = dilate(mixed, 1)
                for reg in plan.regions:
                    rr, cc = reg.pixels[:, 0], reg.pixels[:, 1]
                    acc["reg"] += 1
                    acc["real"] += int(near_edge[rr, cc].mean() >= 0.5)
                    acc["steep"] += int(np.nan_to_num(inc[rr, cc]).__gt__(78.0).mean() >= 0.5)
                acc["goal"] += int(plan.goal is not None)
            n = sum(1 for f in frames if f[0] == kind)
            rows.append(
                f"| {kind} ({n}) | {'on, ' + str(ratio) if ratio else 'off'} | "
                f"{acc['tp'] / max(acc['flag'], 1):.2f} | {acc['tp'] / max(acc['mixed'], 1):.2f} | "
                f"{acc['fp']} | {acc['fp_steep']} ({acc['fp_steep'] / max(acc['fp'], 1):.0%}) | "
                f"{acc['reg']} | {acc['real']} | {acc['steep']} | {acc['goal']}/{n} | "
                f"{np.median(ms):.2f} |"
            )
    return rows


def main_steep(n_seeds: int) -> None:
    t0 = time.time()
    lines = [
        "## Edge: the steep-surface test (leaves seen edge-on)",
        "",
        f"`python bench/bench_edge.py --steep --seeds {n_seeds}` — start views of seeds "
        f"1–{n_seeds} per scene, noise on, the plant's box on. Counted inside the box (the "
        "planner's domain): P / R of the JUMP_EDGE flags against the simulator's mixed pixels, "
        "false flags and those on surfaces seen at > 78° incidence (noise-free truth at the "
        "pixel centre). The planner (defaults, one view, no fusion): its jump-edge regions of "
        "≥ 20 points, those with ≥ 50 % of their pixels within 1 px of a mixed pixel (at a true "
        "depth edge) and with ≥ 50 % on steep surfaces, and the views with a goal. Machine: "
        f"{os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.1f} (filter wall "
        "times include waiting for a core).",
        "",
    ]
    lines += bench_steep(n_seeds)
    lines += [
        "",
        "A flat card (12 × 12 cm, albedo 0.55) seen from 0.22 m at a steep incidence, noise on "
        "(the simulator's phase noise there is ~3 mm, as large as the range step per pixel): the "
        "share of its pixels flagged, in its interior (≥ 3 px from the outline) and deep interior "
        "(≥ 8 px: the test's stencil, 4 px and 2 parallel lines either side, stays on the card).",
        "",
    ]
    lines += bench_steep_card()
    lines += ["", f"(benchmark run took {time.time() - t0:.0f} s)"]
    out = OUT.parent / "edge_steep.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    if "--steep" in sys.argv:
        i = sys.argv.index("--seeds") if "--seeds" in sys.argv else -1
        main_steep(int(sys.argv[i + 1]) if i >= 0 else 10)
        return
    t0 = time.time()
    frames = sim_frames()
    lines = [
        "## Edge: jump-edge filter and node rate",
        "",
        "`python bench/bench_edge.py` — 200×200 CamCube frames from the simulator (occlusion, "
        f"ambiguity, random plant; 3 seeds each, noise on). Machine: {os.cpu_count()} cores, "
        f"load average at start {os.getloadavg()[0]:.1f}. Target: filter < 1 ms per frame.",
        "",
    ]
    lines += bench_filter(frames)
    lines += [
        "",
        "Edge node as a separate process, frames counted by a subscriber in another process over "
        "loopback Zenoh (TCP, explicit endpoints):",
        "",
    ]
    lines += bench_node(frames)
    lines += ["", f"(benchmark run took {time.time() - t0:.0f} s)"]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    threading.current_thread().name = "bench-edge"
    main()
