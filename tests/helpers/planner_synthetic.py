"""Hand-built organized clouds for tests and benchmarks of the planner (no simulator needed).

A scene is a list of elliptic planar leaves in the camera frame in front of a wall. Each pixel is
supersampled; a pixel whose samples hit different surfaces gets the mean of their depths (a crude
stand-in for the ToF phasor mix, enough to put mixed points *between* the surfaces) and is flagged
JUMP_EDGE when its samples span more than ``edge_gap_m`` or a 4-neighbour's depth differs by more
than that (so the curtain is connected, as with an angle-based filter); the wall is flagged OUT_OF_BOX.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from helpers.camcube import CAMCUBE_K
from plantnbv.common.geometry import rotation_about_axis


@dataclass(frozen=True)
class SynthLeaf:
    """An elliptic planar leaf (camera frame).

    Attributes:
        centre_m: centre of the ellipse [m].
        normal: plane normal (any orientation; normalised).
        radii_m: semi-axes (a, b) in the plane [m].
        angle_rad: in-plane rotation of the major axis.
    """

    centre_m: tuple[float, float, float]
    normal: tuple[float, float, float] = (0.0, 0.0, -1.0)
    radii_m: tuple[float, float] = (0.03, 0.02)
    angle_rad: float = 0.0


@dataclass(frozen=True, eq=False)
class SynthFrame:
    """A rendered synthetic frame with ground truth."""

    depth_m: np.ndarray
    amplitude: np.ndarray
    flags: np.ndarray
    K: np.ndarray
    gt_leaf_id: np.ndarray  # 1-based leaf id of the majority sample, 0 = wall / none
    gt_mixed: np.ndarray  # samples hit different surfaces


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def render(
    leaves: list[SynthLeaf],
    wall_z_m: float = 0.40,
    size: int = 200,
    K: np.ndarray = CAMCUBE_K,
    supersample: int = 3,
    noise_m: float = 0.0,
    seed: int = 0,
    edge_gap_m: float = 0.01,
    box_z_m: float = 0.30,
) -> SynthFrame:
    """Ray-cast ``leaves`` (pinhole ``K``, no distortion) in front of a wall at ``wall_z_m``.

    Args:
        leaves: the leaves, ids 1.. in list order.
        wall_z_m: depth of the fronto-parallel background wall [m].
        size: image width = height [px].
        K: 3×3 camera matrix.
        supersample: samples per pixel side.
        noise_m: Gaussian depth noise σ [m].
        seed: noise seed.
        edge_gap_m: samples spanning more than this depth range make a JUMP_EDGE pixel [m].
        box_z_m: pixels deeper than this are OUT_OF_BOX [m].
    """
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    grid = (size, size, s, s)
    us = np.broadcast_to(u[..., None, None] + off[None, None, None, :], grid).reshape(
        size, size, -1
    )
    vs = np.broadcast_to(v[..., None, None] + off[None, None, :, None], grid).reshape(
        size, size, -1
    )
    x = (us - K[0, 2]) / K[0, 0]
    y = (vs - K[1, 2]) / K[1, 1]
    r = np.stack([x, y, np.ones_like(x)], axis=-1)  # (H, W, S, 3), z = 1
    z = np.full(x.shape, wall_z_m)
    ids = np.zeros(x.shape, dtype=np.int32)
    for i, leaf in enumerate(leaves, start=1):
        n = np.asarray(leaf.normal, float)
        n /= np.linalg.norm(n)
        c = np.asarray(leaf.centre_m, float)
        denom = r @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (c @ n) / denom  # z of the hit (rays have z = 1)
        p = t[..., None] * r
        e1, e2 = _basis(n)
        ca, sa = np.cos(leaf.angle_rad), np.sin(leaf.angle_rad)
        a1, a2 = ca * e1 + sa * e2, -sa * e1 + ca * e2
        rel = p - c
        inside = ((rel @ a1) / leaf.radii_m[0]) ** 2 + ((rel @ a2) / leaf.radii_m[1]) ** 2 <= 1.0
        hit = inside & np.isfinite(t) & (t > 0) & (t < z)
        z = np.where(hit, t, z)
        ids = np.where(hit, i, ids)
    depth = z.mean(axis=-1)
    span = z.max(axis=-1) - z.min(axis=-1)
    mixed = np.any(ids != ids[..., :1], axis=-1)
    if noise_m > 0:
        depth = depth + np.random.default_rng(seed).normal(0.0, noise_m, depth.shape)
    # Majority id per pixel.
    n_ids = len(leaves) + 1
    counts = np.stack([(ids == k).sum(-1) for k in range(n_ids)], axis=-1)
    gt = counts.argmax(-1).astype(np.uint16)
    flags = np.ones((size, size), np.uint8)
    # Like an angle-based jump-edge filter: a pixel is flagged when its samples span a gap, or
    # when a 4-neighbour's depth differs by more than the gap (both sides of a discontinuity).
    jump = span > edge_gap_m
    dz_x = np.abs(np.diff(depth, axis=1)) > edge_gap_m
    dz_y = np.abs(np.diff(depth, axis=0)) > edge_gap_m
    jump[:, 1:] |= dz_x
    jump[:, :-1] |= dz_x
    jump[1:, :] |= dz_y
    jump[:-1, :] |= dz_y
    flags[jump] |= 2
    flags[depth > box_z_m] |= 4
    amplitude = (1.0 / depth**2).astype(np.float32)
    return SynthFrame(
        depth_m=depth.astype(np.float32),
        amplitude=amplitude,
        flags=flags,
        K=K.copy(),
        gt_leaf_id=gt,
        gt_mixed=mixed,
    )


def occlusion_scene(noise_m: float = 0.0005, seed: int = 0) -> SynthFrame:
    """A front leaf half covering a leaf 3 cm behind it (the paper's Fig. 6 situation)."""
    return render(
        [
            SynthLeaf((-0.012, 0.0, 0.17), (0.0, 0.15, -1.0), (0.03, 0.022)),
            SynthLeaf((0.025, 0.005, 0.20), (0.2, 0.0, -1.0), (0.032, 0.022), 0.3),
        ],
        noise_m=noise_m,
        seed=seed,
    )


def ambiguity_scene(noise_m: float = 0.0005, seed: int = 0) -> SynthFrame:
    """Two parallel overlapping leaves 5 mm apart in depth (the paper's Fig. 7)."""
    return render(
        [
            SynthLeaf((-0.018, 0.0, 0.180), (0.0, 0.0, -1.0), (0.03, 0.02)),
            SynthLeaf((0.022, 0.003, 0.185), (0.0, 0.0, -1.0), (0.03, 0.02), 0.2),
        ],
        noise_m=noise_m,
        seed=seed,
        edge_gap_m=0.003,
    )


def single_leaf_scene(noise_m: float = 0.0005, seed: int = 0) -> SynthFrame:
    """One frontal leaf in front of a wall: only its outline is a jump edge."""
    return render(
        [SynthLeaf((0.0, 0.0, 0.18), (0.0, 0.0, -1.0), (0.035, 0.025))], noise_m=noise_m, seed=seed
    )


def tilted(normal_deg: float, axis=(0.0, 1.0, 0.0)) -> tuple[float, float, float]:
    """The normal (0, 0, −1) tilted by ``normal_deg`` about ``axis`` (helper for scenes)."""
    n = rotation_about_axis(np.asarray(axis, float), np.radians(normal_deg)) @ [0.0, 0.0, -1.0]
    return tuple(float(v) for v in n)
