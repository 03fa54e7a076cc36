"""Ground truth: leaf planes, areas, visible shares."""

from __future__ import annotations

import math

import numpy as np

from plantnbv.edge.sim import CameraModel, Renderer, camera_rays, make_scene


def test_frontal_unoccluded_leaf_visible_area_matches_true_area() -> None:
    scene = make_scene("single_leaf", seed=0)
    cam = CameraModel.camcube3()
    rend = Renderer(scene, cam)
    T = scene.plants[0].start_pose_world_camera
    truth = rend.leaf_truth()[1]
    leaf = scene.leaf(1)
    # The flat elliptic blade: area of the ellipse (mesh polygon within 2 %).
    assert abs(truth.area_m2 - math.pi * leaf.length_m * leaf.width_m / 4) < 0.02 * truth.area_m2
    vis = rend.visible_samples(T)[1]
    assert abs(vis.sum() * rend.sample_area_m2(1) - truth.area_m2) < 0.05 * truth.area_m2
    # Independent check from the image: sum of the footprints of the pixels labelled leaf 1.
    r = rend.render(T, noise=False)
    d = float(np.linalg.norm(T[:3, 3] - np.array(scene.plants[0].roi_world)))
    corners = camera_rays(cam)["corner"].reshape(cam.height + 1, cam.width + 1, 3)
    p = d * corners / corners[..., 2:3]  # corner rays on the frontal leaf plane z = d
    a = p[:-1, :-1]
    b, c, e = p[:-1, 1:], p[1:, 1:], p[1:, :-1]
    quad = 0.5 * np.linalg.norm(np.cross(c - a, e - b), axis=-1)
    pixel_area = float(quad[r.gt_leaf_id == 1].sum())
    assert abs(pixel_area - truth.area_m2) < 0.05 * truth.area_m2


def test_leaf_truth_plane_of_a_flat_leaf() -> None:
    scene = make_scene("single_leaf", seed=0)
    t = Renderer(scene).leaf_truth()[1]
    assert np.degrees(np.arccos(min(1.0, t.normal_world[2]))) < 0.1
    assert abs(t.offset_m - t.centroid_world[2]) < 1e-6
    assert t.rms_m < 1e-6


def test_bent_leaf_is_only_nearly_planar() -> None:
    scene = make_scene("random", seed=1, n_leaves=12)
    truth = Renderer(scene).leaf_truth()
    rms = np.array([t.rms_m for t in truth.values()])
    assert np.all(rms < 0.005)
    assert np.median(rms) > 1e-4


def test_occlusion_hidden_leaf_share_clearly_below_one() -> None:
    scene = make_scene("occlusion", seed=0)
    rend = Renderer(scene)
    T = scene.plants[0].start_pose_world_camera
    share = rend.visible_share(T)
    target = scene.plants[0].target_leaf_id
    assert target == 2
    assert share[target] < 0.8
    assert share[1] > 0.97
    # Looking from straight above the hidden leaf's uncovered side shows more of it.
    c = rend.leaf_truth()[target].centroid_world
    from plantnbv.common.geometry import look_at

    T2 = look_at(c + np.array([0.0, 0.0, 0.0]) + 0.25 * np.array([0.3, -0.5, 0.81]), c)
    assert rend.visible_share(T2)[target] != share[target]


def test_visible_samples_outside_view_and_behind_camera() -> None:
    scene = make_scene("single_leaf", seed=0)
    rend = Renderer(scene)
    T = scene.plants[0].start_pose_world_camera.copy()
    T_away = T.copy()
    T_away[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # looking up, away from the leaf
    assert rend.visible_samples(T_away)[1].sum() == 0
    T_side = T.copy()
    T_side[:3, 3] += np.array([0.5, 0.0, 0.0])
    assert rend.visible_share(T_side)[1] == 0.0
