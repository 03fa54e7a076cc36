"""The occupancy volume's integration and ray march written as whole-array NumPy passes.

The planner runs them as compiled loops (:mod:`plantnbv.planner.kernels`); these vectorised
versions (the planner's own before the kernels) state the same arithmetic another way, so the
tests can hold the kernels to them.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from plantnbv.common.geometry import pixel_rays
from plantnbv.planner.volume import (
    JUMP_EDGE,
    LOW_AMPLITUDE,
    SATURATED,
    VALID,
    OccupancyVolume,
    _pixel_lut,
)


def integrate(vol: OccupancyVolume, depth_m, flags, K, T_world_camera, distortion=None) -> None:
    """One frame into ``vol``, as :meth:`OccupancyVolume.integrate` (whole-array passes)."""
    p = vol.params
    depth = np.asarray(depth_m, dtype=np.float64)
    fl = np.asarray(flags).astype(np.uint8)
    H, W = depth.shape
    rays = pixel_rays(K, distortion, H, W)
    with np.errstate(invalid="ignore"):
        valid = ((fl & VALID) != 0) & np.isfinite(depth) & (depth > 0)
    bad = (fl & (LOW_AMPLITUDE | SATURATED)) != 0
    jump = valid & ((fl & JUMP_EDGE) != 0) & ~bad
    surface = valid & ~jump & ~bad
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    hit = np.zeros(vol.n_voxels, bool)
    fi = vol.flat_index((depth[surface, None] * rays[surface]) @ R.T + t)
    hit[fi[fi >= 0]] = True
    z_surf = np.where(surface, depth, np.inf)
    fg = ndimage.minimum_filter(z_surf, size=2 * p.jump_window_px + 1, mode="nearest")
    limit = np.where(surface, depth, np.where(jump, np.minimum(fg, depth), np.inf))
    limit = np.append(np.where(np.isfinite(limit), limit, np.nan).astype(np.float32), np.nan)
    surf = np.append(np.where(surface, depth, np.nan).astype(np.float32), np.nan)
    # Every voxel centre projected into the frame.
    R32, t32 = R.astype(np.float32), t.astype(np.float32)
    pc = (vol.voxel_centers().astype(np.float32) - t32) @ R32
    z = pc[:, 2]
    lut = _pixel_lut(K, distortion, H, W)
    with np.errstate(divide="ignore", invalid="ignore"):
        gx = (pc[:, 0] / z - lut.x0) * lut.scale_x
        gy = (pc[:, 1] / z - lut.y0) * lut.scale_y
    ok = (z > 1e-3) & (gx >= 0) & (gx < lut.n) & (gy >= 0) & (gy < lut.n)
    gi = np.where(ok, gy, 0).astype(np.int64) * lut.n + np.where(ok, gx, 0).astype(np.int64)
    pix = lut.pixel[gi]
    pix = np.where(ok & (pix >= 0), pix, H * W)
    lim, surf_lim = limit[pix], surf[pix]
    band = p.free_margin_voxels * vol.voxel_m
    with np.errstate(invalid="ignore"):
        miss = z < lim - band
        hit |= np.abs(z - surf_lim) <= band
    miss &= ~hit
    vol.log_odds += np.where(
        hit, np.float32(p.log_odds_hit), np.where(miss, np.float32(p.log_odds_miss), 0)
    ).astype(np.float32)
    np.clip(vol.log_odds, p.log_odds_min, p.log_odds_max, out=vol.log_odds)
    vol.observed |= hit | miss
    with np.errstate(invalid="ignore"):
        behind = (z > lim + band) & (z <= lim + band + 2.0 * vol.voxel_m)
    vol.looked |= behind & ~vol.observed


def march(vol: OccupancyVolume, o, d, blocking, min_range_m=0.0, max_range_m=np.inf, step=2.0):
    """:meth:`OccupancyVolume.march` with every step of every ray sampled at once."""
    o = np.asarray(o, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    voxel = np.full(len(d), -1, np.int64)
    depth = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (vol.origin_m - o) * inv
        t1 = (vol.box_max_m - o) * inv
    lo = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
    hi = np.where(np.isnan(t0), np.inf, np.maximum(t0, t1))
    z_in = np.maximum(np.max(lo, axis=1), max(min_range_m, 1e-3))
    z_out = np.minimum(np.min(hi, axis=1), max_range_m)
    rid = np.flatnonzero(z_out > z_in)
    if not len(rid):
        return voxel, depth
    strides = np.array([vol.shape[1] * vol.shape[2], vol.shape[2], 1], np.int64)
    dz = step * vol.voxel_m / np.linalg.norm(d[rid], axis=1)
    n_last = np.floor((z_out[rid] - z_in[rid]) / dz).astype(np.int64)
    steps = np.arange(int(n_last.max()) + 1, dtype=np.float32)
    z = (z_in[rid, None] + dz[:, None] * steps[None, :]).astype(np.float32)
    g0 = ((o[rid] - vol.origin_m) / vol.voxel_m).astype(np.float32)
    dg = (d[rid] / vol.voxel_m).astype(np.float32)
    flat = np.zeros(z.shape, np.int64)
    for a in range(3):
        ia = np.floor(g0[:, a, None] + z * dg[:, a, None]).astype(np.int64)
        flat += np.clip(ia, 0, vol.shape[a] - 1) * strides[a]
    stop = blocking[flat] & (steps[None, :] <= n_last[:, None])
    first = np.argmax(stop, axis=1)
    r = np.arange(len(rid))
    met = stop[r, first]
    r, first = r[met], first[met]
    vox, zh = flat[r, first], z[r, first]
    zb = np.maximum(zh - 0.5 * dz[r], z[r, 0])
    fb = np.zeros(len(r), np.int64)
    for a in range(3):
        ia = np.floor(g0[r, a] + zb * dg[r, a]).astype(np.int64)
        fb += np.clip(ia, 0, vol.shape[a] - 1) * strides[a]
    back = blocking[fb]
    voxel[rid[r]] = np.where(back, fb, vox)
    depth[rid[r]] = np.where(back, zb, zh)
    return voxel, depth


def predict_terms(scorer, poses, target_masks, cells):
    """``ViewScorer.predict_many``'s terms with the rays marched and tallied as whole arrays."""
    from plantnbv.planner.volume import OCCUPIED, UNKNOWN

    p = scorer.params
    rays = scorer.rays(cells)
    Rs = np.stack([np.asarray(T)[:3, :3] for T in poses])
    d = np.einsum("cij,rj->cri", Rs, rays).reshape(-1, 3)
    o = np.repeat(np.stack([np.asarray(T)[:3, 3] for T in poses]), len(rays), axis=0)
    vox, rng = march(scorer.volume, o, d, scorer.blocking, p.min_range_m, p.max_range_m)
    which = np.repeat(np.arange(len(poses)), len(rays))
    met = vox >= 0
    pos, rr, which = vox[met], rng[met], which[met]
    st = scorer.state[pos]
    seen = (st == UNKNOWN) & ~scorer.looked[pos]
    area = rr * rr * scorer.cell_sr * (p.score_rays / cells) ** 2
    if len(scorer.normals) == len(scorer.state) and scorer.cos_min < 1.0:
        # footprint on the nearest observed surface's plane (a zero normal: facing the ray)
        nv = scorer.normals[pos].astype(np.float64)
        dm = d[met]
        cos = np.abs(np.einsum("ij,ij->i", dm, nv)) / np.linalg.norm(dm, axis=1)
        cos = np.where(np.any(nv != 0, axis=1), np.maximum(cos, scorer.cos_min), 1.0)
        area = area / cos
    masks = np.stack(target_masks)
    tgt = seen & masks[which, pos]
    fr = seen & ~tgt & scorer.frontier[pos]
    k = len(poses)
    pairs = np.unique(which[tgt] * np.int64(len(scorer.state)) + pos[tgt])
    return np.stack(
        [
            np.bincount(which[tgt], area[tgt], minlength=k),
            np.bincount(which[fr], area[fr], minlength=k),
            np.bincount(pairs // len(scorer.state), minlength=k),
            np.bincount(which[st == OCCUPIED], minlength=k),
        ],
        axis=1,
    )
