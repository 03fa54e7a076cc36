"""The demo's figures (the paper's Fig. 6 and 7), drawn from what the planner published.

Each row is one planned view: the amplitude image with the jump-edge pixels (the Frame's
flags) and the published regions (a marker at each Region's median point, projected into the
image, coloured by its published kind); the published segment labels with a legend of segment
colours; and a 3-D view of the view's leaf points in the world frame with the camera, and, when
the planner sent a goal from that view, the next view: the rotation axis through the pivot, the
arc the camera travels and the goal camera.

* ``fig-occlusion.png``: the start view (with the next view) and the last planned view;
* ``fig-ambiguity.png``: the start view and the view in which the merged leaves were split
  (from the ground-truth check), else the last one.

Nothing is recomputed: labels, regions and goals are the recorded Segmentation and NBVGoal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from plantnbv.common.geometry import (
    backproject,
    invert_pose,
    pixel_rays,
    project,
    rotate_pose_about,
    transform_points,
)
from plantnbv.common.messages import Frame, NBVGoal, PixelFlag, RegionKind, Segmentation

FONT_SIZE = 8
KIND_COLOURS: dict[str, str] = {RegionKind.OCCLUSION: "tab:red", RegionKind.AMBIGUITY: "tab:cyan"}
ARC_SAMPLES = 24
POINT_STRIDE = 5  # every n-th leaf pixel in the 3-D panel


@dataclass(frozen=True, eq=False)
class View:
    """One planned view: the frame, what the planner published on it, and its goal if any."""

    frame: Frame
    segmentation: Segmentation
    goal: NBVGoal | None
    title: str


def segment_colours(n_labels: int) -> np.ndarray:
    """(n_labels + 1, 3) RGB, label 0 (no leaf) black; the same colour per label in every panel."""
    lut = matplotlib.colormaps["tab20"](np.arange(max(n_labels, 1)) % 20)[:, :3]
    return np.vstack([np.zeros(3), lut])


def _region_pixels(view: View) -> list[tuple[str, np.ndarray]]:
    """(kind, (u, v) pixel) of each published region whose median point is in front of it."""
    T_camera_world = invert_pose(view.frame.T_world_camera)
    out = []
    for r in view.segmentation.regions:
        p_cam = transform_points(T_camera_world, np.asarray(r.median_point_m)[None])
        if p_cam[0, 2] > 0:
            uv = project(p_cam, view.frame.K, view.frame.distortion)[0]
            out.append((str(r.kind), uv))
    return out


def _draw_image_panels(ax_amp: Any, ax_seg: Any, view: View, lut: np.ndarray) -> None:
    f, seg = view.frame, view.segmentation
    amp = np.nan_to_num(f.amplitude.astype(np.float64), nan=0.0)
    hi = float(np.percentile(amp, 99)) if np.any(amp > 0) else 1.0
    ax_amp.imshow(amp, cmap="gray", vmin=0, vmax=hi)
    jump = ((f.flags & PixelFlag.JUMP_EDGE) != 0) & ((f.flags & PixelFlag.OUT_OF_BOX) == 0)
    if jump.any():
        ax_amp.contour(jump.astype(float), levels=[0.5], colors="yellow", linewidths=0.5)
    for kind, uv in _region_pixels(view):
        ax_amp.plot(uv[0], uv[1], "o", ms=7, mfc="none", mew=1.5, color=KIND_COLOURS[kind])
    ax_amp.set_title(f"{view.title}: amplitude, jump edges, regions")
    labels = np.asarray(seg.labels).astype(np.int64)
    ax_seg.imshow(lut[np.clip(labels, 0, len(lut) - 1)])
    n = len(seg.leaves)
    ax_seg.set_title(f"published segments ({n} {'leaf' if n == 1 else 'leaves'})")
    for ax in (ax_amp, ax_seg):
        ax.set_xticks([])
        ax.set_yticks([])
    present = [int(i) for i in np.unique(labels) if i > 0]
    handles = [Patch(color=lut[i], label=f"segment {i}") for i in present[:12]]
    if handles:
        ax_seg.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)


def next_view_arc(goal: NBVGoal, T_world_camera: np.ndarray) -> np.ndarray:
    """(ARC_SAMPLES, 3) camera centres along the goal's rotation about its axis through its pivot."""
    fractions = np.linspace(0.0, 1.0, ARC_SAMPLES)
    return np.array(
        [
            rotate_pose_about(T_world_camera, goal.axis, a * goal.angle_rad, goal.pivot_m)[:3, 3]
            for a in fractions
        ]
    )


