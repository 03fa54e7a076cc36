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
def _slab(z_in: float, z_out: float, lo: float, hi: float, o: float, d: float):
    """One axis of the slab test (NaN: the ray runs in the slab's boundary plane)."""
    if math.isnan(z_in):
        return z_in, z_out
    inv = 1.0 / d
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    if math.isnan(t0):
        return z_in, z_out
    if math.isnan(t1):
        return np.nan, z_out
    return max(z_in, min(t0, t1)), min(z_out, max(t0, t1))


@_jit
def _march_one(
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz_: float,
    blocking: np.ndarray,
    origin: np.ndarray,
    box_max: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    z_min: float,
    max_range: float,
    step_voxels: float,
) -> tuple[int, float]:
    """One ray of :func:`march_rays`: (flat id of its first blocking voxel or -1, z-depth)."""
    # Slab test: the z-depth span of the ray inside the box.
    z_in, z_out = _slab(-np.inf, np.inf, origin[0], box_max[0], ox, dx)
    z_in, z_out = _slab(z_in, z_out, origin[1], box_max[1], oy, dy)
    z_in, z_out = _slab(z_in, z_out, origin[2], box_max[2], oz, dz_)
    if math.isnan(z_in):
        return -1, np.inf
    z_in = max(z_in, z_min)
    z_out = min(z_out, max_range)
    if not z_out > z_in:
        return -1, np.inf
    dz = step_voxels * voxel / math.sqrt(dx * dx + dy * dy + dz_ * dz_)
    n_last = int(math.floor((z_out - z_in) / dz))
    g0x = np.float32((ox - origin[0]) / voxel)
    g0y = np.float32((oy - origin[1]) / voxel)
    g0z = np.float32((oz - origin[2]) / voxel)
    dgx = np.float32(dx / voxel)
    dgy = np.float32(dy / voxel)
    dgz = np.float32(dz_ / voxel)
    sy = shape[2]
    sx = shape[1] * shape[2]
    nx1, ny1, nz1 = shape[0] - 1, shape[1] - 1, shape[2] - 1
    z_first = np.float32(z_in)
    for s in range(n_last + 1):
        z = np.float32(z_in + dz * s)  # s < 2^24: exact as float32, as the float32 step was
        # Truncation, not floor: the two differ only below 0, where both clamp to 0.
        i = min(max(int(g0x + z * dgx), 0), nx1)
        j = min(max(int(g0y + z * dgy), 0), ny1)
        k = min(max(int(g0z + z * dgz), 0), nz1)
        flat = i * sx + j * sy + k
        if not blocking[flat]:
            continue
        # One voxel before the stop: the step may have jumped over the set's first voxel.
        zb = max(np.float64(z) - 0.5 * dz, np.float64(z_first))
        i = min(max(int(g0x + zb * dgx), 0), nx1)
        j = min(max(int(g0y + zb * dgy), 0), ny1)
        k = min(max(int(g0z + zb * dgz), 0), nz1)
        fb = i * sx + j * sy + k
        if blocking[fb]:
            return fb, zb
        return flat, np.float64(z)
    return -1, np.inf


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
    z_min = max(min_range, 1e-3)
    for r in range(o.shape[0]):
        out_voxel[r], out_depth[r] = _march_one(
            o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], blocking, origin, box_max,
            voxel, shape, z_min, max_range, step_voxels,
        )  # fmt: skip


