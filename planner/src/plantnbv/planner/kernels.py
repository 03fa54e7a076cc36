"""Compiled inner loops of the planner (numba; docs/planner.md, "Speed").

The planner's per-ray and per-voxel work is a loop with an early exit or a handful of scalar
operations per element, which NumPy can only express as whole-array passes (every step of every
ray, temporaries per operation). These kernels run the same arithmetic, element by element, in
machine code: the float32/float64 types of each quantity are those of the vectorised versions
they replace, so the results agree with them to the rounding of a fused multiply-add.

Compiled on first use and cached on disk next to this file (``cache=True``); ``warm()`` compiles
every kernel ahead of a timed run. ``nogil``: a planner thread does not hold up the node's
transport threads while it plans.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def march_rays(
    o: np.ndarray,
    d: np.ndarray,
    blocking: np.ndarray,
    origin: np.ndarray,
    box_max: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    min_range: float,
    max_range: float,
    step_voxels: float,
    out_voxel: np.ndarray,
    out_depth: np.ndarray,
) -> None:
    """March rays to their first blocking voxel (see ``OccupancyVolume.march``), in place.

    Args:
        o, d: (R, 3) float64 origins [m] and directions per unit z-depth.
        blocking: (n_voxels,) bool.
        origin, box_max: (3,) float64 box corners [m]; ``voxel`` its voxel side [m].
        shape: (3,) int64 grid shape.
        min_range, max_range: z-depth span searched [m]; ``step_voxels`` the sampling step.
        out_voxel, out_depth: (R,) outputs, prefilled with -1 and inf.
    """
    sy = shape[2]
    sx = shape[1] * shape[2]
    z_min = max(min_range, 1e-3)
    for r in range(o.shape[0]):
        # Slab test: the z-depth span of the ray inside the box.
        z_in = -np.inf
        z_out = np.inf
        for a in range(3):
            inv = 1.0 / d[r, a]
            t0 = (origin[a] - o[r, a]) * inv
            t1 = (box_max[a] - o[r, a]) * inv
            if math.isnan(t0):
                continue
            if math.isnan(t1):
                z_in = np.nan
                break
            z_in = max(z_in, min(t0, t1))
            z_out = min(z_out, max(t0, t1))
        if math.isnan(z_in):
            continue
        z_in = max(z_in, z_min)
        z_out = min(z_out, max_range)
        if not z_out > z_in:
            continue
        norm = math.sqrt(d[r, 0] * d[r, 0] + d[r, 1] * d[r, 1] + d[r, 2] * d[r, 2])
        dz = step_voxels * voxel / norm
        n_last = int(math.floor((z_out - z_in) / dz))
        g0x = np.float32((o[r, 0] - origin[0]) / voxel)
        g0y = np.float32((o[r, 1] - origin[1]) / voxel)
        g0z = np.float32((o[r, 2] - origin[2]) / voxel)
        dgx = np.float32(d[r, 0] / voxel)
        dgy = np.float32(d[r, 1] / voxel)
        dgz = np.float32(d[r, 2] / voxel)
        z_first = np.float32(z_in)
        for s in range(n_last + 1):
            z = np.float32(z_in + dz * np.float32(s))
            i = min(max(int(math.floor(g0x + z * dgx)), 0), shape[0] - 1)
            j = min(max(int(math.floor(g0y + z * dgy)), 0), shape[1] - 1)
            k = min(max(int(math.floor(g0z + z * dgz)), 0), shape[2] - 1)
            flat = i * sx + j * sy + k
            if not blocking[flat]:
                continue
            # One voxel before the stop: the step may have jumped over the set's first voxel.
            zb = max(np.float64(z) - 0.5 * dz, np.float64(z_first))
            i = min(max(int(math.floor(g0x + zb * dgx)), 0), shape[0] - 1)
            j = min(max(int(math.floor(g0y + zb * dgy)), 0), shape[1] - 1)
            k = min(max(int(math.floor(g0z + zb * dgz)), 0), shape[2] - 1)
            fb = i * sx + j * sy + k
            if blocking[fb]:
                out_voxel[r] = fb
                out_depth[r] = zb
            else:
                out_voxel[r] = flat
                out_depth[r] = np.float64(z)
            break


@_jit
def integrate_voxels(
    origin: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    lut_pixel: np.ndarray,
    lut_geom: np.ndarray,
    limit: np.ndarray,
    surf: np.ndarray,
    hit_points: np.ndarray,
    band: float,
    log_odds_hit: float,
    log_odds_miss: float,
    log_odds_min: float,
    log_odds_max: float,
    log_odds: np.ndarray,
    observed: np.ndarray,
    looked: np.ndarray,
) -> tuple[int, int]:
    """One frame's update of every voxel (see ``OccupancyVolume.integrate``), in place.

    Each voxel centre is projected into the frame through the pixel look-up table; the pixel's
    free-space limit and surface depth decide miss, hit (the band about the surface) and the
    looked-into layer behind it.

    Args:
        origin: (3,) float64 box corner [m]; ``voxel`` the voxel side [m]; ``shape`` (3,) int64.
        R, t: (3, 3) and (3,) float32 camera rotation and centre (world).
        lut_pixel: (n·n,) int64 pixel of each LUT cell (-1: outside the image).
        lut_geom: (4,) float64 ``x0, y0, scale_x, scale_y`` of the LUT grid.
        limit, surf: (H·W + 1,) float32 free-space limit and surface depth per pixel (NaN: none;
            the last entry NaN for voxels outside the image).
        hit_points: (n_voxels,) bool, the voxels holding a measured point.
        band: the surface band half-width [m]; the log-odds model as ``VolumeParams``.
        log_odds, observed, looked: the volume's arrays, updated.

    Returns:
        (hits, misses) this frame.
    """
    n_lut = int(math.sqrt(lut_pixel.shape[0]) + 0.5)
    x0, y0 = np.float32(lut_geom[0]), np.float32(lut_geom[1])
    scx, scy = np.float32(lut_geom[2]), np.float32(lut_geom[3])
    nlf = np.float32(n_lut)
    outside = limit.shape[0] - 1
    b32 = np.float32(band)
    two_vox = np.float32(2.0 * voxel)
    lo_hit, lo_miss = np.float32(log_odds_hit), np.float32(log_odds_miss)
    lo_min, lo_max = np.float32(log_odds_min), np.float32(log_odds_max)
    # Each centre coordinate times each rotation entry, per grid axis: the camera coordinates
    # of a voxel are then three float32 sums, in the order of ``(c - t) @ R``.
    prod = []
    for a in range(3):
        c = np.empty(shape[a], np.float32)
        for i in range(shape[a]):
            c[i] = np.float32(origin[a] + (i + 0.5) * voxel) - t[a]
        prod.append(np.outer(c, R[a]).astype(np.float32))  # (n_a, 3)
    px_, py_, pz_ = prod[0], prod[1], prod[2]
    n_hit = 0
    n_miss = 0
    v = 0
    for i in range(shape[0]):
        for j in range(shape[1]):
            ax, ay, az = px_[i, 0] + py_[j, 0], px_[i, 1] + py_[j, 1], px_[i, 2] + py_[j, 2]
            for k in range(shape[2]):
                px = ax + pz_[k, 0]
                py = ay + pz_[k, 1]
                z = az + pz_[k, 2]
                pix = outside
                if z > np.float32(1e-3):
                    gx = (px / z - x0) * scx
                    gy = (py / z - y0) * scy
                    if gx >= 0 and gx < nlf and gy >= 0 and gy < nlf:
                        q = lut_pixel[int(gy) * n_lut + int(gx)]
                        if q >= 0:
                            pix = q
                if pix == outside and not hit_points[v]:
                    v += 1
                    continue  # no information about this voxel in this frame
                lim = limit[pix]
                hit = hit_points[v] or abs(z - surf[pix]) <= b32
                if hit:
                    n_hit += 1
                    log_odds[v] = min(max(log_odds[v] + lo_hit, lo_min), lo_max)
                    observed[v] = True
                elif z < lim - b32:
                    n_miss += 1
                    log_odds[v] = min(max(log_odds[v] + lo_miss, lo_min), lo_max)
                    observed[v] = True
                elif not observed[v] and z > lim + b32 and z <= (lim + b32) + two_vox:
                    looked[v] = True
                v += 1
    return n_hit, n_miss


@_jit
def frame_rays_prep(
    depth: np.ndarray,
    flags: np.ndarray,
    rays: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    origin: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    window: int,
    hit_points: np.ndarray,
    limit: np.ndarray,
    surf: np.ndarray,
) -> None:
    """Per pixel of a frame: its surface point's voxel, free-space limit and surface depth.

    Pixel classes as ``OccupancyVolume.integrate``: a surface pixel (VALID, finite positive
    depth, not a jump edge, low amplitude or saturated) marks the voxel of its point as hit and
    limits free space at its depth; a jump-edge pixel limits it at the nearest surface in the
    ``(2·window + 1)²`` neighbourhood (clipped to the image), or its own depth if nearer.

    Args:
        depth: (H, W) float64 z-depth [m]; ``flags`` (H, W) uint8; ``rays`` (H, W, 3) z = 1 rays.
        R, t: (3, 3), (3,) float64 camera pose; origin, voxel, shape: the grid.
        hit_points: (n_voxels,) bool, set where a surface point falls.
        limit, surf: (H·W + 1,) float32 outputs, NaN where no information (the last entry too).
    """
    H, W = depth.shape
    surface = np.zeros((H, W), np.bool_)
    for y in range(H):
        for x in range(W):
            z = depth[y, x]
            f = flags[y, x]
            if (f & 1) == 0 or not (z > 0) or not math.isfinite(z) or (f & (8 | 16)) != 0:
                continue
            if (f & 2) != 0:
                continue
            surface[y, x] = True
    for y in range(H):
        for x in range(W):
            q = y * W + x
            limit[q] = np.nan
            surf[q] = np.nan
            z = depth[y, x]
            if surface[y, x]:
                limit[q] = np.float32(z)
                surf[q] = np.float32(z)
                px, py, pz = z * rays[y, x, 0], z * rays[y, x, 1], z * rays[y, x, 2]
                ok = True
                flat = 0
                for a in range(3):
                    w = px * R[a, 0] + py * R[a, 1] + pz * R[a, 2] + t[a]
                    g = int(math.floor((w - origin[a]) / voxel))
                    if g < 0 or g >= shape[a]:
                        ok = False
                        break
                    flat = flat * shape[a] + g
                if ok:
                    hit_points[flat] = True
                continue
            f = flags[y, x]
            if (f & 1) == 0 or (f & 2) == 0 or (f & (8 | 16)) != 0:
                continue
            if not (z > 0) or not math.isfinite(z):
                continue
            fg = np.inf
            for yy in range(max(y - window, 0), min(y + window + 1, H)):
                for xx in range(max(x - window, 0), min(x + window + 1, W)):
                    if surface[yy, xx] and depth[yy, xx] < fg:
                        fg = depth[yy, xx]
            limit[q] = np.float32(min(fg, z))
    limit[H * W] = np.nan
    surf[H * W] = np.nan


_WARM = [False]


def warm() -> None:
    """Compile (or load from the cache) every kernel, on tiny inputs; once per process."""
    if _WARM[0]:
        return
    shape = np.array([2, 2, 2], np.int64)
    origin = np.zeros(3)
    blocking = np.ones(8, bool)
    o = np.array([[0.01, 0.01, -1.0]])
    d = np.array([[0.0, 0.0, 1.0]])
    vox, dep = np.full(1, -1, np.int64), np.full(1, np.inf)
    march_rays(o, d, blocking, origin, origin + 0.02, 0.01, shape, 0.0, np.inf, 2.0, vox, dep)
    lo = np.zeros(8, np.float32)
    integrate_voxels(
        origin, 0.01, shape, np.eye(3, dtype=np.float32), np.zeros(3, np.float32),
        np.zeros(4, np.int64), np.zeros(4), np.full(2, np.nan, np.float32),
        np.full(2, np.nan, np.float32), np.zeros(8, bool), 0.01, 0.85, -0.4, -2.0, 3.5, lo,
        np.zeros(8, bool), np.zeros(8, bool),
    )  # fmt: skip
    rays = np.ones((2, 2, 3))
    rays.setflags(write=False)  # the camera's rays are a shared, read-only cache
    frame_rays_prep(
        np.full((2, 2), 0.01), np.ones((2, 2), np.uint8), rays, np.eye(3),
        np.zeros(3), origin, 0.01, shape, 1, np.zeros(8, bool), np.zeros(5, np.float32),
        np.zeros(5, np.float32),
    )  # fmt: skip
    _WARM[0] = True
