"""Figure panels like the paper's Fig. 6/7: amplitude, jump-edge contours, planes, 3-D points.

matplotlib is optional (extra ``viz``); it is imported only here, and only when a figure is drawn.
:func:`draw_row` fills one row of four axes, so a demo can stack a "before" and an "after" row
(:func:`save_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plantnbv.planner.errors import PlannerError
from plantnbv.planner.segmentation import JUMP_EDGE


@dataclass(frozen=True, eq=False)
class FigureRow:
    """What one row shows: the frame's arrays and the planner's result on it."""

    amplitude: np.ndarray
    flags: np.ndarray
    labels: np.ndarray
    points_m: np.ndarray  # (H, W, 3) camera frame
    regions: tuple = ()  # JumpRegion objects (camera frame)
    title: str = ""


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise PlannerError("figures need matplotlib: pip install 'plantnbv-planner[viz]'") from exc
    return plt


def label_colours(labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB image of leaf labels (0 = black), stable colours per id."""
    rng = np.random.default_rng(7)
    n = int(labels.max()) + 1
    lut = rng.uniform(0.25, 1.0, size=(max(n, 2), 3))
    lut[0] = 0.0
    return lut[labels]


def draw_row(axes, row: FigureRow) -> None:
    """Draw the four panels of ``row`` into four matplotlib axes (the last one 3-D)."""
    a0, a1, a2, a3 = axes
    amp = np.nan_to_num(row.amplitude.astype(np.float64), nan=0.0)
    hi = np.percentile(amp, 99) if np.any(amp > 0) else 1.0
    a0.imshow(amp, cmap="gray", vmin=0, vmax=hi)
    a0.set_title(f"{row.title} amplitude".strip())
    jump = (row.flags & JUMP_EDGE) != 0
    a1.imshow(amp, cmap="gray", vmin=0, vmax=hi)
    if jump.any():
        a1.contour(jump.astype(float), levels=[0.5], colors="white", linewidths=0.6)
    for r in row.regions:
        colour = "tab:red" if r.kind == "occlusion" else "tab:cyan"
        a1.plot(r.pixels[:, 1], r.pixels[:, 0], ".", ms=1.5, color=colour)
    a1.set_title("jump edges (regions: red occl., cyan amb.)", fontsize=8)
    a2.imshow(label_colours(row.labels))
    a2.set_title(f"plane segments ({int(row.labels.max())})")
    for a in (a0, a1, a2):
        a.set_xticks([])
        a.set_yticks([])
    pts = row.points_m
    leaf = (row.labels > 0) & np.all(np.isfinite(pts), axis=-1)
    sub = np.flatnonzero(leaf.ravel())[::7]
    flat = pts.reshape(-1, 3)
    cols = label_colours(row.labels).reshape(-1, 3)
    a3.scatter(flat[sub, 0], flat[sub, 2], -flat[sub, 1], s=0.5, c=cols[sub], alpha=0.5)
    inbox = (row.flags & 4) == 0
    jsel = np.flatnonzero((jump & inbox & np.all(np.isfinite(pts), axis=-1)).ravel())
    a3.scatter(flat[jsel, 0], flat[jsel, 2], -flat[jsel, 1], s=1.0, c="tab:blue")
    for r in row.regions:
        m = r.median_point_m
        a3.scatter([m[0]], [m[2]], [-m[1]], s=30, c="tab:red", marker="x")
    a3.set_title("3-D: leaves, jump-edge points (blue)", fontsize=8)
    a3.set_xlabel("x [m]")
    a3.set_ylabel("z [m]")
    a3.set_zlabel("-y [m]")


def save_rows(path: str | Path, rows: list[FigureRow], dpi: int = 110) -> Path:
    """Write a PNG with one row of four panels per :class:`FigureRow`."""
    plt = _pyplot()
    fig = plt.figure(figsize=(13, 3.4 * len(rows)))
    for i, row in enumerate(rows):
        axes = [fig.add_subplot(len(rows), 4, 4 * i + k + 1) for k in range(3)]
        axes.append(fig.add_subplot(len(rows), 4, 4 * i + 4, projection="3d"))
        draw_row(axes, row)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
