"""The side-view panel of the edge's snapshot PNGs (simulator and jump-edge snapshots)."""

from __future__ import annotations

from typing import Any

import numpy as np

from plantnbv.common.geometry import transform_points


def plot_side_view(
    ax: Any,
    T_world_camera: np.ndarray,
    points_camera_m: np.ndarray,
    marked: np.ndarray,
    *,
    point_colour: str,
    marked_size: float,
    marked_colour: str,
    marked_label: str,
    title: str,
    markerscale: float,
) -> None:
    """Scatter points in the world frame seen from the side, the ``marked`` ones highlighted.

    Args:
        ax: a matplotlib Axes.
        T_world_camera: 4×4 camera pose.
        points_camera_m: (N, 3) finite points in the camera frame [m].
        marked: (N,) bool, the points drawn in ``marked_colour``.
        point_colour: colour of the other points.
        marked_size: marker size of the marked points.
        marked_colour: colour of the marked points.
        marked_label: legend label of the marked points.
        title: the panel title.
        markerscale: legend marker scale.
    """
    pw = transform_points(T_world_camera, points_camera_m)
    # The horizontal axis is the camera's x, so the view is from the side.
    xw = pw @ T_world_camera[:3, 0]
    ax.scatter(xw[~marked], pw[~marked, 2], s=0.3, c=point_colour, rasterized=True, label="points")
    ax.scatter(
        xw[marked],
        pw[marked, 2],
        s=marked_size,
        c=marked_colour,
        rasterized=True,
        label=marked_label,
    )
    ax.set_xlabel("along camera x [m]")
    ax.set_ylabel("world z [m]")
    ax.set_title(title)
    ax.legend(loc="upper right", markerscale=markerscale, fontsize=8)
