"""The one frame validator: every array a stage passes is checked, with the field named."""

from __future__ import annotations

import numpy as np
import pytest

from plantnbv.common.frames import FrameError, check_frame_arrays

K = np.array([[273.0, 0.0, 100.0], [0.0, 273.0, 100.0], [0.0, 0.0, 1.0]])


def test_valid_arrays_come_back_converted():
    depth = np.full((10, 12), 0.3, np.float32)
    out = check_frame_arrays(
        depth,
        K.tolist(),
        amplitude=np.ones((10, 12), np.uint16),
        flags=np.ones((10, 12), np.int64),
        distortion=[0.1, -0.2],
        T_world_camera=np.eye(4),
        saturated=np.zeros((10, 12), np.uint8),
    )
    assert out.depth_m.dtype == np.float32 and out.K.dtype == np.float64
    assert out.flags.dtype == np.uint8 and out.saturated.dtype == bool
    assert out.distortion.tolist() == [0.1, -0.2, 0.0, 0.0, 0.0]
    assert check_frame_arrays(depth, K).amplitude is None  # only what is passed is checked


class CustomError(Exception):
    pass


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"depth_m": np.zeros(5)}, "depth_m must be a non-empty"),
        ({"depth_m": np.zeros((4, 4), np.int32)}, "float array"),
        ({"depth_m": np.zeros((4, 4))}, "at least 8x8"),
        ({"amplitude": np.ones((9, 10))}, "amplitude has shape"),
        ({"flags": np.ones((10, 10), np.float32)}, "integer bitmask"),
        ({"K": np.zeros((3, 3))}, "singular"),
        ({"K": np.eye(2)}, "3x3"),
        ({"T_world_camera": np.full((4, 4), np.nan)}, "non-finite"),
        ({"distortion": [0.0] * 6}, "at most 5"),
        ({"distortion": ["a"]}, "numeric"),
    ],
)
def test_bad_arrays_are_named(kwargs, match):
    args = {"depth_m": np.full((10, 10), 0.3), "K": K, **kwargs}
    with pytest.raises(FrameError, match=match):
        check_frame_arrays(min_side_px=8, **args)
    with pytest.raises(CustomError, match=match):
        check_frame_arrays(min_side_px=8, error=CustomError, **args)


def test_read_frame_npz_reads_arrays_and_names_what_is_wrong(tmp_path):
    from plantnbv.common.frames import read_frame_npz

    good = tmp_path / "good.npz"
    np.savez(good, depth_m=np.ones((40, 40), np.float32), K=np.eye(3))
    data = read_frame_npz(good, ("depth_m", "K"))
    assert set(data) == {"depth_m", "K"} and data["depth_m"].shape == (40, 40)
    np.save(tmp_path / "lone.npy", np.zeros(3))
    (tmp_path / "lone.npy").rename(tmp_path / "lone.npz")  # an .npy under an .npz name
    (tmp_path / "junk.npz").write_bytes(b"not an archive")
    np.savez(tmp_path / "obj.npz", depth_m=np.array([{"a": 1}], dtype=object))
    zipped = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "bad_crc.npz").write_bytes(zipped[:200] + bytes(50) + zipped[250:])  # bit rot
    cases = [
        ("missing.npz", (), "does not exist"),
        ("lone.npz", (), "not an .npz archive"),
        ("junk.npz", (), "not an .npz archive"),
        ("obj.npz", (), "object"),
        ("bad_crc.npz", (), "not a readable .npz file: Bad CRC"),
        ("good.npz", ("depth_m", "amplitude"), r"lacks keys \['amplitude'\]; it has \['K', 'depth_m'\]"),
    ]  # fmt: skip
    for name, required, match in cases:
        with pytest.raises(FrameError, match=match):
            read_frame_npz(tmp_path / name, required)


def test_infinite_depths_come_back_as_nan_and_finite_frames_are_not_copied():
    depth = np.full((10, 12), 0.3, np.float32)
    assert check_frame_arrays(depth, K).depth_m is depth  # nothing to map: no copy
    depth[2, :3], depth[3, 0] = np.inf, -np.inf
    out = check_frame_arrays(depth, K).depth_m
    assert out.dtype == np.float32 and np.isnan(out[2, :3]).all() and np.isnan(out[3, 0])
    assert np.isfinite(out).sum() == depth.size - 4 and np.isinf(depth).sum() == 4  # input kept
