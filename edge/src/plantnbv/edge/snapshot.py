"""``plantnbv-edge snapshot``: one simulated frame to .npz, plus the edge's jump-edge figure.

Calls the simulator's :func:`plantnbv.edge.sim.snapshot.snapshot` (which writes the frame .npz of
docs/simulator.md and its own figure: depth, amplitude, mixed-pixel mask, side view), then runs the edge filters on
the frame, adds ``flags`` (H×W uint8) to the .npz so it feeds ``plantnbv-planner plan`` directly,
and writes the PNG: the simulator's panels on top, and below them the paper's Fig. 1(c) view —
the amplitude image with the detected jump-edge pixels drawn — the detections against the
ground-truth mixed pixels, and a side view of the 3-D points with the jump-edge points marked.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from plantnbv.common.geometry import backproject, pixel_rays
from plantnbv.common.messages import PixelFlag
from plantnbv.edge.camera_sim import import_sim
from plantnbv.edge.config import flags_of_arrays, with_world_box
from plantnbv.edge.filters import FilterParams
from plantnbv.edge.side_view import plot_side_view


def snapshot_with_jump_edges(
    scene: str,
    seed: int,
    pose_path: str | Path | None,
    out_npz: str | Path,
    png_path: str | Path | None = None,
    camera_file: str | Path | None = None,
    params: FilterParams | None = None,
) -> Path:
    """Render, filter and write one frame (see the module docstring). Returns the .npz path."""
    import_sim()  # a clear error naming the extra when the simulator is missing
    from plantnbv.edge.sim.snapshot import snapshot

    out = Path(out_npz)
    with tempfile.TemporaryDirectory() as tmp:
        sim_png = Path(tmp) / "sim.png" if png_path else None
        snapshot(scene, seed, pose_path, out, sim_png, camera_file=camera_file)
        with np.load(out, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        p = params or FilterParams()
        if "box_world" in data and not p.has_box:
            p = with_world_box(p, data["box_world"])
        data["flags"] = flags_of_arrays(data, p)
        np.savez_compressed(out, **data)
        if png_path:
            write_jump_edge_png(data, Path(png_path), sim_png, title=f"{scene} seed {seed}")
    return out


def write_jump_edge_png(
    data: dict, path: Path, sim_png: Path | None = None, title: str = ""
) -> Path:
    """The figure: the simulator's panels (if given) above the edge's jump-edge panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depth = np.asarray(data["depth_m"])
    amp = np.asarray(data["amplitude"])
    flags = np.asarray(data["flags"])
    jump = (flags & PixelFlag.JUMP_EDGE) > 0
    gt = np.asarray(data["gt_mixed"], dtype=bool) if "gt_mixed" in data else None
    has_sim = sim_png is not None and sim_png.is_file()
    rows = 2 if has_sim else 1
    fig = plt.figure(figsize=(17, 4.6 * rows))
    if has_sim:
        top = fig.add_subplot(rows, 1, 1)
        top.imshow(plt.imread(str(sim_png)))
        top.set_axis_off()
    axes = [fig.add_subplot(rows, 3, 3 * (rows - 1) + i + 1) for i in range(3)]

    # (c) of the paper's Fig. 1: the amplitude image with the jump-edge pixels drawn
    lo, hi = np.nanpercentile(amp, [1, 99]) if np.isfinite(amp).any() else (0.0, 1.0)
    grey = np.clip((amp - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = np.repeat(np.nan_to_num(grey)[..., None], 3, axis=-1)
    rgb[jump] = (1.0, 0.85, 0.0)
    axes[0].imshow(rgb)
    axes[0].set_title(f"amplitude with jump-edge pixels ({int(jump.sum())}, yellow)")

    if gt is not None:
        cmp = np.zeros(depth.shape + (3,))
        cmp[..., :] = 0.15
        cmp[jump & gt] = (0.1, 0.85, 0.1)
        cmp[jump & ~gt] = (0.95, 0.1, 0.1)
        cmp[~jump & gt] = (0.2, 0.4, 1.0)
        tp, fp, fn = int((jump & gt).sum()), int((jump & ~gt).sum()), int((~jump & gt).sum())
        prec = tp / max(tp + fp, 1)
        rec = tp / max(tp + fn, 1)
        axes[1].imshow(cmp)
        axes[1].set_title(
            f"vs ground truth: hit {tp} (green), false {fp} (red), missed {fn} (blue)\n"
            f"precision {prec:.2f}, recall {rec:.2f}"
        )
    else:
        axes[1].imshow(jump, cmap="gray")
        axes[1].set_title("jump-edge mask")
    for a in axes[:2]:
        a.set_xticks([])
        a.set_yticks([])

    K = np.asarray(data["K"], dtype=np.float64)
    dist = data.get("distortion")
    T = np.asarray(data["T_world_camera"], dtype=np.float64)
    h, w = depth.shape
    pts = backproject(depth, pixel_rays(K, dist, h, w))
    ok = np.isfinite(depth)
    plot_side_view(
        axes[2],
        T,
        pts[ok],
        jump[ok],
        point_colour="0.55",
        marked_size=2.0,
        marked_colour="tab:orange",
        marked_label="jump edge",
        title="side view: jump-edge points (kept, flagged)",
        markerscale=5,
    )
    if title and not has_sim:  # the simulator's panels carry the title already
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