@_jit
def score_poses(
    poses: np.ndarray,
    rays: np.ndarray,
    blocking: np.ndarray,
    origin: np.ndarray,
    box_max: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    min_range: float,
    max_range: float,
    state: np.ndarray,
    looked: np.ndarray,
    frontier: np.ndarray,
    masks: np.ndarray,
    mask_of: np.ndarray,
    cell_sr: float,
    cell_scale: float,
) -> np.ndarray:
    """What each camera pose would see first along its rays (see ``ViewScorer.predict_many``).

    Each ray is marched to its first blocking voxel; an unknown voxel that no view has looked
    into is new area ``z² · cell_sr · cell_scale``: target area when the pose's target mask holds
    it, frontier area when the frontier does.

    Args:
        poses: (P, 4, 4) camera poses; rays: (R, 3) their view rays (z = 1, camera frame).
        blocking, state, looked, frontier: per voxel (bool, uint8 state, bool, bool).
        masks: (M, n_voxels) bool target masks; mask_of: (P,) the mask of each pose.

    Returns:
        (P, 4): target area [m²], frontier area [m²], distinct target voxels, rays that met an
        occupied voxel.
    """
    z_min = max(min_range, 1e-3)
    out = np.zeros((poses.shape[0], 4))
    stamp = np.full(state.shape[0], -1, np.int64)
    for c in range(poses.shape[0]):
        R = poses[c, :3, :3]
        ox, oy, oz = poses[c, 0, 3], poses[c, 1, 3], poses[c, 2, 3]
        m = mask_of[c]
        for r in range(rays.shape[0]):
            rx, ry, rz = rays[r, 0], rays[r, 1], rays[r, 2]
            dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
            dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
            dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
            pos, rng = _march_one(
                ox, oy, oz, dx, dy, dz, blocking, origin, box_max, voxel, shape, z_min,
                max_range, 2.0,
            )  # fmt: skip
            if pos < 0:
                continue
            st = state[pos]
            if st == 1:
                out[c, 3] += 1.0
            if st != 2 or looked[pos]:
                continue
            area = rng * rng * cell_sr * cell_scale
            if masks[m, pos]:
                out[c, 0] += area
                if stamp[pos] != c:
                    stamp[pos] = c
                    out[c, 2] += 1.0
            elif frontier[pos]:
                out[c, 1] += area
    return out


