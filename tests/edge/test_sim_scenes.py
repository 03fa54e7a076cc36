"""Named scenes: reproducible, valid over many seeds, file round trip, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers.masks import dilate
from plantnbv.edge.sim import (
    CameraModel,
    CameraModelError,
    Renderer,
    SceneError,
    load_scene,
    make_scene,
)
from plantnbv.edge.sim.scenes import ambiguity_family

KINDS = ["occlusion", "ambiguity", "single_leaf", "random", "tray", "plant"]


@pytest.mark.parametrize("kind", KINDS)
def test_named_scenes_bit_for_bit_reproducible(kind: str) -> None:
    a, b = make_scene(kind, seed=3), make_scene(kind, seed=3)
    assert a.to_dict() == b.to_dict()
    T = a.plants[0].start_pose_world_camera
    ra, rb = Renderer(a).render(T, seed=7), Renderer(b).render(T, seed=7)
    for f in ("depth_m", "amplitude", "gt_leaf_id", "gt_mixed"):
        assert getattr(ra, f).tobytes() == getattr(rb, f).tobytes()
    assert make_scene(kind, seed=4).to_dict() != a.to_dict()


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_scene_file_round_trip(tmp_path, suffix: str) -> None:
    s = make_scene("random", seed=2, n_leaves=15)
    path = s.to_file(tmp_path / f"scene{suffix}")
    t = load_scene(path)
    assert t.to_dict() == s.to_dict()
    T = s.plants[0].start_pose_world_camera
    assert np.array_equal(
        Renderer(s).render(T, noise=False).depth_m, Renderer(t).render(T, noise=False).depth_m,
        equal_nan=True,
    )  # fmt: skip


def test_generator_only_scene_file(tmp_path) -> None:
    p = tmp_path / "gen.json"
    p.write_text(
        json.dumps({"seed": 5, "generator": {"kind": "random", "params": {"n_leaves": 11}}})
    )
    s = load_scene(p)
    assert len(s.leaves) == 11
    assert s.to_dict() == make_scene("random", seed=5, n_leaves=11).to_dict()


def _check_two_leaf_scene(kind: str, seed: int) -> None:
    scene = make_scene(kind, seed=seed)
    plant = scene.plants[0]
    rend = Renderer(scene, CameraModel.camcube3())
    T = plant.start_pose_world_camera
    share = rend.visible_share(T)
    truth = rend.leaf_truth()
    assert plant.target_leaf_id == 2
    assert share[1] > 0.9, (seed, share)
    assert 0.15 < share[2] < 0.9, (seed, share)
    r = rend.render(T, seed=seed)
    assert (r.gt_leaf_id == 1).sum() > 300 and (r.gt_leaf_id == 2).sum() > 150, seed
    between = r.gt_mixed & dilate(r.gt_leaf_id == 1, 2) & dilate(r.gt_leaf_id == 2, 2)
    assert between.sum() >= 20, (seed, int(between.sum()))
    # The start view keeps the working distance and the minimum range.
    d = np.linalg.norm(T[:3, 3] - np.array(plant.roi_world))
    assert 0.15 <= d <= 0.25, (seed, d)
    for lid in (1, 2):
        assert np.min(np.linalg.norm(rend.leaf_samples(lid) - T[:3, 3], axis=1)) >= 0.15
    n1, n2 = truth[1].normal_world, truth[2].normal_world
    gap = abs(truth[1].offset_m - float(n1 @ truth[2].centroid_world))
    if kind == "ambiguity":
        assert plant.merged_leaf_ids == (1, 2)
        assert np.degrees(np.arccos(min(1.0, float(n1 @ n2)))) < 3.0, seed
        assert 0.008 < gap < 0.03, (seed, gap)
    else:
        assert gap > 0.025, (seed, gap)


@pytest.mark.parametrize("kind", ["occlusion", "ambiguity"])
def test_two_leaf_scenes_valid_over_seeds(kind: str) -> None:
    for seed in range(0, 12):
        _check_two_leaf_scene(kind, seed)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["occlusion", "ambiguity"])
def test_two_leaf_scenes_valid_over_200_seeds(kind: str) -> None:
    for seed in range(12, 200):
        _check_two_leaf_scene(kind, seed)


def test_single_leaf_only_outline_edges() -> None:
    scene = make_scene("single_leaf", seed=0)
    r = Renderer(scene).render(scene.plants[0].start_pose_world_camera, noise=False)
    mixed = r.gt_mixed
    leaf = r.gt_leaf_id == 1
    assert mixed.sum() > 50
    assert not (mixed & ~dilate(leaf, 1)).any()  # every mixed pixel touches the leaf outline
    assert not (mixed & ~dilate(~leaf, 1)).any()


@pytest.mark.parametrize("n", [10, 50])
def test_random_plant(n: int) -> None:
    s = make_scene("random", seed=1, n_leaves=n)
    assert len(s.leaves) == n
    assert sorted(leaf.id for leaf in s.leaves) == list(range(1, n + 1))
    m = s.build_mesh()
    leaf_tris = m["triangles"][m["leaf_id"] > 0]
    z = m["vertices"][leaf_tris.ravel(), 2]
    assert z.min() > 0.08 and z.max() < 0.36  # leaves roughly z 0.10–0.30 above the pot
    p = s.plants[0]
    assert p.box_world[0, 2] > 0.08 and p.box_world[1, 2] < 0.36
    assert p.target_leaf_id is None


def test_tray_layout() -> None:
    s = make_scene("tray", seed=0)
    assert len(s.plants) == 6
    xy = sorted((p.pot_center_world[0], p.pot_center_world[1]) for p in s.plants)
    assert xy == sorted((x, y) for x in (0.45, 0.65) for y in (-0.2, 0.0, 0.2))
    ids = [leaf.id for leaf in s.leaves]
    assert len(ids) == len(set(ids))
    for p in s.plants:
        assert set(p.leaf_ids) == {lf.id for lf in s.leaves if lf.plant_index == p.index}


def test_bad_input_raises_clear_errors(tmp_path) -> None:
    with pytest.raises(SceneError, match="unknown scene"):
        make_scene("jungle")
    with pytest.raises(SceneError, match="unknown parameter"):
        make_scene("occlusion", n_leaves=3)
    with pytest.raises(SceneError, match="seed"):
        make_scene("random", seed=-1)
    with pytest.raises(CameraModelError, match="supersample"):
        CameraModel.camcube3(supersample=0)
    with pytest.raises(CameraModelError, match="unknown camera model field"):
        CameraModel.camcube3(focal=3)
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml")
    with pytest.raises(SceneError, match="does not parse"):
        load_scene(bad)


def test_camera_model_files(tmp_path) -> None:
    from importlib.resources import files

    default = CameraModel.from_file(files("plantnbv.edge") / "data" / "camcube3.toml")
    assert default == CameraModel.camcube3()
    cam = CameraModel.camcube3(modulation_hz=20e6, supersample=5)
    p = tmp_path / "cam.json"
    p.write_text(json.dumps(cam.to_dict()))
    assert CameraModel.from_file(p) == cam
    assert abs(cam.unambiguous_range_m - 7.4948) < 1e-3
    assert np.array_equal(
        CameraModel.camcube3(distortion_enabled=False).distortion_coeffs, np.zeros(5)
    )


def test_ambiguity_stacked_family_near_parallel_tilted_and_overlapping() -> None:
    families = [make_scene("ambiguity", seed).leaves for seed in range(1, 61)]
    stacked = [
        seed
        for seed, (a, b) in enumerate(families, start=1)
        if (a.pitch_rad, a.roll_rad) != (b.pitch_rad, b.roll_rad)
    ]
    assert 8 <= len(stacked) <= 30  # a share of the default distribution (~30 %)
    assert stacked == [s for s in range(1, 61) if ambiguity_family(s) == "stacked"]
    explicit = make_scene("ambiguity", 3, family="stacked")
    assert explicit.to_dict() != make_scene("ambiguity", 3, family="offset").to_dict()
    for seed in stacked[:8]:
        scene = make_scene("ambiguity", seed)
        same = make_scene("ambiguity", seed, family="stacked")
        assert scene.leaves == same.leaves
        rend = Renderer(scene)
        truth = rend.leaf_truth()
        T = scene.plants[0].start_pose_world_camera
        n1, n2 = truth[1].normal_world, truth[2].normal_world
        assert np.degrees(np.arccos(min(1.0, float(n1 @ n2)))) < 3.0, seed
        for n in (n1, n2):  # both tilted ~10–20° to the optical axis (bending adds a little)
            assert 7.0 < np.degrees(np.arccos(abs(float(n @ T[:3, 2])))) < 24.0, seed
        gap = abs(truth[1].offset_m - float(n1 @ truth[2].centroid_world))
        assert 0.008 < gap < 0.022, (seed, gap)
        share = rend.visible_share(T)
        assert share[1] > 0.95 and 0.15 < share[2] < 0.7, (seed, share)  # A overlaps B
    with pytest.raises(SceneError, match="family"):
        make_scene("ambiguity", 1, family="twisted")
