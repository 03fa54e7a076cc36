"""Per-pixel flags: validity, jump edges, bounding box, amplitude, saturation, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.camcube import CAMCUBE_D as DIST
from helpers.camcube import CAMCUBE_K as K
from plantnbv.common.geometry import look_at, pixel_rays, transform_points
from plantnbv.common.messages import PixelFlag
from plantnbv.edge.errors import EdgeError, InputError
from plantnbv.edge.filters import FilterParams, compute_flags, flag_counts

H = W = 200


def step_frame():
    depth = np.full((H, W), 0.2, dtype=np.float32)
    depth[:, 101:] = 0.4
    depth[:, 100] = 0.27
    amp = np.full((H, W), 100.0, dtype=np.float32)
    return depth, amp


def test_flags_of_a_step_and_depth_untouched():
    depth, amp = step_frame()
    before = depth.copy()
    flags = compute_flags(depth, amp, K, DIST, np.eye(4))
    assert flags.dtype == np.uint8 and flags.shape == (H, W)
    assert np.all(flags & PixelFlag.VALID)
    jump = (flags & PixelFlag.JUMP_EDGE) > 0
    assert jump[:, 100].all() and np.count_nonzero(jump) == H
    assert np.array_equal(depth, before)  # flagged, never deleted
    assert flag_counts(flags)["jump_edge"] == H


def test_the_noise_test_measures_the_noise_from_the_amplitude():
    # A noiseless step keeps its flags with the noise test on (σ measured as 0 → the angle test
    # alone); on a noisy far plane of low amplitude the noise test removes the false flags.
    depth, amp = step_frame()
    on = compute_flags(depth, amp, K, DIST, np.eye(4))
    off = compute_flags(depth, amp, K, DIST, np.eye(4), FilterParams(noise_sigmas=0.0))
    assert np.array_equal(on, off)
    rng = np.random.default_rng(4)
    amp = np.full((H, W), 300.0, dtype=np.float32)
    noisy = (0.45 + rng.normal(0.0, 1.3 / 300.0, (H, W))).astype(np.float32)
    on = compute_flags(noisy, amp, K, DIST, np.eye(4))
    off = compute_flags(noisy, amp, K, DIST, np.eye(4), FilterParams(noise_sigmas=0.0))
    assert np.count_nonzero(off & PixelFlag.JUMP_EDGE) > 200
    assert np.count_nonzero(on & PixelFlag.JUMP_EDGE) < 10


def test_box_in_camera_frame():
    depth, amp = step_frame()
    p = FilterParams(box_min_m=(-1, -1, 0.1), box_max_m=(1, 1, 0.3), box_frame="camera")
    flags = compute_flags(depth, amp, K, DIST, np.eye(4), p)
    out = (flags & PixelFlag.OUT_OF_BOX) > 0
    assert out[:, 101:].all() and not out[:, :100].any()
    assert out[:, 100].all() == (0.27 > 0.3)


def test_box_in_world_frame_follows_the_pose():
    depth, amp = step_frame()
    T = look_at([0.5, 0.0, 0.6], [0.5, 0.0, 0.0], up_world=(1.0, 0.0, 0.0))  # looking down
    rays = pixel_rays(K, DIST, H, W)
    pts_w = transform_points(T, depth.astype(np.float64)[..., None] * rays)
    # the near half is at world z = 0.4, the far half at z = 0.2: keep z > 0.3
    p = FilterParams(box_min_m=(-5, -5, 0.3), box_max_m=(5, 5, 5), box_frame="world")
    flags = compute_flags(depth, amp, K, DIST, T, p)
    out = (flags & PixelFlag.OUT_OF_BOX) > 0
    assert np.array_equal(out, pts_w[..., 2] < 0.3)
    assert out[:, 101:].all() and not out[:, :100].any()


def test_amplitude_and_saturation_flags():
    depth, amp = step_frame()
    amp[:10] = 1.0
    amp[10:20] = np.nan
    amp[-5:] = 5000.0
    sat = np.zeros((H, W), bool)
    sat[50, 50] = True
    p = FilterParams(min_amplitude=5.0, saturation_amplitude=4000.0)
    flags = compute_flags(depth, amp, K, DIST, np.eye(4), p, saturated=sat)
    low = (flags & PixelFlag.LOW_AMPLITUDE) > 0
    sat_f = (flags & PixelFlag.SATURATED) > 0
    assert low[:20].all() and not low[20:].any()
    assert sat_f[-5:].all() and sat_f[50, 50] and np.count_nonzero(sat_f) == 5 * W + 1
    assert np.all(flags & PixelFlag.VALID)  # amplitude flags do not remove validity


def test_all_nan_and_zero_amplitude_give_empty_flags():
    depth = np.full((H, W), np.nan, dtype=np.float32)
    amp = np.zeros((H, W), dtype=np.float32)
    flags = compute_flags(depth, amp, K, DIST, np.eye(4), FilterParams(min_amplitude=1.0))
    assert not np.any(flags & PixelFlag.VALID)
    assert np.all(flags == PixelFlag.LOW_AMPLITUDE)
    flags0 = compute_flags(depth, amp, K, DIST, np.eye(4))
    assert not flags0.any()
    depth2, _ = step_frame()
    flags2 = compute_flags(depth2, amp, K, DIST, np.eye(4))  # zero amplitude, valid depth
    assert np.all(flags2 & PixelFlag.VALID)


def test_zero_and_negative_depth_is_invalid():
    depth, amp = step_frame()
    depth[0, :50] = 0.0
    depth[1, :50] = -1.0
    flags = compute_flags(depth, amp, K, DIST, np.eye(4))
    assert not np.any(flags[:2, :50] & PixelFlag.VALID)
    assert not np.any(flags[:2, :50] & PixelFlag.JUMP_EDGE)


def test_infinite_depth_is_invalid_like_nan(recwarn):
    from plantnbv.edge.jump_edge import depth_noise_from_amplitude, detect_jump_edges

    depth, amp = step_frame()
    rng = np.random.default_rng(3)
    depth += rng.normal(0.0, 0.002, depth.shape).astype(np.float32)  # the noise test is on
    as_nan = depth.copy()
    depth[5, :60], depth[6, :60] = np.inf, -np.inf
    as_nan[5:7, :60] = np.nan
    flags = compute_flags(
        depth,
        amp,
        K,
        DIST,
        np.eye(4),
        FilterParams(box_frame="camera", box_min_m=(-1, -1, 0.1), box_max_m=(1, 1, 1)),
    )
    assert not np.any(
        flags[5:7, :60] & (PixelFlag.VALID | PixelFlag.JUMP_EDGE | PixelFlag.OUT_OF_BOX)
    )
    assert np.array_equal(
        flags,
        compute_flags(
            as_nan,
            amp,
            K,
            DIST,
            np.eye(4),
            FilterParams(box_frame="camera", box_min_m=(-1, -1, 0.1), box_max_m=(1, 1, 1)),
        ),
    )
    assert np.array_equal(detect_jump_edges(depth, K, DIST), detect_jump_edges(as_nan, K, DIST))
    assert (
        depth_noise_from_amplitude(depth, amp)[1] == depth_noise_from_amplitude(as_nan, amp)[1] > 0
    )
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((H, W, 2)), np.zeros((H, W)), K, None, np.eye(4)), "depth_m"),
        ((np.zeros((H, W)), np.zeros((H, W - 1)), K, None, np.eye(4)), "amplitude"),
        ((np.zeros((H, W)), np.zeros((H, W)), np.zeros((3, 3)), None, np.eye(4)), "singular"),
        ((np.zeros((H, W)), np.zeros((H, W)), np.eye(2), None, np.eye(4)), "K must be 3x3"),
        ((np.zeros((H, W)), np.zeros((H, W)), K, None, np.eye(3)), "T_world_camera"),
        ((np.zeros((H, W)), np.zeros((H, W)), K, None, np.full((4, 4), np.nan)), "non-finite"),
        ((np.zeros((H, W)), np.zeros((H, W)), K, [1, 2, 3, 4, 5, 6], np.eye(4)), "distortion"),
        ((np.zeros((H, W), dtype=np.int16), np.zeros((H, W)), K, None, np.eye(4)), "dtype"),
        ((np.zeros((0, 0)), np.zeros((0, 0)), K, None, np.eye(4)), "non-empty"),
    ],
)
def test_bad_inputs_raise_clear_errors(args, match):
    with pytest.raises(InputError, match=match) as info:
        compute_flags(*args)
    assert isinstance(info.value, EdgeError)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"box_min_m": (0, 0, 0)},
        {"box_min_m": (0, 0, 0), "box_max_m": (1, -1, 1)},
        {"box_min_m": (0, 0), "box_max_m": (1, 1)},
        {"box_min_m": (0, 0, float("nan")), "box_max_m": (1, 1, 1)},
        {"box_frame": "flange"},
        {"min_amplitude": float("inf")},
        {"threshold_deg": 120.0},
        {"aggregation": "mean"},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(InputError):
        FilterParams(**kwargs)


def test_params_round_trip_as_dict():
    p = FilterParams(box_min_m=[0, 0, 0], box_max_m=[1, 1, 1], threshold_deg=12.0)
    d = p.to_dict()
    assert d["box_min_m"] == [0.0, 0.0, 0.0]
    assert FilterParams(**d) == p


def test_filter_command_uses_the_files_plant_box_unless_told_otherwise(tmp_path, capsys):
    """`plantnbv-edge filter` on a snapshot: the file's box_world becomes the plant box (the
    table behind the leaves is OUT_OF_BOX); `--box` or `--no-file-box` override it."""
    from plantnbv.edge.cli import main

    depth = np.full((40, 40), 0.30, np.float32)  # a far "table"
    depth[10:30, 10:30] = 0.18  # a near "leaf"
    K = np.array([[60.0, 0, 20], [0, 60.0, 20], [0, 0, 1]])
    T = np.eye(4)  # world = camera: z is the depth
    box = np.array([[-1.0, -1.0, 0.10], [1.0, 1.0, 0.25]])
    src = tmp_path / "in.npz"
    np.savez(
        src, depth_m=depth, amplitude=np.ones_like(depth), K=K, T_world_camera=T, box_world=box
    )
    out = tmp_path / "out.npz"
    assert main(["filter", str(src), "-o", str(out)]) == 0
    assert "plant box from the file" in capsys.readouterr().out
    flags = np.load(out)["flags"]
    assert np.all(flags[12:28, 12:28] & 4 == 0)  # the leaf is in the box
    assert np.all(flags[:5, :] & 4 == 4)  # the table is not
    assert main(["filter", str(src), "-o", str(out), "--no-file-box"]) == 0
    assert not np.any(np.load(out)["flags"] & 4)
    assert main(["filter", str(src), "-o", str(out), "--box", "-1", "-1", "0", "1", "1", "1"]) == 0
    assert not np.any(np.load(out)["flags"] & 4)