@_jit
def near_samples(
    samples: np.ndarray,
    ids: np.ndarray,
    centers: np.ndarray,
    origin: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    n_voxels: int,
) -> np.ndarray:
    """Which of the voxels ``ids`` (centres ``centers``) lie within one voxel side of a sample.

    A centre nearer than one voxel side to a sample is in the sample's voxel or one of its 26
    neighbours, so each sample looks at those 27 only.

    Args:
        samples: (S, 3) world points [m]; ids: (N,) flat voxel ids; centers: (N, 3) their centres.
        origin, voxel, shape: the grid; n_voxels: its size.

    Returns:
        (N,) bool.
    """
    slot = np.full(n_voxels, -1, np.int64)
    for i in range(ids.shape[0]):
        slot[ids[i]] = i
    out = np.zeros(ids.shape[0], np.bool_)
    r2 = voxel * voxel
    for s in range(samples.shape[0]):
        g0 = int(math.floor((samples[s, 0] - origin[0]) / voxel))
        g1 = int(math.floor((samples[s, 1] - origin[1]) / voxel))
        g2 = int(math.floor((samples[s, 2] - origin[2]) / voxel))
        for i in range(max(g0 - 1, 0), min(g0 + 2, shape[0])):
            for j in range(max(g1 - 1, 0), min(g1 + 2, shape[1])):
                for k in range(max(g2 - 1, 0), min(g2 + 2, shape[2])):
                    q = slot[(i * shape[1] + j) * shape[2] + k]
                    if q < 0 or out[q]:
                        continue
                    d0 = centers[q, 0] - samples[s, 0]
                    d1 = centers[q, 1] - samples[s, 1]
                    d2 = centers[q, 2] - samples[s, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 < r2:
                        out[q] = True
    return out


@_jit
def frontier_near(
    frontier: np.ndarray,
    shape: np.ndarray,
    origin: np.ndarray,
    voxel: float,
    point: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The frontier voxels whose centres lie within ``radius`` of a point (see ``region_mask``).

    The voxels of the cube of half-side ``radius`` about the point are visited in flat-index
    order; a centre's distance is ``sqrt((dx² + dy²) + dz²)``, as ``np.linalg.norm(axis=1)``.

    Args:
        frontier: (n_voxels,) bool; shape: (3,) int64 grid shape; origin, voxel: the grid.
        point: (3,) float64 world point [m]; radius: [m].

    Returns:
        (ids, centers): (N,) int64 flat ids ascending and (N, 3) float64 world centres [m].
    """
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = min(max(int(math.floor((point[a] - radius - origin[a]) / voxel)), 0), shape[a])
        hi[a] = min(max(int(math.floor((point[a] + radius - origin[a]) / voxel)) + 1, 0), shape[a])
        if hi[a] <= lo[a]:
            return np.zeros(0, np.int64), np.zeros((0, 3))
    n = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
    ids = np.empty(n, np.int64)
    centers = np.empty((n, 3))
    m = 0
    for i in range(lo[0], hi[0]):
        cx = origin[0] + (i + 0.5) * voxel
        dx = cx - point[0]
        for j in range(lo[1], hi[1]):
            cy = origin[1] + (j + 0.5) * voxel
            dy = cy - point[1]
            base = (i * shape[1] + j) * shape[2]
            for k in range(lo[2], hi[2]):
                if not frontier[base + k]:
                    continue
                cz = origin[2] + (k + 0.5) * voxel
                dz = cz - point[2]
                if math.sqrt((dx * dx + dy * dy) + dz * dz) <= radius:
                    ids[m] = base + k
                    centers[m, 0], centers[m, 1], centers[m, 2] = cx, cy, cz
                    m += 1
    return ids[:m], centers[:m]


@_jit
def nearest_distance_m(queries: np.ndarray, points: np.ndarray) -> float:
    """Smallest Euclidean distance from any query point to any point [m] (inf: no points).

    Each squared distance is summed over x, y, z in that order, as ``cKDTree.query`` sums it, so
    the result is the k-d tree's nearest distance to the last bit.

    Args:
        queries: (Q, 3) float64 points [m]; points: (N, 3) float64 points [m].
    """
    best = np.inf
    for a in range(queries.shape[0]):
        qx, qy, qz = queries[a, 0], queries[a, 1], queries[a, 2]
        for b in range(points.shape[0]):
            d0 = qx - points[b, 0]
            d1 = qy - points[b, 1]
            d2 = qz - points[b, 2]
            s = d0 * d0 + d1 * d1 + d2 * d2
            if s < best:
                best = s
    return math.sqrt(best)


@_jit
def _dilate_cube(src: np.ndarray, shape: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation of a flat 3-D grid by a ``(2r + 1)³`` cube (zero outside the grid)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    a = src.reshape((nx, ny, nz))
    b = np.zeros((nx, ny, nz), np.uint8)
    for i in range(nx):
        for j in range(ny):
            count = 0
            for k in range(min(r, nz)):
                count += a[i, j, k]
            for k in range(nz):
                if k + r < nz:
                    count += a[i, j, k + r]
                if k - r - 1 >= 0:
                    count -= a[i, j, k - r - 1]
                b[i, j, k] = count > 0
    c = np.zeros((nx, ny, nz), np.uint8)
    for i in range(nx):
        for j in range(ny):
            for jj in range(max(j - r, 0), min(j + r + 1, ny)):
                for k in range(nz):
                    c[i, j, k] |= b[i, jj, k]
    out = np.zeros((nx, ny, nz), np.uint8)
    for i in range(nx):
        for ii in range(max(i - r, 0), min(i + r + 1, nx)):
            for j in range(ny):
                for k in range(nz):
                    out[i, j, k] |= c[ii, j, k]
    return out.ravel()


@_jit
def frontier_masks(
    state: np.ndarray, shape: np.ndarray, radius: int
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The unknown space near observed surface (see ``ViewScorer``).

    Args:
        state: (n_voxels,) uint8 FREE 0 / OCCUPIED 1 / UNKNOWN 2.
        shape: (3,) grid shape; radius: the cube's half side [voxels] (0: the voxel itself).

    Returns:
        (frontier, blocking, n_near_observed, n_occupied): unknown voxels within ``radius`` (L∞)
        of an occupied one; those or occupied ones; the observed voxels that near; the occupied.
    """
    n = state.shape[0]
    occ = np.zeros(n, np.uint8)
    n_occ = 0
    for v in range(n):
        if state[v] == 1:
            occ[v] = 1
            n_occ += 1
    near_f = _dilate_cube(occ, shape, radius) if radius > 0 else occ
    frontier = np.zeros(n, np.bool_)
    blocking = np.zeros(n, np.bool_)
    n_near_obs = 0
    for v in range(n):
        near = near_f[v] != 0
        unknown = state[v] == 2
        frontier[v] = near and unknown
        blocking[v] = state[v] == 1 or (near and unknown)
        n_near_obs += near and not unknown
    return frontier, blocking, n_near_obs, n_occ


@_jit
def voxel_states(log_odds: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(n_voxels,) uint8 FREE 0 / OCCUPIED 1 / UNKNOWN 2 (see ``OccupancyVolume.states``)."""
    out = np.empty(log_odds.shape[0], np.uint8)
    for v in range(log_odds.shape[0]):
        out[v] = (1 if log_odds[v] > 0 else 0) if observed[v] else 2
    return out


@_jit
def state_centers(
    state: np.ndarray, value: int, shape: np.ndarray, origin: np.ndarray, voxel: float
) -> np.ndarray:
    """(N, 3) world centres [m] of the voxels in state ``value``, in flat order."""
    n = 0
    for v in range(state.shape[0]):
        n += state[v] == value
    out = np.empty((n, 3))
    m = 0
    v = 0
    for i in range(shape[0]):
        for j in range(shape[1]):
            for k in range(shape[2]):
                if state[v] == value:
                    out[m, 0] = origin[0] + (i + 0.5) * voxel
                    out[m, 1] = origin[1] + (j + 0.5) * voxel
                    out[m, 2] = origin[2] + (k + 0.5) * voxel
                    m += 1
                v += 1
    return out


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
        lut_pixel: (n·n,) int32 pixel of each LUT cell (-1: outside the image).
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
    # Surface depth per pixel (inf elsewhere): a window's nearest surface is its minimum.
    surface_z = np.full((H, W), np.inf)
    for y in range(H):
        for x in range(W):
            if surface[y, x]:
                surface_z[y, x] = depth[y, x]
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
                    fg = min(fg, surface_z[yy, xx])
            limit[q] = np.float32(min(fg, z))
    limit[H * W] = np.nan
    surf[H * W] = np.nan


# -- jump-edge regions ----------------------------------------------------------------------


@_jit
def finite_points(points: np.ndarray) -> np.ndarray:
    """(H, W) bool: the point's coordinate sum ``(x + y) + z`` is finite (NaN, ±inf propagate)."""
    H, W = points.shape[0], points.shape[1]
    out = np.empty((H, W), np.bool_)
    for y in range(H):
        for x in range(W):
            out[y, x] = math.isfinite((points[y, x, 0] + points[y, x, 1]) + points[y, x, 2])
    return out


@_jit
def column_medians(pts: np.ndarray) -> np.ndarray:
    """(3,) median of each column of (N, 3) finite points, as ``np.median(pts, axis=0)``.

    Odd N: the middle value; even N: ``(lower + upper) / 2`` of the two middle values.
    """
    n = pts.shape[0]
    out = np.empty(3)
    for a in range(3):
        v = np.sort(pts[:, a].copy())
        out[a] = v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2.0
    return out


@_jit
def _ring_near(
    H: int, W: int, rows: np.ndarray, cols: np.ndarray, w: int
) -> tuple[int, int, np.ndarray]:
    """(r0, c0, near): the window about the pixels and the mask of its pixels within ``w``
    (L∞) of one of them (a ``(2w + 1)²`` dilation, clipped to the image)."""
    r0, r1 = max(rows.min() - w, 0), min(rows.max() + w + 1, H)
    c0, c1 = max(cols.min() - w, 0), min(cols.max() + w + 1, W)
    near = np.zeros((r1 - r0, c1 - c0), np.bool_)
    for q in range(rows.shape[0]):
        y, x = rows[q] - r0, cols[q] - c0
        for yy in range(max(y - w, 0), min(y + w + 1, r1 - r0)):
            for xx in range(max(x - w, 0), min(x + w + 1, c1 - c0)):
                near[yy, xx] = True
    return r0, c0, near


@_jit
def ring_points(
    labels: np.ndarray, points: np.ndarray, rows: np.ndarray, cols: np.ndarray, w: int, leaf: int
) -> np.ndarray:
    """(N, 3) points of leaf ``leaf`` within ``w`` pixels (L∞) of the given pixels, row-major."""
    r0, c0, near = _ring_near(labels.shape[0], labels.shape[1], rows, cols, w)
    n = 0
    for y in range(near.shape[0]):
        for x in range(near.shape[1]):
            n += near[y, x] and labels[r0 + y, c0 + x] == leaf
    out = np.empty((n, 3))
    m = 0
    for y in range(near.shape[0]):
        for x in range(near.shape[1]):
            if near[y, x] and labels[r0 + y, c0 + x] == leaf:
                out[m, 0] = points[r0 + y, c0 + x, 0]
                out[m, 1] = points[r0 + y, c0 + x, 1]
                out[m, 2] = points[r0 + y, c0 + x, 2]
                m += 1
    return out


@_jit
def _add_unit(acc: np.ndarray, p: np.ndarray) -> None:
    """``acc += p / ‖p‖`` (the norm as ``sqrt((x² + y²) + z²)``)."""
    x, y, z = p[0], p[1], p[2]
    n = math.sqrt((x * x + y * y) + z * z)
    acc[0] += x / n
    acc[1] += y / n
    acc[2] += z / n


@_jit
def ring_unit_means(
    labels: np.ndarray,
    points: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    w: int,
    leaf_a: int,
    leaf_b: int,
) -> tuple[np.ndarray, int, np.ndarray, int]:
    """Mean unit ray of the :func:`ring_points` of two different leaves, in one pass: as
    ``(p / np.linalg.norm(p, axis=1, keepdims=True)).mean(0)`` (rows summed in order).

    Returns:
        (mean_a, n_a, mean_b, n_b); a mean is NaN when its leaf has no point there.
    """
    r0, c0, near = _ring_near(labels.shape[0], labels.shape[1], rows, cols, w)
    acc_a, acc_b = np.zeros(3), np.zeros(3)
    n_a = n_b = 0
    for y in range(near.shape[0]):
        for x in range(near.shape[1]):
            if not near[y, x]:
                continue
            lab = labels[r0 + y, c0 + x]
            if lab == leaf_a:
                _add_unit(acc_a, points[r0 + y, c0 + x])
                n_a += 1
            elif lab == leaf_b:
                _add_unit(acc_b, points[r0 + y, c0 + x])
                n_b += 1
    return acc_a / n_a, n_a, acc_b / n_b, n_b


# -- segmentation ----------------------------------------------------------------------------


@_jit
def _find(parent: np.ndarray, a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@_jit
def _union(parent: np.ndarray, a: int, b: int) -> None:
    ra, rb = _find(parent, a), _find(parent, b)
    if ra != rb:
        if ra < rb:
            parent[rb] = ra
        else:
            parent[ra] = rb


@_jit
def grow_regions(
    zs: np.ndarray,
    usable: np.ndarray,
    rx: np.ndarray,
    ry: np.ndarray,
    step: int,
    cos_thr: float,
    dist_max: float,
    seed_min: int,
    nx: np.ndarray,
    ny: np.ndarray,
    nz: np.ndarray,
    labels: np.ndarray,
) -> int:
    """Normals from the grid and region growing on them (see ``segmentation._segment_crop``).

    Normals: the cross product of the central differences (half-width ``step``) of the
    smoothed points, oriented towards the camera; a pixel has one when its whole
    ``(2·step + 1)²`` window is usable (NaN elsewhere). Regions: connected components of the 4-neighbour graph
    whose edges join pixels with normals within ``acos(cos_thr)`` and point-to-plane distances
    of at most ``dist_max`` both ways (union-find). Components of at least ``seed_min`` pixels
    are numbered 1.. in the raster order of their first pixel; the others get 0.

    Args:
        zs: (H, W) float32 smoothed depth (NaN outside ``usable``); rx, ry: float32 ray x, y.
        nx, ny, nz: (H, W) float32 outputs, prefilled with NaN.
        labels: (H, W) int32 output.

    Returns:
        The number of regions.
    """
    H, W = zs.shape
    s = step
    dmax = np.float32(dist_max)
    one = np.float32(1.0)
    # A normal needs its whole window usable: row runs, then column runs of usable pixels.
    row_ok = np.zeros((H, W), np.bool_)
    for y in range(H):
        c = 0
        for x in range(W):
            c = c + 1 if usable[y, x] else 0
            if x >= 2 * s and c >= 2 * s + 1:
                row_ok[y, x - s] = True
    has_n = np.zeros((H, W), np.bool_)
    for x in range(s, W - s):
        c = 0
        for y in range(H):
            c = c + 1 if row_ok[y, x] else 0
            if y >= 2 * s and c >= 2 * s + 1:
                has_n[y - s, x] = True
    Xs = zs * rx
    Ys = zs * ry
    for y in range(s, H - s):
        for x in range(s, W - s):
            if not has_n[y, x]:
                continue
            dux, duy = Xs[y, x + s] - Xs[y, x - s], Ys[y, x + s] - Ys[y, x - s]
            duz = zs[y, x + s] - zs[y, x - s]
            dvx, dvy = Xs[y + s, x] - Xs[y - s, x], Ys[y + s, x] - Ys[y - s, x]
            dvz = zs[y + s, x] - zs[y - s, x]
            cx = dvy * duz - dvz * duy
            cy = dvz * dux - dvx * duz
            cz = dvx * duy - dvy * dux
            inv = one / np.sqrt(cx * cx + cy * cy + cz * cz)
            if cx * Xs[y, x] + cy * Ys[y, x] + cz * zs[y, x] > 0:
                inv = -inv
            nx[y, x], ny[y, x], nz[y, x] = cx * inv, cy * inv, cz * inv
            has_n[y, x] = math.isfinite(nx[y, x])
    # The edge test of two 4-neighbours a, b (float32 as the vectorised version, the normals'
    # dot product compared in float64): normals within the angle, each point within dist_max
    # of the other's tangent plane.
    parent = np.arange(H * W)
    for y in range(H):
        for x in range(W):
            if not has_n[y, x]:
                continue
            ax, ay, az = nx[y, x], ny[y, x], nz[y, x]
            for dy, dx in ((0, 1), (1, 0)):
                yb, xb = y + dy, x + dx
                if yb >= H or xb >= W or not has_n[yb, xb]:
                    continue
                bx, by, bz = nx[yb, xb], ny[yb, xb], nz[yb, xb]
                if not np.float64(ax * bx + ay * by + az * bz) >= cos_thr:
                    continue
                ddx, ddy, ddz = Xs[yb, xb] - Xs[y, x], Ys[yb, xb] - Ys[y, x], zs[yb, xb] - zs[y, x]
                if (
                    abs(ax * ddx + ay * ddy + az * ddz) <= dmax
                    and abs(bx * ddx + by * ddy + bz * ddz) <= dmax
                ):
                    _union(parent, y * W + x, yb * W + xb)
    size = np.zeros(H * W, np.int64)
    for y in range(H):
        for x in range(W):
            if has_n[y, x]:
                size[_find(parent, y * W + x)] += 1
    ident = np.zeros(H * W, np.int32)
    n = 0
    for y in range(H):
        for x in range(W):
            labels[y, x] = 0
            if not has_n[y, x]:
                continue
            r = _find(parent, y * W + x)
            if size[r] < seed_min:
                continue
            if ident[r] == 0:
                n += 1
                ident[r] = n
            labels[y, x] = ident[r]
    return n


@_jit
def label_moments(
    labels: np.ndarray, idx: np.ndarray, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, n: int
) -> np.ndarray:
    """Per label [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] over the flat pixels ``idx``
    (in their order, as ``np.bincount`` sums them)."""
    out = np.zeros((n, 10))
    for q in idx:
        lab = labels[q]
        x, y, z = X[q], Y[q], Z[q]
        out[lab, 0] += 1.0
        out[lab, 1] += x
        out[lab, 2] += y
        out[lab, 3] += z
        out[lab, 4] += x * x
        out[lab, 5] += x * y
        out[lab, 6] += x * z
        out[lab, 7] += y * y
        out[lab, 8] += y * z
        out[lab, 9] += z * z
    return out


@_jit
def _apply_takes(
    taken: np.ndarray,
    take_l: np.ndarray,
    n_taken: int,
    labels: np.ndarray,
    open_: np.ndarray,
    stamp: np.ndarray,
    round_: int,
    front: np.ndarray,
) -> int:
    """Label the pixels a round took (all together), then list the next front: their still
    unlabelled ``open_`` 8-neighbours, each once. Returns the front's length."""
    H, W = labels.shape
    for i in range(n_taken):
        labels[taken[i] // W, taken[i] % W] = take_l[i]
    n = 0
    for i in range(n_taken):
        q = taken[i]
        y, x = q // W, q % W
        for yy in range(max(y - 1, 0), min(y + 2, H)):
            for xx in range(max(x - 1, 0), min(x + 2, W)):
                r = yy * W + xx
                if labels[yy, xx] == 0 and open_[yy, xx] and stamp[r] != round_:
                    stamp[r] = round_
                    front[n] = r
                    n += 1
    return n


@_jit
def _first_front(labels: np.ndarray, open_: np.ndarray, front: np.ndarray) -> int:
    """The unlabelled ``open_`` pixels with a labelled 8-neighbour."""
    H, W = labels.shape
    n = 0
    for y in range(H):
        for x in range(W):
            if labels[y, x] != 0 or not open_[y, x]:
                continue
            found = False
            for yy in range(max(y - 1, 0), min(y + 2, H)):
                for xx in range(max(x - 1, 0), min(x + 2, W)):
                    if labels[yy, xx] != 0:
                        found = True
            if found:
                front[n] = y * W + x
                n += 1
    return n


@_jit
def fill_borders(
    labels: np.ndarray,
    usable: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    Z: np.ndarray,
    n0: np.ndarray,
    n1: np.ndarray,
    n2: np.ndarray,
    off: np.ndarray,
    fill_dist: float,
    iterations: int,
) -> None:
    """Border filling in place (see ``segmentation._fill``): each round, every unlabelled usable
    pixel with a labelled 8-neighbour tries the largest and the smallest neighbouring label (of
    the labels at the round's start) and takes the one whose plane is nearer, if within
    ``fill_dist``.

    Only the front is examined: after the first round, the pixels next to those just filled (a
    pixel whose neighbourhood did not change would fail again).
    """
    H, W = labels.shape
    front = np.empty(H * W, np.int64)
    taken = np.empty(H * W, np.int64)
    take_l = np.empty(H * W, np.int64)
    stamp = np.zeros(H * W, np.int32)
    n_front = _first_front(labels, usable, front)
    for it in range(iterations):
        n_take = 0
        for i in range(n_front):
            q = front[i]
            y, x = q // W, q % W
            hi = 0
            lo = 1 << 40
            for yy in range(max(y - 1, 0), min(y + 2, H)):
                for xx in range(max(x - 1, 0), min(x + 2, W)):
                    v = labels[yy, xx]
                    if v > 0:
                        hi = max(hi, v)
                        lo = min(lo, v)
            if hi == 0:
                continue
            px, py, pz = X[y, x], Y[y, x], Z[y, x]
            d_hi = abs(n0[hi] * px + n1[hi] * py + n2[hi] * pz + off[hi])
            d_lo = abs(n0[lo] * px + n1[lo] * py + n2[lo] * pz + off[lo])
            best, lab = (d_lo, lo) if d_lo < d_hi else (d_hi, hi)
            if best <= fill_dist:
                taken[n_take] = q
                take_l[n_take] = lab
                n_take += 1
        if n_take == 0:
            break
        n_front = _apply_takes(taken, take_l, n_take, labels, usable, stamp, it + 1, front)


@_jit
def spread_labels(labels: np.ndarray, through: np.ndarray, steps: int) -> np.ndarray:
    """Grow every label ``steps`` times into unlabelled 8-neighbours inside ``through`` (see
    ``segmentation.spread_labels``): each round a free pixel takes the largest label of its
    3×3 neighbourhood at the round's start. Only the front is examined."""
    H, W = labels.shape
    s = labels.copy()
    front = np.empty(H * W, np.int64)
    taken = np.empty(H * W, np.int64)
    take_l = np.empty(H * W, labels.dtype)
    stamp = np.zeros(H * W, np.int32)
    n_front = _first_front(s, through, front)
    for it in range(steps):
        n_take = 0
        for i in range(n_front):
            q = front[i]
            y, x = q // W, q % W
            hi = 0
            for yy in range(max(y - 1, 0), min(y + 2, H)):
                for xx in range(max(x - 1, 0), min(x + 2, W)):
                    hi = max(hi, s[yy, xx])
            if hi > 0:
                taken[n_take] = q
                take_l[n_take] = hi
                n_take += 1
        if n_take == 0:
            break
        n_front = _apply_takes(taken, take_l, n_take, s, through, stamp, it + 1, front)
    return s


@_jit
def meeting_pixels(spread: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Touching 8-neighbour pixel pairs of two labels (see ``segmentation.meeting_pixels``):
    ``(code, idx_p, idx_q)`` with ``code = lo·L + hi``, ``L`` the largest label + 1, in the
    raster order of the first pixel and the forward neighbours (0, 1), (1, 0), (1, 1), (1, -1).
    """
    H, W = spread.shape
    L = np.int64(spread.max()) + 1
    code = np.empty(4 * H * W, np.int64)
    ip = np.empty(4 * H * W, np.int64)
    iq = np.empty(4 * H * W, np.int64)
    n = 0
    if L <= 2:
        return code[:0], ip[:0], iq[:0]
    for y in range(H):
        for x in range(W):
            va = np.int64(spread[y, x])
            if va == 0:
                continue
            for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
                yy, xx = y + dy, x + dx
                if yy >= H or xx < 0 or xx >= W:
                    continue
                vb = np.int64(spread[yy, xx])
                if vb == 0 or vb == va:
                    continue
                a, b = y * W + x, yy * W + xx
                if va < vb:
                    code[n], ip[n], iq[n] = va * L + vb, a, b
                else:
                    code[n], ip[n], iq[n] = vb * L + va, b, a
                n += 1
    return code[:n].copy(), ip[:n].copy(), iq[:n].copy()


# -- jump-edge regions --------------------------------------------------------------------------


@_jit
def classify_jump_pixels(
    labels: np.ndarray, walk: np.ndarray, ys: np.ndarray, xs: np.ndarray, window: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What each jump-edge pixel lies between (see ``regions.classify_pixels``).

    From each pixel, eight searches (the lines (0, 1), (1, 0), (1, 1), (1, −1), both ways) walk
    over ``walk`` pixels for up to ``window`` steps and stop at the first other pixel inside the
    image, taking its label (0: unlabelled); a search that leaves the image or walks the whole
    window finds nothing. The first line whose two ends hold two different leaves makes an
    occlusion (1) between them; else a line with the same leaf at both ends and no line with a
    leaf at one end only makes an ambiguity (2); else a line with a leaf at one end only makes
    an outline pixel (3) of the first such line's leaf; else none (0).

    Returns:
        (kind int8, a int32, b int32) per pixel, leaf ids ``a < b`` for occlusions.
    """
    H, W = labels.shape
    n = len(ys)
    kind = np.zeros(n, np.int8)
    pa = np.zeros(n, np.int32)
    pb = np.zeros(n, np.int32)
    lines = ((0, 1), (1, 0), (1, 1), (1, -1))
    h = np.empty(2, np.int64)
    for i in range(n):
        two_a = two_b = same_leaf = edge_leaf = -1
        for dy, dx in lines:
            for side in range(2):
                sg = 1 if side == 0 else -1
                h[side] = -1
                for k in range(1, window + 1):
                    y, x = ys[i] + sg * k * dy, xs[i] + sg * k * dx
                    if y < 0 or y >= H or x < 0 or x >= W:
                        break
                    if not walk[y, x]:
                        h[side] = labels[y, x]
                        break
            h1, h2 = h[0], h[1]
            if two_a < 0 and h1 > 0 and h2 > 0 and h1 != h2:
                two_a, two_b = min(h1, h2), max(h1, h2)
            if same_leaf < 0 and h1 > 0 and h1 == h2:
                same_leaf = h1
            if edge_leaf < 0 and ((h1 > 0 and h2 == 0) or (h1 == 0 and h2 > 0)):
                edge_leaf = max(h1, h2)
        if two_a >= 0:
            kind[i], pa[i], pb[i] = 1, two_a, two_b
        elif edge_leaf >= 0:
            kind[i], pa[i], pb[i] = 3, edge_leaf, edge_leaf
        elif same_leaf >= 0:
            kind[i], pa[i], pb[i] = 2, same_leaf, same_leaf
    return kind, pa, pb


_WARM = [False]


def warm() -> None:
    """Compile (or load from the disk cache) every kernel, once per process.

    A small synthetic frame (a square leaf in front of a wall, a curtain of mixed pixels between
    them) is planned end to end, so that every kernel is compiled for exactly the argument types
    the planner passes it; a later plan compiles nothing (tests/planner/test_planner_kernels.py).
    """
    if _WARM[0]:
        return
    _WARM[0] = True  # before planning: the planner's constructor calls warm() too
    try:
        _plan_synthetic_frame()
    except BaseException:
        _WARM[0] = False
        raise


def _plan_synthetic_frame() -> None:
    from plantnbv.planner.core import Planner

    n, f = 96, 120.0
    K = np.array([[f, 0.0, n / 2], [0.0, f, n / 2], [0.0, 0.0, 1.0]])
    depth = np.full((n, n), 0.45)
    depth[24:60, 20:56] = 0.30  # the leaf
    flags = np.ones((n, n), np.uint8)  # VALID
    ring = np.zeros((n, n), bool)
    ring[22:62, 18:58] = True
    ring[26:58, 22:54] = False
    depth[ring] = 0.37  # mixed pixels between the leaf and the wall
    flags[ring] |= 2  # JUMP_EDGE
    T = np.eye(4)
    res = Planner().plan(depth, flags, K, T, distortion=None)
    # The ring of an ambiguity region (the frame has none), with a plan's labels and points.
    px = np.zeros(1, np.int64)
    ring_points(res.labels, np.ascontiguousarray(res.points_m, dtype=np.float64), px, px, 1, 1)
