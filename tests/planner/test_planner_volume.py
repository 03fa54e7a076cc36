"""The occupancy volume: free / occupied / unknown after a frame, mixed pixels, memory bound."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import planner_synthetic as syn
from plantnbv.common.geometry import rotate_pose_about
from plantnbv.planner.config import PlannerParams, VolumeParams
from plantnbv.planner.core import Planner
from plantnbv.planner.errors import PlannerConfigError, PlannerInputError
from plantnbv.planner.volume import (
    FREE,
    JUMP_EDGE,
    OCCUPIED,
    UNKNOWN,
    VALID,
    OccupancyVolume,
    plant_box_from_points,
)

K = syn.CAMCUBE_K


def _state_at(vol: OccupancyVolume, point) -> int:
    return int(vol.states()[vol.flat_index(np.array([point]))[0]])


def _wall_frame(z_m: float = 0.2, size: int = 200):
    depth = np.full((size, size), z_m)
    flags = np.full((size, size), VALID, np.uint8)
    return depth, flags


def test_one_frame_gives_free_occupied_and_unknown():
    vol = OccupancyVolume([-0.05, -0.05, 0.05], [0.05, 0.05, 0.35], VolumeParams(voxel_m=0.005))
    depth, flags = _wall_frame(0.2)
    depth[:, :100] = np.nan  # the left half returns nothing: no information there
    flags[:, :100] = 0
    vol.integrate(depth, flags, K, np.eye(4))
    x = 0.02  # right half of the image (x > 0 at cx ≈ 108 px)
    assert _state_at(vol, [x, 0.0, 0.10]) == FREE
    assert _state_at(vol, [x, 0.0, 0.18]) == FREE
    assert _state_at(vol, [x, 0.0, 0.20]) == OCCUPIED
    assert _state_at(vol, [x, 0.0, 0.26]) == UNKNOWN  # behind the surface
    assert _state_at(vol, [-0.03, 0.0, 0.10]) == UNKNOWN  # rays without a return
    c = vol.counts()
    assert c["free"] > 0 and c["occupied"] > 0 and c["unknown"] > 0
    assert sum(c.values()) == vol.n_voxels


def test_jump_edge_pixels_neither_occupy_nor_carve_behind_the_edge():
    """A mixed pixel between a leaf at 0.15 m and a wall at 0.30 m: the space behind the leaf's
    edge along its ray stays unknown; the same depths as surfaces would carve it."""
    size = 200
    depth = np.full((size, size), 0.30)
    depth[:, :100] = 0.15  # foreground leaf on the left
    flags = np.full((size, size), VALID, np.uint8)
    depth[:, 100:106] = 0.24  # the curtain of mixed pixels
    flags[:, 100:106] |= JUMP_EDGE
    box = ([-0.05, -0.03, 0.05], [0.05, 0.03, 0.35])
    vp = VolumeParams(voxel_m=0.004, jump_window_px=8)
    vol = OccupancyVolume(*box, vp)
    vol.integrate(depth, flags, K, np.eye(4))
    u = 103  # a curtain column
    x_ray = (u - K[0, 2]) / K[0, 0]
    on_ray = lambda z: [x_ray * z, 0.0, z]  # noqa: E731
    assert _state_at(vol, on_ray(0.10)) == FREE  # in front of the leaf's edge
    for z in (0.20, 0.24, 0.27):  # behind the edge, around the mixed depth
        assert _state_at(vol, on_ray(z)) == UNKNOWN
    # Control: the same pixels taken as surfaces carve and occupy.
    ctl = OccupancyVolume(*box, vp)
    ctl.integrate(depth, np.full((size, size), VALID, np.uint8), K, np.eye(4))
    assert _state_at(ctl, on_ray(0.20)) == FREE
    assert _state_at(ctl, on_ray(0.24)) == OCCUPIED


def test_memory_bound_coarsens_the_voxel():
    vp = VolumeParams(voxel_m=0.002, max_voxels=100_000)
    vol = OccupancyVolume([0, 0, 0], [1.0, 1.0, 1.0], vp)
    assert vol.n_voxels <= 100_000 and vol.voxel_m > 0.002
    with pytest.raises(PlannerInputError):
        OccupancyVolume([0, 0, 0], [0, 1, 1], vp)
    with pytest.raises(PlannerConfigError):
        VolumeParams(voxel_m=0.0)


def test_plant_box_ignores_a_few_flying_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 0.2, size=(5000, 3))
    pts[:5] = 5.0  # a handful of outliers
    box = plant_box_from_points(pts, 0.01)
    assert np.all(box[1] < 0.3) and np.all(box[0] > -0.05)
    assert plant_box_from_points(pts[:3], 0.01) is None


def test_planner_integrates_every_frame_and_reset_clears_the_volume():
    f = syn.occlusion_scene()
    p = Planner(PlannerParams())
    p.plan(f.depth_m, f.flags, f.K, np.eye(4))
    assert p.volume is not None and p.volume.frames == 1
    occ1 = p.volume.counts()["occupied"]
    T = np.eye(4)
    T[0, 3] = 0.01
    r = p.plan(f.depth_m, f.flags, f.K, T)
    assert p.volume.frames == 2 and "volume" in r.timings_s
    assert p.volume.counts()["occupied"] >= occ1
    p.reset()
    assert p.volume is None
    # An explicit box (the edge's box filter) sets the grid's extent.
    p.plan(f.depth_m, f.flags, f.K, np.eye(4), box_world_m=[[-0.1, -0.1, 0.1], [0.1, 0.1, 0.3]])
    assert np.allclose(p.volume.origin_m, [-0.1 - 0.006, -0.1 - 0.006, 0.1 - 0.006])


def test_marching_rays_stop_at_the_first_blocking_voxel_and_never_cross_a_thick_one():
    vol = OccupancyVolume([-0.1, -0.1, 0.1], [0.1, 0.1, 0.4], VolumeParams(voxel_m=0.005))
    centres = vol.voxel_centers()
    # A slab two voxels thick at z ≈ 0.25 m, and a nearer one beside the optical axis.
    blocking = (np.abs(centres[:, 2] - 0.25) <= 0.005) & (np.abs(centres[:, 0]) < 0.08)
    blocking |= (np.abs(centres[:, 2] - 0.18) <= 0.005) & (centres[:, 0] > 0.04)
    rays = np.array([[0.0, 0.0, 1.0], [0.1, 0.05, 1.0], [0.25, 0.0, 1.0], [0.9, 0.0, 1.0]])
    vox, z = vol.first_hit(np.eye(4), rays, blocking)
    assert np.all(blocking[vox[:3]])
    assert abs(z[0] - 0.245) <= vol.voxel_m and abs(z[1] - 0.245) <= vol.voxel_m
    assert abs(z[2] - 0.175) <= vol.voxel_m  # the nearer slab hides the farther one
    assert vox[3] == -1 and np.isinf(z[3])  # leaves the box without meeting anything
    # The same from a tilted camera: the slab is still met, never crossed.
    T = rotate_pose_about(np.eye(4), [0.0, 1.0, 0.0], np.radians(35.0), [0.0, 0.0, 0.25])
    grid = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 9), np.linspace(-0.2, 0.2, 9)), -1)
    rays = np.concatenate([grid.reshape(-1, 2), np.ones((81, 1))], axis=1)
    vox, z = vol.first_hit(T, rays, blocking, step_voxels=2.0)
    assert (vox >= 0).sum() > 40 and np.all(blocking[vox[vox >= 0]])
    # A march with a fine step finds the same first voxels, to a voxel.
    vox1, z1 = vol.first_hit(T, rays, blocking, step_voxels=0.25)
    met = vox >= 0
    assert np.array_equal(met, vox1 >= 0)
    assert np.max(np.abs(z[met] - z1[met])) <= 1.01 * vol.voxel_m


def test_integration_marks_the_layer_behind_the_measured_surface_as_looked_into():
    vol = OccupancyVolume([-0.05, -0.05, 0.1], [0.05, 0.05, 0.3], VolumeParams(voxel_m=0.005))
    depth, flags = _wall_frame(0.2)
    vol.integrate(depth, flags, K, np.eye(4))
    looked = vol.voxel_centers()[vol.looked]
    assert len(looked) and np.all(np.abs(looked[:, 2] - 0.2) <= 0.016)
    assert np.all(vol.states()[vol.looked] == UNKNOWN)
    assert np.allclose(vol.last_pose, np.eye(4))


def _plant_frames(seed: int):
    """Two filtered frames of a simulated plant: the start view and one turned 30° about it."""
    from planner_sim import filters, sim_frame

    scene, rd, r, fl = sim_frame("plant", seed)
    plant = scene.plants[0]
    pivot = plant.start_pose_world_camera[:3, 3] + 0.2 * plant.start_pose_world_camera[:3, 2]
    T2 = rotate_pose_about(plant.start_pose_world_camera, [0.0, 0.0, 1.0], 0.5, pivot)
    r2 = rd.render(T2, seed=seed + 1)
    box = plant.box_world
    fp = filters.FilterParams(
        box_min_m=tuple(box[0]), box_max_m=tuple(box[1]), threshold_deg=10.0, neighbourhood=8
    )
    fl2 = filters.compute_flags(
        r2.depth_m, r2.amplitude, r2.K, r2.distortion, r2.T_world_camera, fp, saturated=r2.saturated
    )
    return box, [(r, fl), (r2, fl2)]


@pytest.mark.parametrize("seed", [3, 11])
def test_compiled_integration_and_march_agree_with_the_vectorised_reference(seed):
    from helpers import volume_reference as ref

    box, frames = _plant_frames(seed)
    vol = OccupancyVolume(box[0], box[1], VolumeParams())
    want = OccupancyVolume(box[0], box[1], VolumeParams())
    for r, fl in frames:
        vol.integrate(r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
        ref.integrate(want, r.depth_m, fl, r.K, r.T_world_camera, r.distortion)
        # Float32 projections in another order of operations: a voxel centre exactly on a
        # threshold may fall either way; nothing more may differ.
        for a, b in ((vol.observed, want.observed), (vol.looked, want.looked)):
            assert (a != b).sum() <= max(3, 1e-4 * vol.n_voxels)
        assert np.sum(np.abs(vol.log_odds - want.log_odds) > 1e-6) <= max(3, 1e-4 * vol.n_voxels)
    assert vol.counts()["occupied"] > 100 and vol.counts()["free"] > 1000
    # March many rays of a third camera to the occupied or unknown voxels.
    st = vol.states()
    blocking = st != FREE
    rng = np.random.default_rng(seed)
    T = frames[1][0].T_world_camera
    rays = np.concatenate([rng.uniform(-0.5, 0.5, (4000, 2)), np.ones((4000, 1))], axis=1)
    d = rays @ T[:3, :3].T
    d[:3] = np.eye(3)  # rays along the axes: zero components, infinite slab parameters
    o = np.broadcast_to(T[:3, 3], d.shape)
    for step in (2.0, 0.5):
        got_v, got_z = vol.march(o, d, blocking, 0.05, 1.0, step)
        ref_v, ref_z = ref.march(vol, o, d, blocking, 0.05, 1.0, step)
        assert (got_v >= 0).sum() > 1000
        assert np.mean(got_v == ref_v) >= 0.999
        same = got_v == ref_v
        assert np.allclose(got_z[same], ref_z[same], rtol=0, atol=1e-6)


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_frontier_masks_agree_with_a_maximum_filter(radius):
    """Unknown space within a cube of an occupied voxel, against SciPy's maximum filter."""
    from scipy import ndimage

    from plantnbv.planner import kernels

    rng = np.random.default_rng(radius)
    shape = (9, 13, 7)
    state = rng.choice(
        np.array([FREE, OCCUPIED, UNKNOWN], np.uint8), size=shape, p=[0.5, 0.03, 0.47]
    )
    occ = state == OCCUPIED
    near = ndimage.maximum_filter(occ.view(np.uint8), size=2 * radius + 1, mode="constant") > 0
    frontier, blocking, n_near_obs, n_occ = kernels.frontier_masks(
        state.ravel(), np.array(shape, np.int64), radius
    )
    want = (state == UNKNOWN) & near
    np.testing.assert_array_equal(frontier, want.ravel())
    np.testing.assert_array_equal(blocking, (occ | want).ravel())
    assert n_occ == occ.sum() > 0
    assert n_near_obs == (near & (state != UNKNOWN)).sum()
