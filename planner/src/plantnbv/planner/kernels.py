"""Compiled inner loops of the planner (numba; docs/planner.md, "Speed").

The planner's per-ray and per-voxel work is a loop with an early exit or a handful of scalar
operations per element, which NumPy can only express as whole-array passes (every step of every
ray, temporaries per operation). These kernels run the same arithmetic, element by element, in
machine code: the float32/float64 types of each quantity are those of the vectorised versions
they replace, so the results agree with them to the rounding of a fused multiply-add. Two
kernels use closed forms instead of LAPACK (``plane_fits``, ``curtain_fit``: 3×3 problems, where
the call overhead dominated) and agree with it to the last digits (docs/design.md).

Compiled on first use and cached on disk next to this file (``cache=True``); ``warm()`` compiles
every kernel ahead of a timed run. ``nogil``: a planner thread does not hold up the node's
transport threads while it plans.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# An index that is not a range variable (``r0 + y``, ``x - s``) is wrapped around when negative
# (``i + n``): a select per access that keeps LLVM from vectorizing the loop. The hot loops cast
# such indices, non-negative by construction, to unsigned (``_U(r0 + y)``), which skips it.
_U = np.uint64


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
    normals: np.ndarray,
    cos_min: float,
) -> np.ndarray:
    """What each camera pose would see first along its rays (see ``ViewScorer.predict_many``).

    Each ray is marched to its first blocking voxel; an unknown voxel that no view has looked
    into is new area ``z² · cell_sr · cell_scale / max(|cos θ|, cos_min)``, θ the angle between
    the ray and the voxel's surface normal (``normals``; a zero normal counts as facing the
    ray): target area when the pose's target mask holds it, frontier area when the frontier does.

    Args:
        poses: (P, 4, 4) camera poses; rays: (R, 3) their view rays (z = 1, camera frame).
        blocking, state, looked, frontier: per voxel (bool, uint8 state, bool, bool).
        masks: (M, n_voxels) bool target masks; mask_of: (P,) the mask of each pose.
        normals: (n_voxels, 3) float32 unit normals (zero: none), or (0, 3) for no weighting.
        cos_min: the incidence's cosine is clamped to at least this (1: footprint area only).

    Returns:
        (P, 4): target area [m²], frontier area [m²], distinct target voxels, rays that met an
        occupied voxel.
    """
    z_min = max(min_range, 1e-3)
    use_n = normals.shape[0] == state.shape[0] and cos_min < 1.0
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
            if use_n:
                ax, ay, az = normals[pos, 0], normals[pos, 1], normals[pos, 2]
                if ax != 0.0 or ay != 0.0 or az != 0.0:
                    cos = abs(ax * dx + ay * dy + az * dz) / math.sqrt(dx * dx + dy * dy + dz * dz)
                    area /= max(cos, cos_min)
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
def _add_moment(out: np.ndarray, row, x: float, y: float, z: float) -> None:
    """Add one point to moment row ``row``: [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz]."""
    out[row, 0] += 1.0
    out[row, 1] += x
    out[row, 2] += y
    out[row, 3] += z
    out[row, 4] += x * x
    out[row, 5] += x * y
    out[row, 6] += x * z
    out[row, 7] += y * y
    out[row, 8] += y * z
    out[row, 9] += z * z


@_jit
def frontier_normals(
    state: np.ndarray, shape: np.ndarray, frontier: np.ndarray, radius: int
) -> np.ndarray:
    """Unit normal of the observed surface nearest to each frontier voxel (see ``ViewScorer``).

    The normal of an occupied voxel is that of the total-least-squares plane of the occupied
    voxel centres within 2.5 voxel sides of it (:func:`plane_fits`; at least 4 of them, none for
    a line); a frontier voxel takes the normal of the nearest occupied voxel with one within
    ``radius`` voxels (L∞, where the frontier's occupied voxel lies), ties to the first in raster
    order.

    Args:
        state: (n_voxels,) uint8 FREE 0 / OCCUPIED 1 / UNKNOWN 2; shape: (3,) grid shape.
        frontier: (n_voxels,) bool, the voxels that get a normal.
        radius: the frontier's half side [voxels] (``frontier_masks``).

    Returns:
        (n_voxels, 3) float32: the normal (sign arbitrary); zero where none.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    n = state.shape[0]
    need = _dilate_cube(frontier.astype(np.uint8), shape, radius)
    ids = np.flatnonzero((state == 1) & (need != 0))
    # Moment rows [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] of the neighbours' offsets.
    mom = np.zeros((ids.shape[0], 10))
    for r in range(ids.shape[0]):
        v = ids[r]
        i0, j0, k0 = v // (ny * nz), (v // nz) % ny, v % nz
        for di in range(-2, 3):
            for dj in range(-2, 3):
                for dk in range(-2, 3):
                    if di * di + dj * dj + dk * dk > 6:  # 2.5² voxels
                        continue
                    i, j, k = i0 + di, j0 + dj, k0 + dk
                    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
                        continue
                    if state[(i * ny + j) * nz + k] != 1:
                        continue
                    _add_moment(mom, r, float(di), float(dj), float(dk))
    normal, _d, _c, _rms, ok = plane_fits(mom)
    # Each occupied voxel with a normal hands it to the frontier voxels of its cube for which it
    # is nearer than any before it (raster order): the nearest one's normal, first on ties.
    out = np.zeros((n, 3), np.float32)
    best_d = np.full(n, 1 << 30, np.int64)
    rr = radius
    for r in range(ids.shape[0]):
        if not ok[r] or mom[r, 0] < 4.0:
            continue
        v = ids[r]
        i0, j0, k0 = v // (ny * nz), (v // nz) % ny, v % nz
        for i in range(max(i0 - rr, 0), min(i0 + rr + 1, nx)):
            for j in range(max(j0 - rr, 0), min(j0 + rr + 1, ny)):
                for k in range(max(k0 - rr, 0), min(k0 + rr + 1, nz)):
                    u = (i * ny + j) * nz + k
                    if not frontier[u]:
                        continue
                    d = (i - i0) * (i - i0) + (j - j0) * (j - j0) + (k - k0) * (k - k0)
                    if d < best_d[u]:
                        best_d[u] = d
                        out[u, 0], out[u, 1], out[u, 2] = normal[r, 0], normal[r, 1], normal[r, 2]
    return out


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


# -- jump-edge regions: region geometry (finite points, medians, the ring beside a region) --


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
    while parent[_U(root)] != root:
        root = parent[_U(root)]
    while parent[_U(a)] != root:
        nxt = parent[_U(a)]
        parent[_U(a)] = root
        a = nxt
    return root


@_jit
def _union(parent: np.ndarray, a: int, b: int) -> None:
    ra, rb = _find(parent, a), _find(parent, b)
    if ra != rb:
        if ra < rb:
            parent[_U(rb)] = ra
        else:
            parent[_U(ra)] = rb


@_jit
def _oriented_normal(
    dux: float,
    duy: float,
    duz: float,
    dvx: float,
    dvy: float,
    dvz: float,
    px: float,
    py: float,
    pz: float,
) -> tuple[float, float, float]:
    """Unit normal ``dv × du`` turned towards the camera (``n·p < 0`` at the point ``p``); NaN
    when the two differences are parallel or zero."""
    cx = dvy * duz - dvz * duy
    cy = dvz * dux - dvx * duz
    cz = dvx * duy - dvy * dux
    inv = np.float32(1.0) / np.sqrt(cx * cx + cy * cy + cz * cz)
    inv = -inv if cx * px + cy * py + cz * pz > 0 else inv
    return cx * inv, cy * inv, cz * inv


@_jit
def _window_normals(
    zs: np.ndarray,
    Xs: np.ndarray,
    Ys: np.ndarray,
    usable: np.ndarray,
    s: int,
    nx: np.ndarray,
    ny: np.ndarray,
    nz: np.ndarray,
) -> np.ndarray:
    """Normals of half-width ``s`` at the pixels whose whole ``(2s + 1)²`` window is usable
    (the others keep their NaN); returns which pixels got one (see :func:`grow_regions`)."""
    H, W = zs.shape
    # A normal needs its whole window usable: row runs, then column runs of usable pixels.
    row_ok = np.zeros((H, W), np.bool_)
    for y in range(H):
        c = 0
        for x in range(W):
            c = c + 1 if usable[y, x] else 0
            if x >= 2 * s and c >= 2 * s + 1:
                row_ok[y, _U(x - s)] = True
    has_n = np.zeros((H, W), np.bool_)
    for x in range(s, W - s):
        c = 0
        for y in range(H):
            c = c + 1 if row_ok[y, x] else 0
            if y >= 2 * s and c >= 2 * s + 1:
                has_n[_U(y - s), x] = True
    nan = np.float32(np.nan)
    # Branch-free (selects), so that the loop vectorizes; pixels without a window stay NaN.
    for y in range(s, H - s):
        yp, ym = _U(y + s), _U(y - s)
        for x in range(s, W - s):
            xp, xm = _U(x + s), _U(x - s)
            vx, vy, vz = _oriented_normal(
                Xs[y, xp] - Xs[y, xm], Ys[y, xp] - Ys[y, xm], zs[y, xp] - zs[y, xm],
                Xs[yp, x] - Xs[ym, x], Ys[yp, x] - Ys[ym, x], zs[yp, x] - zs[ym, x],
                Xs[y, x], Ys[y, x], zs[y, x],
            )  # fmt: skip
            h = has_n[y, x]
            nx[y, x] = vx if h else nan
            ny[y, x] = vy if h else nan
            nz[y, x] = vz if h else nan
            has_n[y, x] = h & math.isfinite(vx)
    return has_n


@_jit
def _cross_normals(
    zs: np.ndarray,
    Xs: np.ndarray,
    Ys: np.ndarray,
    usable: np.ndarray,
    s: int,
    nx: np.ndarray,
    ny: np.ndarray,
    nz: np.ndarray,
    has_n: np.ndarray,
) -> None:
    """Normals at every usable pixel that has none yet from the widest differences that stay on
    contiguous usable pixels through it, along its row and its column separately.

    Along each axis the half-width is the largest ``k <= s`` with the ``2k + 1`` pixels centred
    on the pixel all usable (a central difference); with none (``k = 0``) a one-sided difference
    to a usable neighbour; no usable neighbour on the axis, no normal. The runs never cross an
    excluded pixel, so a difference never reaches across a jump-edge curtain.
    """
    H, W = zs.shape
    left = np.zeros((H, W), np.int32)
    right = np.zeros((H, W), np.int32)
    up = np.zeros((H, W), np.int32)
    down = np.zeros((H, W), np.int32)
    for y in range(H):
        c = 0
        for x in range(W):
            c = c + 1 if usable[y, x] else 0
            left[y, x] = c
        c = 0
        for x in range(W - 1, -1, -1):
            c = c + 1 if usable[y, x] else 0
            right[y, x] = c
    for x in range(W):
        c = 0
        for y in range(H):
            c = c + 1 if usable[y, x] else 0
            up[y, x] = c
        c = 0
        for y in range(H - 1, -1, -1):
            c = c + 1 if usable[y, x] else 0
            down[y, x] = c
    for y in range(H):
        for x in range(W):
            if has_n[y, x] or not usable[y, x]:
                continue
            k = min(left[y, x] - 1, right[y, x] - 1, s)
            if k >= 1:
                xa, xb = x - k, x + k
            elif right[y, x] >= 2:
                xa, xb = x, x + 1
            elif left[y, x] >= 2:
                xa, xb = x - 1, x
            else:
                continue
            k = min(up[y, x] - 1, down[y, x] - 1, s)
            if k >= 1:
                ya, yb = y - k, y + k
            elif down[y, x] >= 2:
                ya, yb = y, y + 1
            elif up[y, x] >= 2:
                ya, yb = y - 1, y
            else:
                continue
            vx, vy, vz = _oriented_normal(
                Xs[y, xb] - Xs[y, xa], Ys[y, xb] - Ys[y, xa], zs[y, xb] - zs[y, xa],
                Xs[yb, x] - Xs[ya, x], Ys[yb, x] - Ys[ya, x], zs[yb, x] - zs[ya, x],
                Xs[y, x], Ys[y, x], zs[y, x],
            )  # fmt: skip
            if math.isfinite(vx):
                nx[y, x], ny[y, x], nz[y, x] = vx, vy, vz
                has_n[y, x] = True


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
    cross: bool = False,
) -> int:
    """Normals from the grid and region growing on them (see ``segmentation._segment_crop``).

    Normals: the cross product of the central differences (half-width ``step``) of the
    smoothed points, oriented towards the camera; a pixel has one when its whole
    ``(2·step + 1)²`` window is usable (NaN elsewhere). With ``cross``, the other usable
    pixels get one from :func:`_cross_normals` (differences along their row and column runs). Regions: connected components of the 4-neighbour graph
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
    dmax = np.float32(dist_max)
    Xs = zs * rx
    Ys = zs * ry
    has_n = _window_normals(zs, Xs, Ys, usable, step, nx, ny, nz)
    if cross:  # and every other usable pixel with a usable neighbour on both axes
        _cross_normals(zs, Xs, Ys, usable, step, nx, ny, nz, has_n)
    # The edge test of two 4-neighbours a, b (float32 as the vectorised version, the normals'
    # dot product compared in float64): normals within the angle, each point within dist_max
    # of the other's tangent plane (NaN normals fail it). Edges to the right, then down.
    right = np.zeros((H, W), np.bool_)
    down = np.zeros((H, W), np.bool_)
    for k in range(2):
        edge = right if k == 0 else down
        for y in range(H - k):
            yb = _U(y + k)
            for x in range(W - 1 + k):
                xb = _U(x + 1 - k)
                ax, ay, az = nx[y, x], ny[y, x], nz[y, x]
                bx, by, bz = nx[yb, xb], ny[yb, xb], nz[yb, xb]
                ddx, ddy = Xs[yb, xb] - Xs[y, x], Ys[yb, xb] - Ys[y, x]
                ddz = zs[yb, xb] - zs[y, x]
                edge[y, x] = (
                    (np.float64(ax * bx + ay * by + az * bz) >= cos_thr)
                    & (abs(ax * ddx + ay * ddy + az * ddz) <= dmax)
                    & (abs(bx * ddx + by * ddy + bz * ddz) <= dmax)
                )
    # Components: runs of right edges along the rows (numbered 1.. in raster order), joined
    # by the down edges (union-find on the runs).
    run = np.zeros((H, W), np.int32)
    run_len = np.zeros(H * W + 1, np.int64)
    n_run = 0
    for y in range(H):
        for x in range(W):
            if not has_n[y, x]:
                continue
            if x == 0 or not right[y, _U(x - 1)]:
                n_run += 1
            run[y, x] = n_run
            run_len[n_run] += 1
    parent = np.arange(n_run + 1)
    for y in range(H - 1):
        last_a, last_b = 0, 0
        for x in range(W):
            if down[y, x]:
                a, b = run[y, x], run[_U(y + 1), x]
                if a != last_a or b != last_b:
                    _union(parent, a, b)
                    last_a, last_b = a, b
    size = np.zeros(n_run + 1, np.int64)
    for r in range(1, n_run + 1):
        size[_U(_find(parent, r))] += run_len[r]
    # Regions numbered in the raster order of their first pixel, the start of their first run.
    ident = np.zeros(n_run + 1, np.int32)
    lut = np.zeros(n_run + 1, np.int32)
    n = 0
    for r in range(1, n_run + 1):
        root = _U(_find(parent, r))
        if size[root] < seed_min:
            continue
        if ident[root] == 0:
            n += 1
            ident[root] = n
        lut[r] = ident[root]
    for y in range(H):
        for x in range(W):
            labels[y, x] = lut[_U(run[y, x])]
    return n


@_jit
def frame_masks(
    depth: np.ndarray,
    flags: np.ndarray,
    rays: np.ndarray,
    exclude: int,
    valid: int,
    out_of_box: int,
    jump: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[int, int, int, int], np.ndarray]:
    """The segmentation's pixel classes and points of one frame (see
    ``segmentation.segment_leaves``), in one pass.

    Args:
        depth: (H, W) float64 z-depth [m]; flags: (H, W) uint8 PixelFlag bits; rays: (H, W, 3)
            float64 z = 1 rays; ``exclude`` the bits that keep a pixel out of leaves;
            ``valid``, ``out_of_box``, ``jump`` the bits.

    Returns:
        ``(usable, passable, jump_edge, n_usable, box)``: (H, W) bool masks of the measured
        pixels (finite positive depth, VALID) that carry none of ``exclude``, that are not out
        of the box, and that are jump edges; the number of usable pixels; and the bounding box
        ``(row_min, row_max, col_min, col_max)`` (inclusive) of the usable pixels (all -1 when
        there are none); and the (H, W, 3) points ``depth · ray`` (NaN depth gives NaN
        points, as ``depth[..., None] * rays``).
    """
    H, W = depth.shape
    usable = np.zeros((H, W), np.bool_)
    passable = np.zeros((H, W), np.bool_)
    jump_edge = np.zeros((H, W), np.bool_)
    points = np.empty((H, W, 3))
    n = 0
    r_lo, r_hi, c_lo, c_hi = -1, -1, W, -1
    for y in range(H):
        n_row = n
        for x in range(W):
            z = depth[y, x]
            points[y, x, 0] = z * rays[y, x, 0]
            points[y, x, 1] = z * rays[y, x, 1]
            points[y, x, 2] = z * rays[y, x, 2]
        # Branch-free: the flags of real frames change every few pixels.
        for x in range(W):
            z = depth[y, x]
            f = flags[y, x]
            meas = math.isfinite(z) & (z > 0) & ((f & valid) != 0)
            u = meas & ((f & exclude) == 0)
            usable[y, x] = u
            passable[y, x] = meas & ((f & out_of_box) == 0)
            jump_edge[y, x] = meas & ((f & jump) != 0)
            n += u
            c_lo = min(c_lo, x) if u else c_lo
            c_hi = max(c_hi, x) if u else c_hi
        if n > n_row:
            r_lo = y if r_lo < 0 else r_lo
            r_hi = y
    if n == 0:
        c_lo = -1
    return usable, passable, jump_edge, n, (r_lo, r_hi, c_lo, c_hi), points


@_jit
def leaf_areas(
    labels: np.ndarray,
    Z: np.ndarray,
    rays: np.ndarray,
    jac: np.ndarray,
    r0: int,
    c0: int,
    n0: np.ndarray,
    n1: np.ndarray,
    n2: np.ndarray,
    cos_min: float,
    n_labels: int,
) -> np.ndarray:
    """Surface area per label: Σ over its pixels of the pixel's footprint on the label's plane.

    A pixel of depth z and ray r (z = 1, image Jacobian ``jac``) covers ``z² jac / |n·r|`` on a
    plane of normal n, the incidence clipped at ``acos(cos_min)`` (``|n·r| ≥ ‖r‖ cos_min``).
    Summed in raster order (as ``np.bincount``).

    Args:
        labels: (h, w) int32 labels of a crop (0: none); Z: (h, w) float64 crop depth.
        rays: (H, W, 3) float64 frame rays; jac: (H, W) float64 frame Jacobian; r0, c0: the
            crop's first row and column in the frame.
        n0, n1, n2: per-label normal components; ``n_labels`` the output length.
    """
    area = np.zeros(n_labels)
    h, w = labels.shape
    for y in range(h):
        yy = _U(r0 + y)
        for x in range(w):
            li = labels[y, x]
            if li <= 0:
                continue
            xx, ui = _U(c0 + x), _U(li)
            a, b = rays[yy, xx, 0], rays[yy, xx, 1]
            ndotr = abs(n0[ui] * a + n1[ui] * b + n2[ui])
            floor = math.sqrt(a * a + b * b + 1.0) * cos_min
            if floor > ndotr:
                ndotr = floor
            z = Z[y, x]
            area[ui] += z * z * jac[yy, xx] / ndotr
    return area


@_jit
def plane_fits(
    m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares planes of moment rows in closed form (``segmentation._plane_of``).

    The smallest eigenvalue of each covariance by the trigonometric solution of the
    characteristic cubic (Smith, "Eigenvalues of a symmetric 3 × 3 matrix", CACM 4(4), 1961),
    its vector as the largest cross product of two rows of ``A − λI``.

    Args:
        m: (R, 10) float64 moment rows ``[count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz]``.

    Returns:
        ``(n, d, c, rms, ok)``: (R, 3) unit normals with ``n · c <= 0``, offsets, (R, 3)
        centroids, RMS residuals, and whether the closed form held: False where the covariance
        is (nearly) a multiple of the identity or the smallest eigenvalue (nearly) double, where
        the vector is ill-determined (the caller decomposes those rows with LAPACK).
    """
    R = m.shape[0]
    n = np.zeros((R, 3))
    d = np.zeros(R)
    c = np.empty((R, 3))
    rms = np.zeros(R)
    ok = np.zeros(R, np.bool_)
    for i in range(R):
        cnt = max(m[i, 0], 1.0)
        cx, cy, cz = m[i, 1] / cnt, m[i, 2] / cnt, m[i, 3] / cnt
        c[i, 0], c[i, 1], c[i, 2] = cx, cy, cz
        a00, a01, a02 = m[i, 4] / cnt - cx * cx, m[i, 5] / cnt - cx * cy, m[i, 6] / cnt - cx * cz
        a11, a12, a22 = m[i, 7] / cnt - cy * cy, m[i, 8] / cnt - cy * cz, m[i, 9] / cnt - cz * cz
        q = (a00 + a11 + a22) / 3.0
        b00, b11, b22 = a00 - q, a11 - q, a22 - q
        p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)
        if not p2 > 0.0:
            if q == 0.0:  # a zero covariance (no points, or all equal): LAPACK's answer, I
                n[i, 0] = 1.0
                d[i] = -cx
                ok[i] = math.isfinite(cx) and cx <= 0.0
            continue
        p = math.sqrt(p2 / 6.0)
        det = (
            b00 * (b11 * b22 - a12 * a12)
            - a01 * (a01 * b22 - a12 * a02)
            + a02 * (a01 * a12 - b11 * a02)
        )
        r = min(max(det / (2.0 * p * p * p), -1.0), 1.0)
        lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)
        r00, r11, r22 = a00 - lam, a11 - lam, a22 - lam
        best0, best1, best2, best_n2 = 0.0, 0.0, 0.0, 0.0
        for k in range(3):
            if k == 0:  # rows 0 × 1
                u0, u1, u2, v0, v1, v2 = r00, a01, a02, a01, r11, a12
            elif k == 1:  # rows 0 × 2
                u0, u1, u2, v0, v1, v2 = r00, a01, a02, a02, a12, r22
            else:  # rows 1 × 2
                u0, u1, u2, v0, v1, v2 = a01, r11, a12, a02, a12, r22
            x0, x1, x2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
            n2 = x0 * x0 + x1 * x1 + x2 * x2
            if n2 > best_n2:
                best0, best1, best2, best_n2 = x0, x1, x2, n2
        # |r_i × r_j| is about the product of the two other eigenvalues' distances to λ.
        if best_n2 <= 1e-16 * p2 * p2:
            continue
        inv = 1.0 / math.sqrt(best_n2)
        v0, v1, v2 = best0 * inv, best1 * inv, best2 * inv
        if v0 * cx + v1 * cy + v2 * cz > 0:
            v0, v1, v2 = -v0, -v1, -v2
        n[i, 0], n[i, 1], n[i, 2] = v0, v1, v2
        d[i] = -(v0 * cx + v1 * cy + v2 * cz)
        rms[i] = math.sqrt(max(lam, 0.0))
        ok[i] = True
    return n, d, c, rms, ok


