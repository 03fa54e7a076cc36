"""Simulator geometry: a flat plane renders at the right depth, normal and back-projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plantnbv.common.geometry import backproject, look_at, pixel_rays, transform_points
from plantnbv.edge.sim import CameraModel, Environment, Renderer, Scene, camera_rays


def _table_scene() -> Scene:
    return Scene(
        name="plane",
        seed=0,
        leaves=(),
        plants=(),
        environment=Environment(wall_x_m=None, table_size_m=5.0),
    )


def _tilted_pose(height_m: float, tilt_deg: float) -> np.ndarray:
    t = math.radians(tilt_deg)
    target = np.array([0.55, 0.0, 0.0])
    eye = target + height_m / math.cos(t) * np.array([-math.sin(t), 0.0, math.cos(t)])
    return look_at(eye, target, up_world=(0.0, 0.0, 1.0) if tilt_deg > 0 else (1.0, 0.0, 0.0))


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 55.0])
@pytest.mark.parametrize("distortion", [True, False])
def test_plane_depth_normal_and_backprojection(tilt_deg: float, distortion: bool) -> None:
    cam = CameraModel.camcube3(distortion_enabled=distortion)
    T = _tilted_pose(0.3, tilt_deg)
    r = Renderer(_table_scene(), cam).render(T, noise=False)
    rays = pixel_rays(cam.K, cam.distortion_coeffs, cam.height, cam.width)
    # Analytic z-depth of the table plane z = 0 along each pixel-centre ray.
    d_world = rays.reshape(-1, 3) @ T[:3, :3].T
    expected = (-T[2, 3] / d_world[:, 2]).reshape(cam.height, cam.width)
    assert np.all(np.isfinite(r.depth_m))
    assert np.max(np.abs(r.depth_m - expected)) < 1e-3
    pts_world = transform_points(T, backproject(r.depth_m, rays).reshape(-1, 3))
    assert np.max(np.abs(pts_world[:, 2])) < 1e-3
    c = pts_world.mean(axis=0)
    n = np.linalg.svd(pts_world - c, full_matrices=False)[2][2]
    angle = math.degrees(math.acos(min(1.0, abs(n[2]))))
    assert angle < 0.5
    assert not r.gt_mixed.any()
    assert np.all(r.gt_leaf_id == 0)


def test_depth_is_z_not_radial_range() -> None:
    cam = CameraModel.camcube3()
    r = Renderer(_table_scene(), cam).render(_tilted_pose(0.3, 0.0), noise=False)
    # Frontal plane: z-depth is the same at the centre and in the corners, radial range is not.
    assert abs(float(r.depth_m[0, 0]) - 0.3) < 1e-4
    assert abs(float(r.depth_m[100, 100]) - 0.3) < 1e-4


def test_subpixel_rays_lie_inside_their_pixel() -> None:
    cam = CameraModel.camcube3(supersample=4)
    rays = camera_rays(cam)
    sub = rays["sub"].astype(np.float64)
    from plantnbv.common.geometry import project

    uv = project(sub.reshape(-1, 3), cam.K, cam.distortion_coeffs).reshape(-1, 16, 2)
    v, u = np.divmod(np.arange(cam.height * cam.width), cam.width)
    assert np.max(np.abs(uv[..., 0] - u[:, None])) < 0.5
    assert np.max(np.abs(uv[..., 1] - v[:, None])) < 0.5
    # ... and their mean is the pixel centre's ray (to a small fraction of a pixel).
    assert np.max(np.abs(uv.mean(axis=1) - np.stack([u, v], -1))) < 1e-3
