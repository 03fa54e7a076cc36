"""JUMP_EDGE against the simulator's ground-truth mixed-pixel mask, and the snapshot command.

The defaults (aggregation "both", 8-neighbourhood, 12°, minimum jump 3 mm, and a step above 3 σ of
the depth noise measured from the amplitude) were chosen on other
seeds for what the planner needs downstream (docs/edge.md, "System defaults": the more precise
4-neighbour 6° setting loses most of the small depth steps between two merged leaves, so the
ambiguity scene rarely gave a goal, and 12° against 10° raised the resolved ambiguity scenes from
93 to 95 of 100); these tests use held-out seeds. Thresholds sit a little below the measured
values (noise off: P 0.92, R 0.83; noise on: P 0.94, R 0.79; recall of the mixed pixels that lie
≥ 1 cm from every adjacent pure surface: 0.99 / 0.96). Without the noise test the noise-on
figures were P 0.49, R 0.87 (docs/edge.md, "Noise"). Recall is below the
0.9 target: part of the simulator's mixed pixels (footprint spanning > 5 mm) land within a few mm
of one of the two surfaces, closer than the ~3 mm phase noise, and no depth-only test can tell
them from pure pixels; docs/edge.md gives the breakdown.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

sim = pytest.importorskip("plantnbv.edge.sim", reason="the simulator extra is not installed")

from helpers.timing import generous_timeout_s  # noqa: E402
from plantnbv.common.messages import PixelFlag  # noqa: E402
from plantnbv.edge.jump_edge import (  # noqa: E402
    JumpEdgeParams,
    depth_noise_from_amplitude,
    detect_jump_edges,
)

pytestmark = pytest.mark.slow

KINDS = ("occlusion", "ambiguity", "random", "single_leaf")
SEEDS = (11, 12)


def separable(nf, eps_m: float = 0.01) -> np.ndarray:
    """Mixed pixels whose noise-free depth is ≥ eps from every adjacent pure surface."""
    d = nf.depth_m.astype(np.float64)
    gd = np.where(nf.gt_mixed, np.nan, nf.gt_depth_m.astype(np.float64))
    h, w = d.shape
    gp = np.pad(gd, 1, constant_values=np.nan)
    st = np.stack(
        [gp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    )
    with np.errstate(all="ignore"):
        dist = np.nanmin(np.abs(st - d[None]), axis=0)
    return nf.gt_mixed & (dist >= eps_m)


@pytest.fixture(scope="module")
def frames():
    cam = sim.CameraModel.camcube3()
    out = []
    for kind in KINDS:
        for seed in SEEDS:
            scene = sim.make_scene(kind, seed)
            r = sim.Renderer(scene, cam)
            T = scene.plants[0].start_pose_world_camera
            nf = r.render(T, seed=seed, noise=False)
            noisy = r.render(T, seed=seed + 100, noise=True)
            out.append((nf, noisy, separable(nf)))
    return out


def scores(frames, params: JumpEdgeParams, noise: bool):
    tp = fp = fn = tps = ns = 0
    for nf, noisy, sep in frames:
        res = noisy if noise else nf
        noise_m = depth_noise_from_amplitude(res.depth_m, res.amplitude)[0]
        m = detect_jump_edges(res.depth_m, res.K, res.distortion, params, noise_m)
        g = res.gt_mixed & np.isfinite(res.depth_m)
        s = sep & np.isfinite(res.depth_m)
        tp += int((m & g).sum())
        fp += int((m & ~g).sum())
        fn += int((~m & g).sum())
        tps += int((m & s).sum())
        ns += int(s.sum())
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1), tps / max(ns, 1)


@pytest.mark.parametrize(
    "noise, p_min, r_min, r_sep_min", [(False, 0.88, 0.80, 0.95), (True, 0.90, 0.75, 0.92)]
)
def test_precision_and_recall_against_mixed_pixels(frames, noise, p_min, r_min, r_sep_min):
    precision, recall, recall_sep = scores(frames, JumpEdgeParams(), noise)
    assert precision >= p_min, (precision, recall, recall_sep)
    assert recall >= r_min, (precision, recall, recall_sep)
    assert recall_sep >= r_sep_min, (precision, recall, recall_sep)


def test_the_chosen_aggregation_beats_any_neighbour_on_precision(frames):
    # "any" (max over neighbours) flags the pure pixels beside each curtain too.
    p_both, r_both, _ = scores(frames, JumpEdgeParams(), True)
    p_any, r_any, _ = scores(frames, JumpEdgeParams(aggregation="any"), True)
    assert p_both > p_any + 0.3
    assert r_any >= r_both


def test_the_noise_test_removes_the_noise_flags_and_keeps_the_separable_mixed_pixels(frames):
    p_on, _, rs_on = scores(frames, JumpEdgeParams(), True)
    p_off, _, rs_off = scores(frames, JumpEdgeParams(noise_sigmas=0.0), True)
    assert p_on > p_off + 0.3  # measured: 0.94 against 0.49
    assert rs_on >= rs_off - 0.05  # 0.96 against 0.99


def test_flags_on_a_sim_frame_keep_every_pixel(frames):
    from plantnbv.edge.filters import FilterParams, compute_flags

    nf, noisy, _ = frames[0]
    box = sim.make_scene(KINDS[0], SEEDS[0]).plants[0].box_world
    p = FilterParams(box_min_m=box[0], box_max_m=box[1])
    flags = compute_flags(
        noisy.depth_m,
        noisy.amplitude,
        noisy.K,
        noisy.distortion,
        noisy.T_world_camera,
        p,
        saturated=noisy.saturated,
    )
    valid = np.isfinite(noisy.depth_m)
    assert np.array_equal((flags & PixelFlag.VALID) > 0, valid)
    out = (flags & PixelFlag.OUT_OF_BOX) > 0
    leaf = noisy.gt_leaf_id > 0
    assert out[~leaf & valid].mean() > 0.5  # most background is outside the plant's box
    assert out[leaf & ~noisy.gt_mixed].mean() < 0.05  # leaves are inside it


@pytest.mark.timeout(900)
def test_snapshot_command_writes_npz_with_flags_and_png(tmp_path):
    npz, png = tmp_path / "f.npz", tmp_path / "f.png"
    rc = subprocess.run(
        [
            sys.executable,
            "-m",
            "plantnbv.edge.cli",
            "snapshot",
            "--scene",
            "occlusion",
            "--seed",
            "0",
            "-o",
            str(npz),
            "--png",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=generous_timeout_s(5.0),  # a render and a figure: ~5 s idle
    )
    assert rc.returncode == 0, rc.stderr
    z = np.load(npz)
    for key in ("depth_m", "amplitude", "K", "T_world_camera", "gt_leaf_id", "gt_mixed", "flags"):
        assert key in z.files
    assert z["depth_m"].dtype == np.float32 and z["flags"].dtype == np.uint8
    assert ((z["flags"] & PixelFlag.JUMP_EDGE) > 0).sum() >= 100
    assert png.stat().st_size > 10_000
    # and the filter command reproduces the flags from the same file
    out = tmp_path / "g.npz"
    rc2 = subprocess.run(
        [sys.executable, "-m", "plantnbv.edge.cli", "filter", str(npz), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=generous_timeout_s(2.0),
    )
    assert rc2.returncode == 0, rc2.stderr
    g = np.load(out)
    jump_a = (z["flags"] & PixelFlag.JUMP_EDGE) > 0
    jump_b = (g["flags"] & PixelFlag.JUMP_EDGE) > 0
    assert np.array_equal(jump_a, jump_b)
