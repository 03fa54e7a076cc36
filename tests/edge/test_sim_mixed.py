"""Mixed (flying) pixels arise from the phasor sum over the pixel footprint, and noise physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plantnbv.common.geometry import backproject, look_at, pixel_rays
from plantnbv.edge.sim import (
    SPEED_OF_LIGHT_M_S,
    CameraModel,
    Environment,
    LeafSpec,
    Renderer,
    Scene,
    make_scene,
)

H_CAM = 0.40  # camera height above the table [m]
H_CARD = 0.20  # card height [m]


def _card_scene(albedo: float = 0.55, x_edge: float = 0.55) -> Scene:
    """A flat rectangular card (z = H_CARD, x >= x_edge) over the table, no wall."""
    card = LeafSpec(
        id=1, plant_index=0, base_world=(x_edge, 0.0, H_CARD), yaw_rad=0.0, pitch_rad=0.0,
        length_m=0.3, width_m=0.3, shape="rectangle", albedo=albedo,
    )  # fmt: skip
    from plantnbv.edge.sim import PlantSpec

    plant = PlantSpec(
        index=0, pot_center_world=(0.55, 0.0, 0.0), roi_world=(0.55, 0.0, H_CARD),
        start_pose_world_camera=np.eye(4), box_world=np.array([[0, -1, 0.1], [1, 1, 0.3]]),
        leaf_ids=(1,), has_pot=False,
    )  # fmt: skip
    return Scene("card", 0, (card,), (plant,), Environment(wall_x_m=None, table_size_m=3.0))


def _down_pose(x: float = 0.55, y: float = 0.0) -> np.ndarray:
    return look_at([x, y, H_CAM], [x, y, 0.0], up_world=(1.0, 0.0, 0.0))


def _single_leaf_setup(supersample: int, adaptive: bool = True):
    scene = make_scene("single_leaf", seed=0)
    cam = CameraModel.camcube3(supersample=supersample, adaptive=adaptive)
    T = scene.plants[0].start_pose_world_camera
    leaf_depth = float(np.linalg.norm(T[:3, 3] - np.array(scene.plants[0].roi_world)))
    table_depth = float(T[2, 3])
    return scene, cam, T, leaf_depth, table_depth


def test_edge_pixels_lie_strictly_between_surfaces_on_their_rays() -> None:
    scene, cam, T, d_leaf, d_table = _single_leaf_setup(4)
    r = Renderer(scene, cam).render(T, noise=False)
    mixed = r.gt_mixed
    assert mixed.sum() > 100
    z = r.depth_m[mixed]
    assert np.all(z > d_leaf + 1e-4)
    assert np.all(z < d_table - 1e-4)
    rays = pixel_rays(r.K, r.distortion, *r.depth_m.shape)
    p = backproject(r.depth_m, rays)[mixed]
    ray_dirs = rays[mixed] / np.linalg.norm(rays[mixed], axis=1, keepdims=True)
    off_ray = np.linalg.norm(np.cross(p, ray_dirs), axis=1)
    assert np.max(off_ray) < 1e-9
    # Pure pixels stay on their surfaces.
    pure_leaf = (r.gt_leaf_id == 1) & ~mixed
    assert np.max(np.abs(r.depth_m[pure_leaf] - d_leaf)) < 1e-3


def _flying_count(supersample: int, adaptive: bool) -> int:
    scene, cam, T, d_leaf, d_table = _single_leaf_setup(supersample, adaptive)
    z = Renderer(scene, cam).render(T, noise=False).depth_m
    return int(np.sum((z > d_leaf + 2e-3) & (z < d_table - 2e-3)))


def test_flying_pixel_count_grows_with_supersampling() -> None:
    counts = [_flying_count(s, True) for s in (1, 2, 4, 8)]
    assert counts[0] == 0
    assert counts[1] < counts[2] <= counts[3]
    assert counts[2] > 100
    full = [_flying_count(s, False) for s in (1, 2, 4)]
    assert full[0] == 0 < full[1] < full[2]


def test_one_sample_has_no_mixed_ground_truth() -> None:
    scene, cam, T, *_ = _single_leaf_setup(1)
    assert not Renderer(scene, cam).render(T, noise=False).gt_mixed.any()


def test_deterministic_without_noise_and_seeded_with_noise() -> None:
    scene = make_scene("occlusion", seed=0)
    rend = Renderer(scene, CameraModel.camcube3())
    T = scene.plants[0].start_pose_world_camera
    a, b = rend.render(T, noise=False), rend.render(T, noise=False, seed=5)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(a.amplitude, b.amplitude)
    n1, n2, n3 = rend.render(T, seed=1), rend.render(T, seed=1), rend.render(T, seed=2)
    np.testing.assert_array_equal(n1.depth_m, n2.depth_m)
    assert not np.array_equal(n1.depth_m, n3.depth_m)


@pytest.mark.parametrize("card_rows", [1, 2, 3])
@pytest.mark.parametrize("adaptive", [True, False])
def test_two_surface_phasor_mix_matches_hand_computation(card_rows: int, adaptive: bool) -> None:
    """A pixel whose 4×4 footprint is split card/table in known proportions (k of 4 sub-rows)."""
    cam = CameraModel.camcube3(distortion_enabled=False, supersample=4, adaptive=adaptive)
    v0, u0 = 100, 100
    # Sub-rows sit at v0 + {-0.375, -0.125, 0.125, 0.375}; put the edge between rows.
    v_edge = v0 - 0.5 + 0.25 * card_rows
    T = _down_pose()
    # Image y points to world -x for this pose; the card covers x >= x_edge <=> v <= v_edge.
    assert np.allclose(T[:3, 1], [-1.0, 0.0, 0.0])
    d_card = H_CAM - H_CARD
    x_edge = 0.55 - (v_edge - cam.cy) / cam.fy * d_card
    r = Renderer(_card_scene(x_edge=x_edge), cam).render(T, noise=False)
    # Hand computation.
    off = (np.arange(4) + 0.5) / 4 - 0.5
    k = 4 * math.pi * cam.modulation_hz / SPEED_OF_LIGHT_M_S
    gain = cam.amplitude_gain * cam.integration_time_s / 1e-3
    P = 0j
    for dv in off:
        for du in off:
            x = (u0 + du - cam.cx) / cam.fx
            y = (v0 + dv - cam.cy) / cam.fy
            norm = math.sqrt(1 + x * x + y * y)
            on_card = v0 + dv <= v_edge
            depth, albedo = (d_card, 0.55) if on_card else (H_CAM, 0.35)
            rng_m = depth * norm
            a = gain * albedo * (1.0 / norm) / rng_m**2
            P += a * np.exp(1j * k * rng_m) / 16
    x = (u0 - cam.cx) / cam.fx
    y = (v0 - cam.cy) / cam.fy
    z_expected = (np.angle(P) % (2 * math.pi)) / k / math.sqrt(1 + x * x + y * y)
    assert abs(float(r.depth_m[v0, u0]) - z_expected) < 2e-5
    assert abs(float(r.amplitude[v0, u0]) - abs(P)) < 1e-3 * abs(P)
    assert d_card < r.depth_m[v0, u0] < H_CAM
    assert bool(r.gt_mixed[v0, u0])


def test_noise_std_falls_as_albedo_rises() -> None:
    cam = CameraModel.camcube3()
    T = _down_pose(0.70)  # the card fills the whole view
    stds = []
    for albedo in (0.1, 0.3, 0.9):
        rend = Renderer(_card_scene(albedo=albedo, x_edge=0.5), cam)
        clean = rend.render(T, noise=False).depth_m[60:140, 60:140]
        noisy = np.stack([rend.render(T, seed=s).depth_m[60:140, 60:140] for s in range(4)])
        stds.append(float(np.std(noisy - clean)))
        amp = float(np.median(rend.render(T, noise=False).amplitude[60:140, 60:140]))
        # The measured std agrees with the model's prediction within 10 %.
        assert abs(stds[-1] - float(cam.depth_noise_std_m(amp))) < 0.1 * stds[-1]
    assert stds[0] > stds[1] > stds[2]
    assert stds[0] > 2.0 * stds[2]


def test_min_range_saturation_and_wrap() -> None:
    scene = _card_scene(x_edge=0.4)
    T = look_at([0.55, 0.0, H_CARD + 0.12], [0.55, 0.0, 0.0], up_world=(1.0, 0.0, 0.0))
    r = Renderer(scene, CameraModel.camcube3()).render(T, noise=False)
    assert np.all(np.isnan(r.depth_m[r.gt_leaf_id == 1]))  # 12 cm < 15 cm minimum range
    hot = CameraModel.camcube3(integration_time_s=5e-3)
    r = Renderer(scene, hot).render(_down_pose(), noise=False)
    assert r.saturated[r.gt_leaf_id == 1].all()
    assert np.max(r.amplitude) <= hot.saturation_level
    # 150 MHz: unambiguous range 1 m; the 0.2 m card stays, a 1.2 m background wraps to 0.2 m.
    fast = CameraModel.camcube3(modulation_hz=149.896229e6, distortion_enabled=False)
    far = look_at([0.55, 0.0, 1.2], [0.55, 0.0, 0.0], up_world=(1.0, 0.0, 0.0))
    r_wrap = Renderer(_card_scene(x_edge=2.0), fast).render(far, noise=False)
    assert abs(float(r_wrap.depth_m[100, 100]) - 0.2) < 1e-3
    nowrap = CameraModel.camcube3(
        modulation_hz=149.896229e6, distortion_enabled=False, wrap_enabled=False
    )
    r_nowrap = Renderer(_card_scene(x_edge=2.0), nowrap).render(far, noise=False)
    assert abs(float(r_nowrap.depth_m[100, 100]) - 1.2) < 1e-3


def test_scattering_pulls_dark_pixels_towards_bright_ones() -> None:
    scene = _card_scene(x_edge=0.55)
    T = _down_pose()
    plain = Renderer(scene, CameraModel.camcube3()).render(T, noise=False)
    scat = Renderer(scene, CameraModel.camcube3(scattering_enabled=True, scattering_share=0.05))
    r = scat.render(T, noise=False)
    table = (plain.gt_leaf_id == 0) & ~plain.gt_mixed
    # Table pixels (far, dim) move towards the nearer, brighter card.
    assert np.nanmedian(r.depth_m[table] - plain.depth_m[table]) < -1e-3


def test_adaptive_matches_full_supersampling() -> None:
    scene = make_scene("occlusion", seed=0)
    T = scene.plants[0].start_pose_world_camera
    a = Renderer(scene, CameraModel.camcube3(adaptive=True)).render(T, noise=False)
    f = Renderer(scene, CameraModel.camcube3(adaptive=False)).render(T, noise=False)
    agree = np.mean(a.gt_mixed == f.gt_mixed)
    assert agree > 0.999
    pure = ~(a.gt_mixed | f.gt_mixed)
    assert np.nanmax(np.abs(a.depth_m[pure] - f.depth_m[pure])) < 1e-4
    assert np.nanmedian(np.abs(a.depth_m - f.depth_m)) < 1e-5
