"""Simulator frames for the planner tests (the simulator and the edge filter are optional)."""

from __future__ import annotations

import pytest

sim = pytest.importorskip("plantnbv.edge.sim")
filters = pytest.importorskip("plantnbv.edge.filters")


def sim_frame(name: str, seed: int = 0):
    """The start view of a named scene, rendered and filtered: (scene, renderer, render, flags).

    The jump-edge settings are pinned to the ones these tests were measured with (10°,
    8 neighbours; docs/planner.md), with the plant's box.
    """
    scene = sim.make_scene(name, seed=seed)
    rd = sim.Renderer(scene, sim.CameraModel.camcube3())
    plant = scene.plants[0]
    r = rd.render(plant.start_pose_world_camera, seed=seed)
    box = plant.box_world
    fp = filters.FilterParams(
        box_min_m=tuple(box[0]), box_max_m=tuple(box[1]), threshold_deg=10.0, neighbourhood=8
    )
    fl = filters.compute_flags(
        r.depth_m, r.amplitude, r.K, r.distortion, r.T_world_camera, fp, saturated=r.saturated
    )
    return scene, rd, r, fl
