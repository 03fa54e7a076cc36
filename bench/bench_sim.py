"""Benchmark of the ToF simulator: render time per 200×200 frame (writes docs/bench/sim.md).

Run: ``python bench/bench_sim.py`` (``--quick``: only the default renderer on the ``plant``
scenes and two references, to docs/bench/sim_plant.md). Measured in one run, side by side:
- the simulator at 1×1, 4×4 and 8×8 sub-rays per pixel, adaptive (default) and full
  supersampling, for the ``occlusion`` scene, a 30-leaf ``random`` plant and two 60-leaf
  ``plant`` scenes (mixed leaf shapes; compound leaves, the most edges), noise on;
- baseline 1: a 1-ray pinhole depth render (one open3d cast, z = t·d_z, no phasors, no noise);
- baseline 2: the unvectorised per-pixel phasor sum (a Python loop over pixels and sub-rays on
  the same cast results), timed on 2,000 pixels and scaled to the frame.
Also: how many pixels the adaptive renderer supersamples, and its agreement with full
supersampling (mixed mask agreement, depth difference on pure pixels).
"""

from __future__ import annotations

import cmath
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from plantnbv.edge.sim import CameraModel, Renderer, camera_rays, make_scene

LOAD0 = 0.0
OUT = Path(__file__).resolve().parents[1] / "docs" / "bench" / "sim.md"
sys.path.insert(0, str(OUT.parents[2] / "tests"))
from helpers.bench_doc import write_bench_doc  # noqa: E402


def _time(fn, n: int) -> tuple[float, float, float]:
    """Median and p90 wall ms, and median process CPU ms (all threads)."""
    fn()  # warm-up (ray caches)
    ts, cs = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
        cs.append((time.process_time() - c) * 1e3)
    return statistics.median(ts), float(np.percentile(ts, 90)), statistics.median(cs)


def _pinhole(rend: Renderer, T: np.ndarray) -> np.ndarray:
    cam = rend.camera
    d = camera_rays(cam)["centre"]
    rays = np.empty((len(d), 6), np.float32)
    rays[:, :3] = T[:3, 3]
    rays[:, 3:] = d @ T[:3, :3].T
    t = rend._rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return (t * d[:, 2]).reshape(cam.height, cam.width)


def _loop_phasor(rend: Renderer, T: np.ndarray, n_px: int = 2000) -> float:
    """Per-pixel Python phasor sum over sub-rays (cast once, vectorised); ms for n_px pixels."""
    cam = rend.camera
    S = cam.supersample
    sub = camera_rays(cam)["sub"][:n_px].reshape(-1, 3).astype(np.float64)
    c = rend._cast(T[:3, 3], sub @ T[:3, :3].T)
    a, ph = rend._returns(c)
    a = a.reshape(n_px, S * S).tolist()
    ph = ph.reshape(n_px, S * S).tolist()
    t0 = time.perf_counter()
    out = []
    for i in range(n_px):
        p = 0j
        for k in range(S * S):
            p += a[i][k] * cmath.exp(1j * ph[i][k])
        out.append((cmath.phase(p) % (2 * math.pi)) / cam.phase_per_m)
    return (time.perf_counter() - t0) * 1e3


