"""The ``plant`` scene kind: leaf shapes, curvature, counts, start views, target, reachability."""

from __future__ import annotations

import numpy as np
import pytest

from plantnbv.edge.sim import Renderer, SceneError, load_scene, make_scene
from plantnbv.edge.sim import mesh as leafmesh
from plantnbv.edge.sim.plant import PLANT_LEAF_TYPES, WORKING_DISTANCE_M
from plantnbv.edge.sim.scene import LeafSpec

SEEDS = range(1, 21)


def _leaf(shape: str, **kw) -> LeafSpec:
    return LeafSpec(
        id=1, plant_index=0, base_world=(0.0, 0.0, 0.2), yaw_rad=0.3, pitch_rad=0.1,
        length_m=kw.pop("length_m", 0.09), width_m=kw.pop("width_m", 0.06), shape=shape, **kw,
    )  # fmt: skip


def _polygon_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _convex_hull_area(xy: np.ndarray) -> float:
    pts = sorted(map(tuple, xy))

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    hull = half(pts)[:-1] + half(pts[::-1])[:-1]
    return _polygon_area(np.array(hull))


@pytest.fixture(scope="module")
def plants():
    """Seeds 1–20: (scene, renderer) each, shared by the tests of this module."""
    out = {}
    for seed in SEEDS:
        scene = make_scene("plant", seed)
        out[seed] = (scene, Renderer(scene))
    return out


def test_plant_reproducible_and_file_round_trip(tmp_path) -> None:
    a, b = make_scene("plant", 5), make_scene("plant", 5)
    assert a.to_dict() == b.to_dict()
    assert make_scene("plant", 6).to_dict() != a.to_dict()
    t = load_scene(a.to_file(tmp_path / "plant.json"))
    assert t.to_dict() == a.to_dict()
    T = a.plants[0].start_pose_world_camera
    ra, rt = Renderer(a).render(T, seed=3), Renderer(t).render(T, seed=3)
    for f in ("depth_m", "amplitude", "gt_leaf_id", "gt_mixed"):
        assert getattr(ra, f).tobytes() == getattr(rt, f).tobytes()