@_jit
def plane_covariances(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and covariance matrices of moment rows (see ``segmentation.planes_from_moments``).

    Args:
        m: (R, 10) float64 rows ``[count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz]``.

    Returns:
        ``(cov, c)``: (R, 3, 3) covariances and (R, 3) centroids (a count below 1 counts as 1).
    """
    R = m.shape[0]
    cov = np.empty((R, 3, 3))
    c = np.empty((R, 3))
    for i in range(R):
        cnt = max(m[i, 0], 1.0)
        c0, c1, c2 = m[i, 1] / cnt, m[i, 2] / cnt, m[i, 3] / cnt
        c[i, 0], c[i, 1], c[i, 2] = c0, c1, c2
        cov[i, 0, 0] = m[i, 4] / cnt - c0 * c0
        cov[i, 0, 1] = cov[i, 1, 0] = m[i, 5] / cnt - c0 * c1
        cov[i, 0, 2] = cov[i, 2, 0] = m[i, 6] / cnt - c0 * c2
        cov[i, 1, 1] = m[i, 7] / cnt - c1 * c1
        cov[i, 1, 2] = cov[i, 2, 1] = m[i, 8] / cnt - c1 * c2
        cov[i, 2, 2] = m[i, 9] / cnt - c2 * c2
    return cov, c


@_jit
def orient_planes(
    w: np.ndarray, v: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane normals (towards the origin), offsets and RMS from batched eigen-decompositions.

    Args:
        w, v: ``np.linalg.eigh`` of the covariances (ascending eigenvalues, vectors in columns).
        c: (R, 3) centroids.

    Returns:
        ``(n, d, rms)``: (R, 3) unit normals with ``n · c <= 0``, offsets ``-n · c``, and the
        square root of the smallest eigenvalue (clipped at 0).
    """
    R = w.shape[0]
    n = np.empty((R, 3))
    d = np.empty(R)
    rms = np.empty(R)
    for i in range(R):
        a0, a1, a2 = v[i, 0, 0], v[i, 1, 0], v[i, 2, 0]
        if a0 * c[i, 0] + a1 * c[i, 1] + a2 * c[i, 2] > 0:
            a0, a1, a2 = -a0, -a1, -a2
        n[i, 0], n[i, 1], n[i, 2] = a0, a1, a2
        d[i] = -(a0 * c[i, 0] + a1 * c[i, 1] + a2 * c[i, 2])
        rms[i] = math.sqrt(max(w[i, 0], 0.0))
    return n, d, rms


@_jit
def label_moments(
    labels: np.ndarray, idx: np.ndarray, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, n: int
) -> np.ndarray:
    """Per label [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] over the flat pixels ``idx``
    (in their order, as ``np.bincount`` sums them)."""
    out = np.zeros((n, 10))
    for i in range(idx.shape[0]):
        q = _U(idx[i])
        lab = _U(labels[q])
        x, y, z = X[q], Y[q], Z[q]
        _add_moment(out, lab, x, y, z)
    return out


@_jit
def crop_images(
    depth: np.ndarray,
    rays: np.ndarray,
    usable: np.ndarray,
    passable: np.ndarray,
    jump: np.ndarray,
    r0: int,
    r1: int,
    c0: int,
    c1: int,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
    np.ndarray,
]:  # fmt: skip
    """The contiguous crop images the segmentation reads (see ``segmentation.segment_leaves``).

    Args:
        depth: (H, W) float64 z-depth [m]; rays: (H, W, 3) float64 z = 1 rays; usable,
            passable, jump: (H, W) bool masks.
        r0, r1, c0, c1: the crop ``[r0:r1, c0:c1]``.

    Returns:
        ``(Z, X, Y, rx32, ry32, usable, passable, jump)`` of the crop: the depth, the points'
        x = z·rx and y = z·ry (float64), the rays' x and y in float32, and the three masks.
    """
    h, w = r1 - r0, c1 - c0
    Z = np.empty((h, w))
    X = np.empty((h, w))
    Y = np.empty((h, w))
    rx32 = np.empty((h, w), np.float32)
    ry32 = np.empty((h, w), np.float32)
    us = np.empty((h, w), np.bool_)
    ps = np.empty((h, w), np.bool_)
    jp = np.empty((h, w), np.bool_)
    for y in range(h):
        yy = _U(r0 + y)
        for x in range(w):
            xx = _U(c0 + x)
            z = depth[yy, xx]
            a, b = rays[yy, xx, 0], rays[yy, xx, 1]
            Z[y, x] = z
            X[y, x] = z * a
            Y[y, x] = z * b
            rx32[y, x] = np.float32(a)
            ry32[y, x] = np.float32(b)
        for x in range(w):
            us[y, x] = usable[yy, _U(c0 + x)]
        for x in range(w):
            ps[y, x] = passable[yy, _U(c0 + x)]
        for x in range(w):
            jp[y, x] = jump[yy, _U(c0 + x)]
    return Z, X, Y, rx32, ry32, us, ps, jp


@_jit
def masked_depth32(depth: np.ndarray, usable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The images the normalized-convolution smoothing filters (see ``segmentation.smooth_depth``).

    Args:
        depth: (H, W) float64 z-depth [m]; usable: (H, W) bool mask.

    Returns:
        ``(num, den)``: float32 depth on the usable pixels (0 elsewhere), as
        ``np.where(usable, depth, 0.0).astype(np.float32)``, and the float32 mask.
    """
    H, W = depth.shape
    num = np.empty((H, W), np.float32)
    den = np.empty((H, W), np.float32)
    zero, one = np.float32(0.0), np.float32(1.0)
    for y in range(H):
        for x in range(W):
            u = usable[y, x]
            num[y, x] = np.float32(depth[y, x]) if u else zero
            den[y, x] = one if u else zero
    return num, den


@_jit
def normalized_depth(num: np.ndarray, den: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """The smoothed depth ``num / den`` in float32, NaN outside ``usable`` or where ``den``
    is at most 1e-6 (see ``segmentation.smooth_depth``).

    Args:
        num, den: (H, W) float32 filtered numerator and denominator; usable: (H, W) bool mask.

    Returns:
        (H, W) float32 smoothed depth.
    """
    H, W = num.shape
    zs = np.empty((H, W), np.float32)
    tiny = np.float32(1e-6)
    nan = np.float32(np.nan)
    for y in range(H):
        for x in range(W):
            d = den[y, x]
            q = num[y, x] / d
            zs[y, x] = q if usable[y, x] and d > tiny else nan
    return zs


@_jit
def regions_and_moments(
    zs: np.ndarray,
    usable: np.ndarray,
    rx: np.ndarray,
    ry: np.ndarray,
    step: int,
    cos_thr: float,
    dist_max: float,
    seed_min: int,
    X: np.ndarray,
    Y: np.ndarray,
    Z: np.ndarray,
    cross: bool = False,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`grow_regions` on fresh outputs, and the regions' moments (:func:`label_moments`).

    Args:
        zs, usable, rx, ry, step, cos_thr, dist_max, seed_min: as for :func:`grow_regions`.
        X, Y, Z: (H, W) float64 raw point coordinates [m].

    Returns:
        ``(n_regions, nx, ny, nz, labels, moments)``: the float32 normal images (NaN where
        none), the int32 labels and the (n_regions + 1, 10) moments of the labelled pixels
        summed in raster order.
    """
    H, W = zs.shape
    nx = np.full((H, W), np.nan, np.float32)
    ny = np.full((H, W), np.nan, np.float32)
    nz = np.full((H, W), np.nan, np.float32)
    labels = np.empty((H, W), np.int32)
    n = grow_regions(
        zs, usable, rx, ry, step, cos_thr, dist_max, seed_min, nx, ny, nz, labels, cross
    )
    flat = labels.ravel()
    mom = label_moments(flat, np.flatnonzero(flat), X.ravel(), Y.ravel(), Z.ravel(), n + 1)
    return n, nx, ny, nz, labels, mom


@_jit
def apply_merge(
    labels: np.ndarray, rep: np.ndarray, mom: np.ndarray, min_pixels: int
) -> tuple[np.ndarray, np.ndarray]:
    """Relabel by a merge map and drop the small merged regions (see ``segmentation``).

    Args:
        labels: (H, W) int32 region labels; rep: (R,) int64 representative of every label;
        mom: (R, 10) moments of the labels; ``min_pixels``: smaller merged regions (other than
        label 0) are dropped.

    Returns:
        ``(labels, merged)``: the int32 labels ``rep[labels]`` with the dropped regions' pixels
        0, and the moments of the merged regions (summed in label order, as ``np.add.at``),
        zero for the dropped ones.
    """
    R = mom.shape[0]
    merged = np.zeros_like(mom)
    for i in range(rep.shape[0]):
        for j in range(mom.shape[1]):
            merged[_U(rep[i]), j] += mom[i, j]
    keep_lut = np.empty(R, np.int32)
    for i in range(R):
        small = i > 0 and merged[i, 0] < min_pixels
        if small:
            merged[i, :] = 0.0
        keep_lut[i] = 0 if small else i
    H, W = labels.shape
    out = np.empty((H, W), np.int32)
    for y in range(H):
        for x in range(W):
            out[y, x] = keep_lut[_U(rep[_U(labels[y, x])])]
    return out, merged


@_jit
def filled_moments(
    before: np.ndarray,
    after: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    Z: np.ndarray,
    merged: np.ndarray,
) -> np.ndarray:
    """The moments after border filling: ``merged`` plus those of the filled pixels.

    Args:
        before, after: (H, W) int32 labels before and after the filling.
        X, Y, Z: (H, W) float64 point coordinates [m]; merged: (R, 10) moments before filling.

    Returns:
        (R, 10) ``merged + label_moments(filled pixels)`` (the filled pixels' sums in raster
        order, then added).
    """
    b, a = before.ravel(), after.ravel()
    idx = np.empty(a.shape[0], np.int64)
    k = 0
    for q in range(a.shape[0]):
        if b[q] == 0 and a[q] > 0:
            idx[k] = q
            k += 1
    lm = label_moments(a, idx[:k], X.ravel(), Y.ravel(), Z.ravel(), merged.shape[0])
    return merged + lm


@_jit
def frame_outputs(
    labels: np.ndarray,
    keep: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    nz: np.ndarray,
    r0: int,
    c0: int,
    H: int,
    W: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The full-frame label and normal images from the crop's (see ``segmentation``).

    Args:
        labels: (h, w) int32 crop labels; keep: the labels kept, in their new order (label
            ``keep[i]`` becomes ``i + 1``, the others 0); nx, ny, nz: (h, w) float32 normals.
        r0, c0: the crop's first row and column; H, W: the frame's size.

    Returns:
        ``(labels, normals)``: (H, W) uint16 new labels (0 outside the crop) and (H, W, 3)
        float64 normals (NaN outside the crop).
    """
    h, w = labels.shape
    top = 0
    for y in range(h):
        for x in range(w):
            top = max(top, labels[y, x])
    lut = np.zeros(top + 1, np.uint16)
    for i in range(keep.shape[0]):
        lut[keep[i]] = i + 1
    out = np.zeros((H, W), np.uint16)
    nrm = np.full((H, W, 3), np.nan)
    for y in range(h):
        yy = _U(r0 + y)
        for x in range(w):
            xx = _U(c0 + x)
            out[yy, xx] = lut[_U(labels[y, x])]
            nrm[yy, xx, 0] = nx[y, x]
            nrm[yy, xx, 1] = ny[y, x]
            nrm[yy, xx, 2] = nz[y, x]
    return out, nrm


@_jit
def _max3x3(src: np.ndarray, tmp: np.ndarray, out: np.ndarray) -> None:
    """``out`` = the largest value of each pixel's 3×3 neighbourhood (clipped to the image).

    Separable (rows, then columns) and branch-free inside the image, so that it vectorizes.
    """
    H, W = src.shape
    for y in range(H):
        if W == 1:
            tmp[y, 0] = src[y, 0]
            continue
        tmp[y, 0] = max(src[y, 0], src[y, 1])
        for x in range(1, W - 1):
            tmp[y, x] = max(max(src[y, _U(x - 1)], src[y, x]), src[y, _U(x + 1)])
        tmp[y, W - 1] = max(src[y, W - 2], src[y, W - 1])
    if H == 1:
        out[0, :] = tmp[0, :]
        return
    for x in range(W):
        out[0, x] = max(tmp[0, x], tmp[1, x])
        out[H - 1, x] = max(tmp[H - 2, x], tmp[H - 1, x])
    for y in range(1, H - 1):
        ym, yp = _U(y - 1), _U(y + 1)
        for x in range(W):
            out[y, x] = max(max(tmp[ym, x], tmp[y, x]), tmp[yp, x])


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

    The neighbourhood's largest and smallest labels come from whole-image 3×3 filters, computed
    before the round writes any pixel (so the round's takes are simultaneous).
    """
    H, W = labels.shape
    tmp = np.empty((H, W), labels.dtype)
    hi_img = np.empty((H, W), labels.dtype)
    lo_img = np.empty((H, W), labels.dtype)
    flip = np.empty((H, W), labels.dtype)
    top = np.iinfo(labels.dtype).max
    for _ in range(iterations):
        _max3x3(labels, tmp, hi_img)
        # The smallest positive label as a maximum: of top − label over the labelled pixels.
        for y in range(H):
            for x in range(W):
                v = labels[y, x]
                flip[y, x] = top - v if v > 0 else 0
        _max3x3(flip, tmp, lo_img)
        n_take = 0
        for y in range(H):
            for x in range(W):
                hi = hi_img[y, x]
                if hi == 0 or labels[y, x] != 0 or not usable[y, x]:
                    continue
                lo = top - lo_img[y, x]
                px, py, pz = X[y, x], Y[y, x], Z[y, x]
                d_hi = abs(n0[hi] * px + n1[hi] * py + n2[hi] * pz + off[hi])
                d_lo = abs(n0[lo] * px + n1[lo] * py + n2[lo] * pz + off[lo])
                best, lab = (d_lo, lo) if d_lo < d_hi else (d_hi, hi)
                if best <= fill_dist:
                    labels[y, x] = lab
                    n_take += 1
        if n_take == 0:
            break


@_jit
def spread_labels(labels: np.ndarray, through: np.ndarray, steps: int) -> np.ndarray:
    """Grow every label ``steps`` times into unlabelled 8-neighbours inside ``through`` (see
    ``segmentation.spread_labels``): each round a free pixel takes the largest label of its
    3×3 neighbourhood at the round's start (a whole-image 3×3 maximum filter)."""
    H, W = labels.shape
    s = labels.copy()
    tmp = np.empty((H, W), labels.dtype)
    grown = np.empty((H, W), labels.dtype)
    for _ in range(steps):
        _max3x3(s, tmp, grown)
        n_take = 0
        for y in range(H):
            for x in range(W):
                if s[y, x] == 0 and through[y, x] and grown[y, x] > 0:
                    s[y, x] = grown[y, x]
                    n_take += 1
        if n_take == 0:
            break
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
                vb = np.int64(spread[_U(yy), _U(xx)])
                if vb == 0 or vb == va:
                    continue
                a, b = y * W + x, yy * W + xx
                un = _U(n)
                if va < vb:
                    code[un], ip[un], iq[un] = va * L + vb, a, b
                else:
                    code[un], ip[un], iq[un] = vb * L + va, b, a
                n += 1
    return code[:n].copy(), ip[:n].copy(), iq[:n].copy()


@_jit
def _stable_code_order(code: np.ndarray) -> np.ndarray:
    """``np.argsort(code, kind="stable")`` of non-negative codes: two stable counting sorts by
    the digits of the codes in a radix ``L`` with ``L² > max(code)``, the low digit first."""
    n = code.shape[0]
    order = np.arange(n)
    if n == 0:
        return order
    top = code.max()
    L = np.int64(math.sqrt(top)) + 2  # a radix with L² > top: both digits below L
    tmp = np.empty(n, np.int64)
    count = np.empty(L + 1, np.int64)
    for digit in range(2):
        count[:] = 0
        for i in range(n):
            c = code[_U(order[i])]
            count[_U((c % L if digit == 0 else c // L) + 1)] += 1
        for j in range(1, count.shape[0]):
            count[j] += count[j - 1]
        for i in range(n):
            c = code[_U(order[i])]
            d = _U(c % L if digit == 0 else c // L)
            tmp[_U(count[d])] = order[i]
            count[d] += 1
        order, tmp = tmp, order
    return order


@_jit
def pair_table(
    code: np.ndarray, idx_p: np.ndarray, idx_q: np.ndarray, jump: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The meeting pixel pairs sorted by pair code, and per distinct pair its extent.

    Args:
        code, idx_p, idx_q: as :func:`meeting_pixels` returns them.
        jump: flat bool jump-edge mask of the image.

    Returns:
        ``(code, idx_p, idx_q, pairs, starts, n_jump)``: the meeting pixel pairs in a stable
        order of their code; the distinct codes (ascending), the index of each one's first
        entry, and how many of its pixel pairs touch a jump-edge pixel.
    """
    order = _stable_code_order(code)
    n = code.shape[0]
    c_s = np.empty(n, np.int64)
    p_s = np.empty(n, np.int64)
    q_s = np.empty(n, np.int64)
    for i in range(n):
        o = _U(order[i])
        c_s[i] = code[o]
        p_s[i] = idx_p[o]
        q_s[i] = idx_q[o]
    n_u = 0
    for i in range(n):
        if i == 0 or c_s[i] != c_s[i - 1]:
            n_u += 1
    pairs = np.empty(n_u, np.int64)
    starts = np.empty(n_u, np.int64)
    n_jump = np.zeros(n_u, np.int64)
    k = -1
    for i in range(n):
        if i == 0 or c_s[i] != c_s[i - 1]:
            k += 1
            pairs[k] = c_s[i]
            starts[k] = i
        if jump[_U(p_s[i])] or jump[_U(q_s[i])]:
            n_jump[_U(k)] += 1
    return c_s, p_s, q_s, pairs, starts, n_jump


@_jit
def region_pairs(
    labels: np.ndarray, through: np.ndarray, steps: int, jump: np.ndarray, mom: np.ndarray
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]:  # fmt: skip
    """The adjacent region pairs of ``segmentation.merge_regions``, in one call.

    :func:`spread_labels`, :func:`meeting_pixels` and :func:`pair_table` in turn, then each
    distinct pair's two labels and the sum of their moment rows.

    Args:
        labels: (H, W) int32 region labels; through: (H, W) bool pixels the labels grow
            through; steps: growth steps; jump: flat bool jump-edge mask; mom: (R, 10) moments.

    Returns:
        ``(code, idx_p, idx_q, L, a, b, n_jump, joint)``: the meeting pixel pairs sorted by
        code (as :func:`pair_table`), ``L`` the largest label + 1 (``code = a·L + b``), per
        distinct pair (ascending code) its labels ``a < b``, its pixel pairs touching a
        jump edge, and its joint moments ``mom[a] + mom[b]``.
    """
    spread = spread_labels(labels, through, steps)
    code, ip, iq = meeting_pixels(spread)
    c_s, p_s, q_s, u, _, n_jump = pair_table(code, ip, iq, jump)
    L = int(labels.max()) + 1
    R = u.shape[0]
    pa = np.empty(R, np.int64)
    pb = np.empty(R, np.int64)
    joint = np.empty((R, mom.shape[1]))
    for k in range(R):
        a, b = u[k] // L, u[k] % L
        pa[k], pb[k] = a, b
        for j in range(mom.shape[1]):
            joint[k, j] = mom[a, j] + mom[b, j]
    return c_s, p_s, q_s, L, pa, pb, n_jump, joint


@_jit
def _lower_median(x: np.ndarray) -> float:
    """The lower middle element (as ``segmentation._median``)."""
    return np.sort(x)[(x.shape[0] - 1) // 2]


@_jit
def _inverse_depth_plane(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Least-squares plane in inverse depth, refitted once without the outliers beyond 3σ (see
    ``segmentation.curtain_step``): ``1/z`` on ``(x/z, y/z, 1)``, by the 3×3 normal equations.

    Returns:
        (coefficients (3,), inverse normal matrix (3, 3), robust σ of 1/z, points used); a
        singular system gives zeros, an infinite matrix and σ.
    """
    n = pts.shape[0]
    w = np.empty(n)
    A = np.empty((n, 3))
    for i in range(n):
        w[i] = 1.0 / pts[i, 2]
        for j in range(3):
            A[i, j] = pts[i, j] * w[i]
    keep = np.ones(n, np.bool_)
    coef = np.zeros(3)
    inv = np.zeros((3, 3))
    sigma = 0.0
    used = n
    for rnd in range(2):
        AtA = np.zeros((3, 3))
        Atw = np.zeros(3)
        used = 0
        for i in range(n):
            if not keep[i]:
                continue
            used += 1
            for j in range(3):
                Atw[j] += A[i, j] * w[i]
                for k in range(3):
                    AtA[j, k] += A[i, j] * A[i, k]
        # inverse by cofactors (symmetric positive semi-definite 3×3)
        c00 = AtA[1, 1] * AtA[2, 2] - AtA[1, 2] * AtA[2, 1]
        c01 = AtA[1, 2] * AtA[2, 0] - AtA[1, 0] * AtA[2, 2]
        c02 = AtA[1, 0] * AtA[2, 1] - AtA[1, 1] * AtA[2, 0]
        det = AtA[0, 0] * c00 + AtA[0, 1] * c01 + AtA[0, 2] * c02
        if det == 0.0 or not math.isfinite(det):
            return np.zeros(3), np.full((3, 3), np.inf), np.inf, used
        inv[0, 0], inv[1, 0], inv[2, 0] = c00 / det, c01 / det, c02 / det
        inv[0, 1] = (AtA[0, 2] * AtA[2, 1] - AtA[0, 1] * AtA[2, 2]) / det
        inv[1, 1] = (AtA[0, 0] * AtA[2, 2] - AtA[0, 2] * AtA[2, 0]) / det
        inv[2, 1] = (AtA[0, 1] * AtA[2, 0] - AtA[0, 0] * AtA[2, 1]) / det
        inv[0, 2] = (AtA[0, 1] * AtA[1, 2] - AtA[0, 2] * AtA[1, 1]) / det
        inv[1, 2] = (AtA[0, 2] * AtA[1, 0] - AtA[0, 0] * AtA[1, 2]) / det
        inv[2, 2] = (AtA[0, 0] * AtA[1, 1] - AtA[0, 1] * AtA[1, 0]) / det
        for j in range(3):
            coef[j] = inv[j, 0] * Atw[0] + inv[j, 1] * Atw[1] + inv[j, 2] * Atw[2]
        res = np.empty(n)
        rk = np.empty(used)
        m = 0
        for i in range(n):
            res[i] = w[i] - (A[i, 0] * coef[0] + A[i, 1] * coef[1] + A[i, 2] * coef[2])
            if keep[i]:
                rk[m] = res[i]
                m += 1
        med = _lower_median(rk)
        sigma = 1.4826 * _lower_median(np.abs(rk - med))
        lim = 3.0 * max(sigma, 1e-12)
        n_new = 0
        for i in range(n):
            if abs(res[i] - med) <= lim:
                n_new += 1
        if rnd == 1 or n_new == n or n_new < 10:
            break
        for i in range(n):
            keep[i] = abs(res[i] - med) <= lim
    return coef, inv, sigma, used


@_jit
def _finite_front(pts: np.ndarray, max_points: int) -> np.ndarray:
    """The finite points in front of the camera, every k-th so that about ``max_points`` stay."""
    ok = np.zeros(pts.shape[0], np.bool_)
    n = 0
    for i in range(pts.shape[0]):
        if (
            math.isfinite(pts[i, 0]) and math.isfinite(pts[i, 1]) and math.isfinite(pts[i, 2])
            and pts[i, 2] > 0
        ):  # fmt: skip
            ok[i] = True
            n += 1
    kept = pts[ok]
    if n < 10:
        return kept
    return kept[:: max(1, n // max_points)].copy()


@_jit
def curtain_fit(
    pts_a: np.ndarray, pts_b: np.ndarray, curtain_rays: np.ndarray, max_side: int
) -> tuple[bool, float, float, float, int, int, float]:
    """The depth step across a curtain (see ``segmentation.curtain_step``).

    Args:
        pts_a, pts_b: (N, 3) float64 points of the two sides; curtain_rays: (M, 3) rays of the
            curtain pixels (any scale, z > 0); ``max_side`` points per side kept at most.

    Returns:
        ``(found, step_m, noise_m, z_score, n_a, n_b, angle_deg)``; ``found`` False when a side
        has fewer than 10 usable points, there is no curtain ray, or no ray meets both planes.
    """
    pa = _finite_front(pts_a, max_side)
    pb = _finite_front(pts_b, max_side)
    nan = np.nan
    if pa.shape[0] < 10 or pb.shape[0] < 10 or curtain_rays.shape[0] == 0:
        return False, nan, nan, nan, 0, 0, nan
    ca, inv_a, sa, na = _inverse_depth_plane(pa)
    cb, inv_b, sb, nb = _inverse_depth_plane(pb)
    noise_w = max(sa, sb)
    M = curtain_rays.shape[0]
    dz = np.empty(M)
    zc2 = np.empty(M)
    t = np.empty(M)
    g = 0
    for i in range(M):
        r0 = curtain_rays[i, 0] / curtain_rays[i, 2]
        r1 = curtain_rays[i, 1] / curtain_rays[i, 2]
        r2 = curtain_rays[i, 2] / curtain_rays[i, 2]
        wa = r0 * ca[0] + r1 * ca[1] + r2 * ca[2]
        wb = r0 * cb[0] + r1 * cb[1] + r2 * cb[2]
        qa = 0.0
        qb = 0.0
        for j in range(3):
            rj = r0 if j == 0 else (r1 if j == 1 else r2)
            qa += rj * (inv_a[j, 0] * r0 + inv_a[j, 1] * r1 + inv_a[j, 2] * r2)
            qb += rj * (inv_b[j, 0] * r0 + inv_b[j, 1] * r1 + inv_b[j, 2] * r2)
        za, zb = 1.0 / wa, 1.0 / wb
        zc = 0.5 * (za + zb)
        d = abs(za - zb)
        ti = d / (zc * zc * math.sqrt(noise_w * noise_w + sa * sa * qa + sb * sb * qb))
        if math.isfinite(ti) and wa > 0 and wb > 0:
            dz[g], zc2[g], t[g] = d, zc * zc, ti
            g += 1
    if g == 0:
        return False, nan, nan, nan, na, nb, nan
    # 1/z = −(n·r)/d: the inverse-depth coefficients are the plane normal up to scale.
    dot = abs(ca[0] * cb[0] + ca[1] * cb[1] + ca[2] * cb[2])
    norms = math.sqrt(ca[0] ** 2 + ca[1] ** 2 + ca[2] ** 2) * math.sqrt(
        cb[0] ** 2 + cb[1] ** 2 + cb[2] ** 2
    )
    cos = dot / max(norms, 1e-300)
    return (
        True,
        _lower_median(dz[:g]),
        noise_w * _lower_median(zc2[:g]),
        _lower_median(t[:g]),
        na,
        nb,
        math.degrees(math.acos(min(cos, 1.0))),
    )


@_jit
def _marked_points(
    mark: np.ndarray, labels: np.ndarray, pts: np.ndarray, lab: int, box: tuple[int, int, int, int]
) -> np.ndarray:
    """(N, 3) points of the ``mark`` pixels labelled ``lab``, in raster order (all marks inside
    ``box`` = rows ``[y0, y1)``, columns ``[x0, x1)``)."""
    y0, y1, x0, x1 = box
    n = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mark[y, x] and labels[y, x] == lab:
                n += 1
    out = np.empty((n, 3))
    i = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if mark[y, x] and labels[y, x] == lab:
                out[i, 0], out[i, 1], out[i, 2] = pts[y, x, 0], pts[y, x, 1], pts[y, x, 2]
                i += 1
    return out


@_jit
def curtain_sides(
    idx_p: np.ndarray,
    idx_q: np.ndarray,
    lo: int,
    hi: int,
    jump: np.ndarray,
    labels: np.ndarray,
    pts: np.ndarray,
    band: int,
    a: int,
    b: int,
    min_curtain: int,
    max_samples: int,
) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray]:
    """The two sides of the curtain between regions ``a`` and ``b`` (see ``_Curtains.step``).

    The curtain is the jump-edge pixels among the meeting pixel pairs ``lo:hi`` (flat indices
    ``idx_p``, ``idx_q``), every k-th of them so that about ``max_samples`` stay; each side is
    the pixels of its region within ``band`` pixels (chessboard, clipped to the image) of them,
    in raster order.

    Args:
        jump: (H, W) bool; labels: (H, W) region labels; pts: (H, W, 3) float64 points.

    Returns:
        ``(found, pts_a, pts_b, curtain_pts)``; ``found`` False when the curtain has fewer
        than ``min_curtain`` pixels.
    """
    H, W = labels.shape
    m = hi - lo
    meet = np.empty(2 * m, np.int64)
    for i in range(m):
        meet[i] = idx_p[lo + i]
        meet[m + i] = idx_q[lo + i]
    meet = np.sort(meet)
    on = np.empty(2 * m, np.int64)
    n_on = 0
    for i in range(2 * m):
        if (i == 0 or meet[i] != meet[i - 1]) and jump[meet[i] // W, meet[i] % W]:
            on[n_on] = meet[i]
            n_on += 1
    empty = np.empty((0, 3))
    if n_on < min_curtain:
        return False, empty, empty, empty
    on = on[: n_on : max(1, n_on // max_samples)]
    mark = np.zeros((H, W), np.bool_)
    cur = np.empty((on.shape[0], 3))
    y0, y1, x0, x1 = H, 0, W, 0  # the marks' bounding box
    for i in range(on.shape[0]):
        y, x = on[i] // W, on[i] % W
        cur[i, 0], cur[i, 1], cur[i, 2] = pts[y, x, 0], pts[y, x, 1], pts[y, x, 2]
        ya, yb = max(y - band, 0), min(y + band, H - 1)
        xa, xb = max(x - band, 0), min(x + band, W - 1)
        y0, y1, x0, x1 = min(y0, ya), max(y1, yb + 1), min(x0, xa), max(x1, xb + 1)
        for yy in range(ya, yb + 1):
            for xx in range(xa, xb + 1):
                mark[yy, xx] = True
    box = (y0, y1, x0, x1)
    side_a = _marked_points(mark, labels, pts, a, box)
    return True, side_a, _marked_points(mark, labels, pts, b, box), cur


# -- jump-edge regions: pixel classification ------------------------------------------------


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
    from plantnbv.planner.segmentation import planes_from_moments

    # A row the closed form leaves to LAPACK (two points: a double zero eigenvalue).
    planes_from_moments(np.array([[2.0, 0.1, 0.0, 0.6, 0.01, 0.0, 0.03, 0.0, 0.0, 0.18]]))
    # The split test's curtain between two regions (the synthetic frame has no stacked pair).
    labels = np.zeros((8, 8), np.int32)
    labels[:, :3], labels[:, 5:] = 1, 2
    jump = np.zeros((8, 8), np.bool_)
    jump[:, 3:5] = True
    pts = np.ones((8, 8, 3))
    pix = np.arange(64, dtype=np.int64)
    found, side_a, side_b, curtain = curtain_sides(
        pix, pix, 0, 8, jump, labels, pts, 2, 1, 2, 1, 40
    )
    # ... and on the view of a crop of the frame's points (a strided array).
    curtain_sides(pix, pix, 0, 8, jump, labels, np.ones((9, 9, 3))[:8, :8], 2, 1, 2, 1, 40)
    curtain_fit(side_a, side_b, curtain, 300)
    # The kernels a plan runs inside regions_and_moments and region_pairs, as entry points of
    # their own (segmentation's wrappers, the reference tests and the benchmarks call them).
    code, idx_p, idx_q = meeting_pixels(spread_labels(labels, np.ones((8, 8), np.bool_), 2))
    pair_table(code, idx_p, idx_q, jump.ravel())
    zs = np.full((8, 8), 0.3, np.float32)
    ray = np.zeros((8, 8), np.float32)
    nx, ny, nz = (np.full((8, 8), np.nan, np.float32) for _ in range(3))
    lab = np.empty((8, 8), np.int32)
    usable = np.ones((8, 8), np.bool_)
    n_reg = grow_regions(zs, usable, ray, ray, 1, 0.9, 0.01, 3, nx, ny, nz, lab)
    flat, xyz = lab.ravel(), np.zeros(64)
    label_moments(flat, np.flatnonzero(flat), xyz, xyz, xyz, n_reg + 1)
    # The scorer's surface normals (off by default, nbv.surface_incidence_max_deg).
    state = np.full(64, 2, np.uint8)
    state[:16] = 1
    frontier_normals(state, np.array([4, 4, 4], np.int64), state == 2, 2)