def _draw_3d_panel(ax: Any, view: View, lut: np.ndarray) -> None:
    f = view.frame
    labels = np.asarray(view.segmentation.labels).astype(np.int64)
    rays = pixel_rays(f.K, f.distortion, f.height, f.width)
    pts_cam = backproject(f.depth_m.astype(np.float64), rays)
    leaf = (labels > 0) & np.all(np.isfinite(pts_cam), axis=-1)
    idx = np.flatnonzero(leaf.ravel())[::POINT_STRIDE]
    pts = transform_points(f.T_world_camera, pts_cam.reshape(-1, 3)[idx])
    cols = lut[np.clip(labels.ravel()[idx], 0, len(lut) - 1)]
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=0.6, c=cols, alpha=0.6)
    cam = f.T_world_camera[:3, 3]
    ax.scatter(*cam, s=40, c="black", marker="^", label="camera")
    g = view.goal
    if g is not None:
        arc = next_view_arc(g, f.T_world_camera)
        ax.plot(arc[:, 0], arc[:, 1], arc[:, 2], "-", color="tab:orange", label="arc")
        goal_cam = np.asarray(g.T_world_camera_goal)[:3, 3]
        ax.scatter(*goal_cam, s=40, c="tab:orange", marker="^", label="next view")
        axis = np.asarray(g.axis) / max(float(np.linalg.norm(g.axis)), 1e-12)
        half = 0.6 * max(float(np.linalg.norm(cam - g.pivot_m)), 0.05)
        ends = np.stack([g.pivot_m - half * axis, g.pivot_m + half * axis])
        ax.plot(ends[:, 0], ends[:, 1], ends[:, 2], "--", color="tab:green", label="rotation axis")
        ax.scatter(*g.pivot_m, s=25, c="tab:green", marker="x", label="pivot")
        ax.set_title(f"next view: {np.degrees(g.angle_rad):+.0f}° about the axis")
    else:
        ax.set_title("3-D leaf points (world)")
    ax.legend(loc="upper left", frameon=False)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def save_views(path: str | Path, views: list[View], title: str) -> Path:
    """Write one row of three panels per view, with a title, one font size and legends."""
    n_labels = max(int(np.asarray(v.segmentation.labels).max(initial=0)) for v in views)
    lut = segment_colours(n_labels)
    with matplotlib.rc_context({"font.size": FONT_SIZE, "axes.titlesize": FONT_SIZE}):
        fig = Figure(figsize=(13, 3.8 * len(views)))
        for i, view in enumerate(views):
            a_amp = fig.add_subplot(len(views), 3, 3 * i + 1)
            a_seg = fig.add_subplot(len(views), 3, 3 * i + 2)
            a_3d = fig.add_subplot(len(views), 3, 3 * i + 3, projection="3d")
            _draw_image_panels(a_amp, a_seg, view, lut)
            _draw_3d_panel(a_3d, view, lut)
        kinds = [Patch(color=c, label=f"{k} region") for k, c in KIND_COLOURS.items()]
        fig.legend(handles=kinds, loc="lower center", ncol=len(kinds), frameon=False)
        fig.suptitle(title)
        fig.tight_layout(rect=(0, 0.04, 1, 0.96))
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
    return out


def scene_views(
    planned: list[tuple[Segmentation, Frame | None]],
    goals: list[NBVGoal],
    after_view: int | None = None,
) -> list[View]:
    """The rows of a scene's figure: the start view and ``after_view`` (default: the last one).

    Args:
        planned: (Segmentation, the Frame it was computed from) per planned view, in order.
        goals: the goals the planner sent (matched to their view by ``frame_seq``).
        after_view: index into ``planned`` of the "after" row.
    """
    by_frame = {g.frame_seq: g for g in goals}
    have = [(k, s, f) for k, (s, f) in enumerate(planned) if f is not None]
    if not have:
        return []
    first = have[0]
    chosen = [first]
    target = len(planned) - 1 if after_view is None else after_view
    after = next((h for h in reversed(have) if h[0] <= target), None)
    if after is not None and after[0] != first[0]:
        chosen.append(after)
    views = []
    for k, s, f in chosen:
        assert f is not None
        title = "start view" if k == 0 else f"view {k}"
        views.append(View(f, s, by_frame.get(s.frame_seq), title))
    return views