def test_lobed_outline_is_concave_and_ovate_is_convex() -> None:
    lobed = leafmesh.flat_outline(_leaf("lobed", lobes=3))
    ovate = leafmesh.flat_outline(_leaf("ovate"))
    assert _polygon_area(lobed) < 0.85 * _convex_hull_area(lobed)
    assert _polygon_area(ovate) > 0.99 * _convex_hull_area(ovate)
    # Widest point: ovate below the middle of the blade, lanceolate narrow and long.
    s = ovate[: len(ovate) // 2]
    assert s[np.argmax(s[:, 1]), 0] < 0.5 * 0.09
    lanc = make_scene("plant", 1, leaf_type="lanceolate", n_leaves=12)
    assert all(lf.length_m / lf.width_m > 2.5 for lf in lanc.leaves)


@pytest.mark.parametrize("pairs", [1, 2, 3])
def test_compound_leaf_has_separate_leaflets(pairs: int) -> None:
    leaf = _leaf("compound", leaflet_pairs=pairs, length_m=0.11, width_m=0.08)
    parts = leafmesh.blade_parts(leaf)
    assert len(parts) == 2 * pairs + 1
    s, t = np.meshgrid(np.linspace(-0.01, 0.12, 700), np.linspace(-0.07, 0.07, 700), indexing="ij")
    count = leafmesh.flat_inside(leaf, s, t)
    assert count.max() == 1  # leaflets do not overlap
    # Each leaflet is its own blade: the midrib between them is bare (only the rachis).
    on_rachis = (np.abs(t) < 0.0005) & (s > 0.0) & (s < parts[-1][0])
    assert not count[on_rachis].any()
    # The surface samples stand for the leaflets' area (the coverage metric's unit).
    v, tr = leafmesh.leaf_mesh(leaf)
    n = len(leafmesh.leaf_samples(leaf, 0.0008))
    assert n * 0.0008**2 == pytest.approx(leafmesh.triangle_areas(v, tr).sum(), rel=0.04)


def test_plant_leaves_are_curved_counted_and_varied(plants) -> None:
    types = set()
    for seed, (scene, rend) in plants.items():
        n = len(scene.leaves)
        assert 10 <= n <= 60, (seed, n)
        assert sorted(lf.id for lf in scene.leaves) == list(range(1, n + 1))
        rms = np.array([t.rms_m for t in rend.leaf_truth().values()])
        # Non-planar beyond the depth noise (~1 mm at the working distance) for most leaves.
        assert np.mean(rms > 1.0e-3) >= 0.7, (seed, np.median(rms))
        alb = np.array([lf.albedo for lf in scene.leaves])
        assert alb.std() > 0.05 and alb.min() >= 0.3 and alb.max() <= 0.8
        types |= {lf.shape for lf in scene.leaves}
    assert types == {"ovate", "lanceolate", "lobed", "compound"}
    for lt in PLANT_LEAF_TYPES:
        s = make_scene("plant", 2, leaf_type=lt, n_leaves=10)
        assert len(s.leaves) == 10
    assert len(make_scene("plant", 3, n_leaves_min=30, n_leaves_max=30).leaves) == 30


def test_plant_start_view_distance_clearance_target_and_density(plants) -> None:
    for seed, (scene, rend) in plants.items():
        p = scene.plants[0]
        T = p.start_pose_world_camera
        d = float(np.linalg.norm(T[:3, 3] - np.array(p.roi_world)))
        assert WORKING_DISTANCE_M[0] - 1e-9 <= d <= WORKING_DISTANCE_M[1] + 1e-9, (seed, d)
        pts = np.concatenate([rend.leaf_samples(lf.id) for lf in scene.leaves])
        assert np.min(np.linalg.norm(pts - T[:3, 3], axis=1)) >= 0.15, seed
        share = rend.visible_share(T)
        assert p.target_leaf_id is not None, seed
        assert 0.1 < share[p.target_leaf_id] < 0.85, (seed, share[p.target_leaf_id])
        # A dense canopy: several leaves partly hidden in the start view.
        partly = sum(1 for v in share.values() if 0.05 < v < 0.9)
        assert partly >= 5, (seed, partly)
        r = rend.render(T, seed=seed)
        assert (r.gt_leaf_id > 0).mean() > 0.2  # the canopy fills much of the view
        assert r.gt_mixed.sum() > 200


def test_plant_start_poses_reachable_by_the_wam(plants) -> None:
    ik = pytest.importorskip("plantnbv.arm_bridge.ik")
    from plantnbv.arm_bridge.model import WamModel

    wam = WamModel()
    cfg = ik.IKConfig(time_budget_s=2.0)
    q0 = 0.5 * (wam.lower_rad + wam.upper_rad)
    for seed, (scene, _) in plants.items():
        T = scene.plants[0].start_pose_world_camera
        res = ik.solve_ik_world(wam, T, q0, cfg, "camera", np.random.default_rng(seed))
        assert res.position_error_m < 1e-4, seed


def test_plant_bad_parameters() -> None:
    with pytest.raises(SceneError, match="unknown parameter"):
        make_scene("plant", 0, n_leaf=3)
    with pytest.raises(SceneError, match="leaf_type"):
        make_scene("plant", 0, leaf_type="fern")
    with pytest.raises(SceneError, match="n_leaves_min"):
        make_scene("plant", 0, n_leaves_min=20, n_leaves_max=10)


def test_plant_scale_makes_the_same_plant_larger() -> None:
    base, same = make_scene("plant", 7), make_scene("plant", 7, scale=1.0)
    assert base.leaves == same.leaves  # scale 1 is the drawn plant, bit for bit
    big = make_scene("plant", 7, scale=2.0)
    assert len(big.leaves) == len(base.leaves)
    # the same draws until a placement is redrawn (the larger leaves collide differently)
    a, b = base.leaves[0], big.leaves[0]
    assert b.shape == a.shape
    assert (b.length_m, b.width_m) == pytest.approx((2.0 * a.length_m, 2.0 * a.width_m))
    ratio = np.median([lf.length_m for lf in big.leaves]) / np.median(
        [lf.length_m for lf in base.leaves]
    )
    assert 1.7 < ratio < 2.3
    top = [max(lf.base_world[2] for lf in s.leaves) for s in (base, big)]
    assert top[1] > top[0] + 0.08  # a taller stem, not the same stem crowded
    # the start view still sees its leaf at the working distance
    T = big.plants[0].start_pose_world_camera
    roi = np.asarray(big.plants[0].roi_world)
    d = float(np.linalg.norm(T[:3, 3] - roi))
    assert WORKING_DISTANCE_M[0] - 1e-6 <= d <= WORKING_DISTANCE_M[1] + 1e-6
    with pytest.raises(SceneError, match="scale"):
        make_scene("plant", 0, scale=5.0)