def main_quick() -> int:
    """``--quick``: the default renderer (adaptive 4×4) only, with the scene costs that go with
    it (generation, renderer build, sub-sampled pixels), written to docs/bench/sim_plant.md."""
    load0 = os.getloadavg()[0]
    specs = [
        ("occlusion", "occlusion", 0, {}),
        ("random 30 leaves", "random", 0, {"n_leaves": 30}),
        ("plant 60 leaves (mixed shapes)", "plant", 1, {"n_leaves": 60, "leaf_type": "mixed"}),
        ("plant 60 leaves (compound)", "plant", 1, {"n_leaves": 60, "leaf_type": "compound"}),
        ("plant seeds 1–5 (10–60 leaves)", "plant", None, {}),
    ]
    lines = [
        "## ToF simulator: the `plant` scenes at the default supersampling",
        "",
        "`python bench/bench_sim.py --quick` — adaptive 4×4 (the default camera), noise on, "
        f"200×200. {os.cpu_count()} cores, open3d {o3d.__version__}, load average "
        f"{load0:.1f} at the start (wall times include waiting for a core; the CPU time of all "
        "threads and the ratio to the 30-leaf `random` plant measured in the same run are the "
        "load-robust figures). Target ≤ 60 ms for a 60-leaf plant.",
        "",
        "| scene | median wall ms | median CPU ms | ratio to random 30 (CPU) | supersampled px | "
        "triangles | make_scene ms | Renderer() ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    ref = None
    for name, kind, seed, params in specs:
        seeds = [seed] if seed is not None else [1, 2, 3, 4, 5]
        wall, cpu, sub, tris, gen, build = [], [], [], [], [], []
        for sd in seeds:
            c0 = time.perf_counter()
            scene = make_scene(kind, seed=sd, **params)
            gen.append((time.perf_counter() - c0) * 1e3)
            c0 = time.perf_counter()
            rend = Renderer(scene, CameraModel.camcube3())
            build.append((time.perf_counter() - c0) * 1e3)
            T = scene.plants[0].start_pose_world_camera
            med, _, c = _time(lambda r=rend, T=T: r.render(T, seed=1), 10)
            wall.append(med)
            cpu.append(c)
            rays = camera_rays(rend.camera)
            hits = rend._cast(T[:3, 3], rays["pass1"] @ T[:3, :3].T)
            n_px = rend.camera.width * rend.camera.height
            sub.append(rend._complex_pixels(hits, rays, n_px, T[:3, :3]).size)
            tris.append(rend.n_triangles)
        c_med = statistics.median(cpu)
        if ref is None and kind == "random":
            ref = c_med
        ratio = "–" if ref is None else f"{c_med / ref:.2f}"
        lines.append(
            f"| {name} | {statistics.median(wall):.1f} | {c_med:.1f} | {ratio} | "
            f"{int(statistics.median(sub))} | {int(statistics.median(tris))} | "
            f"{statistics.median(gen):.0f} | {statistics.median(build):.0f} |"
        )
    lines += ["", f"Load average at the end: {os.getloadavg()[0]:.1f}.", ""]
    out = OUT.parent / "sim_plant.md"
    write_bench_doc(out, lines)
    return 0


def main() -> int:
    global LOAD0
    if "--quick" in sys.argv:
        return main_quick()
    LOAD0 = os.getloadavg()[0]
    scenes = {
        "occlusion": make_scene("occlusion", seed=0),
        "random 30 leaves": make_scene("random", seed=0, n_leaves=30),
        "plant 60 leaves (mixed shapes)": make_scene(
            "plant", seed=1, n_leaves=60, leaf_type="mixed"
        ),
        "plant 60 leaves (compound)": make_scene(
            "plant", seed=1, n_leaves=60, leaf_type="compound"
        ),
    }
    rows = []
    extra = []
    for name, scene in scenes.items():
        T = scene.plants[0].start_pose_world_camera
        base = Renderer(scene, CameraModel.camcube3(supersample=1))
        med, p90, cpu = _time(lambda b=base, T=T: _pinhole(b, T), 20)
        rows.append((name, "baseline: 1-ray pinhole depth (no phasor)", "1×1", med, p90, cpu))
        for S in (1, 4, 8):
            for adaptive in (True, False) if S > 1 else (True,):
                cam = CameraModel.camcube3(supersample=S, adaptive=adaptive)
                rend = Renderer(scene, cam)
                n = 20 if S < 8 else 8
                med, p90, cpu = _time(lambda r=rend, T=T: r.render(T, seed=1), n)
                mode = "adaptive" if adaptive and S > 1 else ("full" if S > 1 else "1 ray")
                rows.append((name, f"simulator ({mode})", f"{S}×{S}", med, p90, cpu))
        cam4 = CameraModel.camcube3(supersample=4, adaptive=False)
        loop_ms = _loop_phasor(Renderer(scene, cam4), T) * (200 * 200 / 2000)
        rows.append(
            (
                name,
                "baseline: per-pixel Python phasor loop (sums only)",
                "4×4",
                loop_ms,
                float("nan"),
                float("nan"),
            )
        )
        ra = Renderer(scene, CameraModel.camcube3()).render(T, noise=False)
        rf = Renderer(scene, cam4).render(T, noise=False)
        pure = ~(ra.gt_mixed | rf.gt_mixed)
        extra.append(
            f"| {name} | {int(rf.gt_mixed.sum())} | {np.mean(ra.gt_mixed == rf.gt_mixed) * 100:.3f} % "
            f"| {np.nanmax(np.abs(ra.depth_m[pure] - rf.depth_m[pure])) * 1e3:.4f} | "
            f"{Renderer(scene).n_triangles} |"
        )
    load = os.getloadavg()
    load0 = LOAD0
    lines = [
        "## ToF simulator (`plantnbv.edge.sim`)",
        "",
        f"Render time per 200×200 frame, noise on, {os.cpu_count()} cores, open3d {o3d.__version__}; "
        f"load average {load0:.1f} at the start and {load[0]:.1f} at the end of the run (under "
        "load, wall times include waiting for a core; CPU time is the load-robust figure). "
        "Target ≤ 33 ms at 4×4 (the camera's 30 fps); ≤ 60 ms for a 60-leaf `plant`.",
        "",
        "| scene | renderer | sub-rays | median wall ms | p90 wall ms | median CPU ms (all threads) |",
        "|---|---|---|---:|---:|---:|",
    ]
    for name, what, s, med, p90, cpu in rows:
        p = "–" if math.isnan(p90) else f"{p90:.1f}"
        c = "–" if math.isnan(cpu) else f"{cpu:.1f}"
        lines.append(f"| {name} | {what} | {s} | {med:.1f} | {p} | {c} |")
    lines += [
        "",
        "Adaptive vs full 4×4 supersampling (noise off): mixed pixels (full), agreement of the mixed "
        "mask, worst depth difference on pixels pure in both, scene triangles.",
        "",
        "| scene | mixed px | mask agreement | max Δdepth pure [mm] | triangles |",
        "|---|---:|---:|---:|---:|",
        *extra,
        "",
        "The per-pixel loop baseline times only the phasor sums (the rays are cast vectorised "
        "beforehand), on 2,000 pixels, scaled ×20 to the frame.",
        "",
    ]
    write_bench_doc(OUT, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
