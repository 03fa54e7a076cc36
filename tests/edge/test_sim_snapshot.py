"""The snapshot command's core: .npz contract, PNG, pose files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plantnbv.edge.sim import SimError, make_scene
from plantnbv.edge.sim.snapshot import read_pose_file, snapshot


def test_snapshot_writes_npz_and_png(tmp_path) -> None:
    out = snapshot("occlusion", 0, None, tmp_path / "f.npz", tmp_path / "f.png")
    d = np.load(out)
    assert d["depth_m"].dtype == np.float32 and d["depth_m"].shape == (200, 200)
    assert d["amplitude"].dtype == np.float32
    assert d["K"].shape == (3, 3) and d["T_world_camera"].shape == (4, 4)
    assert d["gt_leaf_id"].dtype == np.int32 and d["gt_mixed"].dtype == bool
    assert d["distortion"].shape == (5,) and d["saturated"].dtype == bool
    assert set(np.unique(d["gt_leaf_id"])) == {0, 1, 2}
    assert d["gt_mixed"].sum() > 100
    assert (tmp_path / "f.png").stat().st_size > 10_000
    T0 = make_scene("occlusion", seed=0).plants[0].start_pose_world_camera
    np.testing.assert_allclose(d["T_world_camera"], T0)


@pytest.mark.parametrize("as_dict", [True, False])
def test_snapshot_pose_file(tmp_path, as_dict: bool) -> None:
    T = make_scene("single_leaf", seed=0).plants[0].start_pose_world_camera.copy()
    T[:3, 3] += [0.01, 0.0, 0.02]
    p = tmp_path / "pose.json"
    p.write_text(json.dumps({"T_world_camera": T.tolist()} if as_dict else T.tolist()))
    out = snapshot("single_leaf", 0, p, tmp_path / "g.npz", None)
    np.testing.assert_allclose(np.load(out)["T_world_camera"], T)


def test_bad_pose_files(tmp_path) -> None:
    p = tmp_path / "pose.json"
    p.write_text(json.dumps({"pose": []}))
    with pytest.raises(SimError, match="T_world_camera"):
        read_pose_file(p)
    p.write_text(json.dumps([[1, 0], [0, 1]]))
    with pytest.raises(Exception, match="4x4"):
        read_pose_file(p)
    with pytest.raises(SimError, match="unknown scene"):
        snapshot("nope", 0, None, tmp_path / "x.npz", None)
