"""What has been seen and what has not: a dense log-odds occupancy grid over the plant's box.

Why a dense numpy grid (docs/planner.md, "Volume"): the next best view needs to tell *free*
space (a ray passed through it) from *unknown* space (no ray has reached it) everywhere in the
plant's box, not only near surfaces. A TSDF (Open3D's VoxelBlockGrid) allocates blocks only
around measured surfaces, so it cannot answer "unknown" far from them, and the planner host
needs no Open3D (its per-voxel and per-ray loops are compiled: :mod:`plantnbv.planner.kernels`).
The box of a plant (≈ 0.3–0.5 m) at 6 mm voxels is 50–85³ voxels,
a few MB.

Every voxel holds a log-odds of occupancy and an "observed" bit. Per frame, each voxel is
updated at most once (a hit wins over a miss, as in OctoMap: Hornung et al., "OctoMap: an
efficient probabilistic 3D mapping framework based on octrees", Autonomous Robots 34, 2013;
their sensor model: p_hit = 0.7, p_miss = 0.4, clamped to [0.12, 0.97]).

Rays, per pixel class (decided per voxel by projecting its centre into the frame, see
:meth:`OccupancyVolume.integrate`):

- **surface** (VALID, finite depth, none of JUMP_EDGE, LOW_AMPLITUDE, SATURATED): the endpoint
  voxel and the voxels within ``free_margin_voxels`` of the surface along the ray are hits; the
  ray is free up to that band. OUT_OF_BOX pixels are surfaces outside the box: their rays carve
  the box, their hits fall outside it.
- **jump edge** (mixed pixel): its depth lies between a foreground edge and what is behind it,
  so it is no surface, and the space behind the foreground edge is not known to be free. The ray
  is free only up to the nearest surface in a small window around the pixel (the foreground
  edge it grazed), one voxel short of it; nothing is marked occupied. So the curtain of flying
  points leaves unknown space behind it, which is what the next best view should look into.
- **invalid / low amplitude / saturated**: no information.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TypedDict, Unpack

import numpy as np

from plantnbv.common.geometry import distort_normalized, pixel_rays
from plantnbv.planner import kernels
from plantnbv.planner.config import VolumeParams
from plantnbv.planner.errors import PlannerInputError

VALID = 1
JUMP_EDGE = 2
OUT_OF_BOX = 4
LOW_AMPLITUDE = 8
SATURATED = 16

FREE = 0
OCCUPIED = 1
UNKNOWN = 2


class MarchOptions(TypedDict, total=False):
    """The optional arguments of :meth:`OccupancyVolume.march` (see there)."""

    min_range_m: float
    max_range_m: float
    step_voxels: float


class OccupancyVolume:
    """Dense log-odds occupancy grid over an axis-aligned world box.

    Args:
        box_min_m, box_max_m: (3,) world corners of the box [m].
        params: volume parameters (voxel size, sensor model, memory bound).
    """

    def __init__(self, box_min_m, box_max_m, params: VolumeParams | None = None) -> None:
        self.params = p = params or VolumeParams()
        lo = np.asarray(box_min_m, dtype=np.float64).reshape(3)
        hi = np.asarray(box_max_m, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise PlannerInputError(f"volume box must be finite with max > min, got {lo}, {hi}")
        voxel = p.voxel_m
        extent = hi - lo
        # Bounded memory: coarsen the voxel rather than exceed max_voxels.
        if np.prod(np.ceil(extent / voxel)) > p.max_voxels:
            voxel = float((np.prod(extent) / p.max_voxels) ** (1.0 / 3.0)) * 1.01
        self.voxel_m = float(voxel)
        self.shape = tuple(int(x) for x in np.maximum(np.ceil(extent / voxel), 1))
        self.origin_m = lo
        self.box_max_m = lo + np.array(self.shape) * voxel
        n = int(np.prod(self.shape))
        self.log_odds = np.zeros(n, np.float32)
        self.observed = np.zeros(n, bool)
        self.looked = np.zeros(n, bool)  # unknown voxels a past view met first (no gain left)
        self.frames = 0
        self.last_pose: np.ndarray | None = None  # the pose of the last integrated frame
        self._strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], np.int64)

    # -- indexing ----------------------------------------------------------------------------

    @property
    def n_voxels(self) -> int:
        """Number of voxels."""
        return int(self.log_odds.size)

    def flat_index(self, points_world_m: np.ndarray) -> np.ndarray:
        """Flat voxel index of each point, -1 outside the grid."""
        g = (np.asarray(points_world_m, dtype=np.float64) - self.origin_m) / self.voxel_m
        return self._grid_index(g)

    def _grid_index(self, g: np.ndarray) -> np.ndarray:
        """Flat index of points in grid units (N, 3), -1 outside."""
        i = np.floor(g[..., 0]).astype(np.int64)
        j = np.floor(g[..., 1]).astype(np.int64)
        k = np.floor(g[..., 2]).astype(np.int64)
        nx, ny, nz = self.shape
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny) & (k >= 0) & (k < nz)
        return np.where(inside, (i * ny + j) * nz + k, -1)

    def centers(self, flat: np.ndarray) -> np.ndarray:
        """World centres of the voxels with flat indices ``flat`` [m]."""
        flat = np.asarray(flat, dtype=np.int64)
        i = flat // self._strides[0]
        j = (flat // self._strides[1]) % self.shape[1]
        k = flat % self.shape[2]
        return self.origin_m + (np.stack([i, j, k], axis=-1) + 0.5) * self.voxel_m

    def states(self) -> np.ndarray:
        """(n_voxels,) uint8 FREE / OCCUPIED / UNKNOWN."""
        return kernels.voxel_states(self.log_odds, self.observed)

    def counts(self) -> dict[str, int]:
        """Voxels per state."""
        s = self.states()
        return {
            "free": int((s == FREE).sum()),
            "occupied": int((s == OCCUPIED).sum()),
            "unknown": int((s == UNKNOWN).sum()),
        }

    def occupied_centers(self) -> np.ndarray:
        """World centres of the occupied voxels (M, 3) [m] (flat order)."""
        return self.occupied_centers_of(self.states())

    def occupied_centers_of(self, states: np.ndarray) -> np.ndarray:
        """:meth:`occupied_centers` from the volume's :meth:`states`, already at hand."""
        return kernels.state_centers(
            states, OCCUPIED, np.asarray(self.shape, np.int64), self.origin_m, self.voxel_m
        )

    # -- integration -------------------------------------------------------------------------

    def voxel_centers(self) -> np.ndarray:
        """(n_voxels, 3) world centres of every voxel [m]."""
        return self.centers(np.arange(self.n_voxels))

    def integrate(
        self,
        depth_m: np.ndarray,
        flags: np.ndarray,
        K: np.ndarray,
        T_world_camera: np.ndarray,
        distortion=None,
    ) -> dict[str, int]:
        """Integrate one frame with its pose.

        Hits come from the surface points (each point's voxel). Free space is decided per voxel
        by projecting its centre into the frame (as TSDF integration does: Curless & Levoy,
        "A volumetric method for building complex models from range images", SIGGRAPH 1996):
        a voxel nearer than the pixel's free-space limit by ``free_margin_voxels`` is a miss.

        Args:
            depth_m: (H, W) z-depth [m], NaN = invalid.
            flags: (H, W) PixelFlag bitmask.
            K: 3×3 camera matrix.
            T_world_camera: the frame's pose.
            distortion: Brown–Conrady coefficients or None.

        Returns:
            Voxels updated this frame: ``{"hit": n, "miss": n}``.
        """
        p = self.params
        depth = np.ascontiguousarray(depth_m, dtype=np.float64)
        fl = np.ascontiguousarray(flags, dtype=np.uint8)
        if depth.ndim != 2 or fl.shape != depth.shape:
            raise PlannerInputError(f"depth {depth.shape} and flags {fl.shape} must be one image")
        H, W = depth.shape
        rays = np.ascontiguousarray(pixel_rays(K, distortion, H, W), dtype=np.float64)
        T = np.asarray(T_world_camera, dtype=np.float64)
        R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        # Per pixel: the voxel of its surface point (hit), the free-space limit (its surface,
        # or for a mixed pixel the nearest surface it grazed), the surface depth; NaN: none.
        hit = np.zeros(self.n_voxels, bool)
        limit = np.empty(H * W + 1, np.float32)
        surf = np.empty(H * W + 1, np.float32)
        kernels.frame_rays_prep(
            depth, fl, rays, R, t, self.origin_m, self.voxel_m, np.asarray(self.shape, np.int64),
            p.jump_window_px, hit, limit, surf,
        )  # fmt: skip
        lut = _pixel_lut(K, distortion, H, W)
        n_hit, n_miss = kernels.integrate_voxels(
            self.origin_m, self.voxel_m, np.asarray(self.shape, np.int64),
            np.ascontiguousarray(R, dtype=np.float32), np.ascontiguousarray(t, dtype=np.float32),
            lut.pixel, lut.geometry, limit, surf, hit, p.free_margin_voxels * self.voxel_m,
            p.log_odds_hit, p.log_odds_miss, p.log_odds_min, p.log_odds_max, self.log_odds,
            self.observed, self.looked,
        )  # fmt: skip
        self.last_pose = np.asarray(T_world_camera, dtype=np.float64).copy()
        self.frames += 1
        return {"hit": int(n_hit), "miss": int(n_miss)}

    # -- queries -----------------------------------------------------------------------------

    def first_hit(
        self,
        T_world_camera: np.ndarray,
        rays_camera: np.ndarray,
        blocking: np.ndarray,
        **march_options: Unpack[MarchOptions],
    ) -> tuple[np.ndarray, np.ndarray]:
        """March the rays of one camera to the first ``blocking`` voxel (see :meth:`march`).

        Args:
            T_world_camera: the camera pose.
            rays_camera: (R, 3) ray directions in the camera frame scaled so that z = 1.
            blocking: as :meth:`march`.
            **march_options: ``min_range_m``, ``max_range_m``, ``step_voxels``, as :meth:`march`.
        """
        R = np.asarray(T_world_camera[:3, :3], dtype=np.float64)
        d = np.asarray(rays_camera, dtype=np.float64) @ R.T
        o = np.broadcast_to(np.asarray(T_world_camera[:3, 3], dtype=np.float64), d.shape)
        return self.march(o, d, blocking, **march_options)

    def march(
        self,
        origins_m: np.ndarray,
        directions: np.ndarray,
        blocking: np.ndarray,
        min_range_m: float = 0.0,
        max_range_m: float = np.inf,
        step_voxels: float = 2.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """March rays through the grid and return the first ``blocking`` voxel of each.

        Each ray is sampled every ``step_voxels`` voxel sides of its length, from where it
        enters the box (or ``min_range_m``) to where it leaves it (or ``max_range_m``): the cost
        is rays × box depth, not the number of voxels, and rays of many cameras go in one call.

        Args:
            origins_m: (R, 3) ray origins (camera centres), world [m].
            directions: (R, 3) world directions per unit z-depth of their camera (the camera's
                z = 1 ray rotated into the world), so that the parameter is the z-depth.
            blocking: (n_voxels,) bool, the voxels a ray stops at.
            min_range_m, max_range_m: z-depth span searched [m].
            step_voxels: sampling step along a ray [voxel sides]. A blocking set at least
                ``step_voxels`` thick is never crossed (surfaces with their band and their
                shell of unknown space are 5 or more voxels thick); the sample one voxel before
                the first stop is checked too, so the depth is found to one voxel.

        Returns:
            (voxel, depth_m): per ray the flat id of the first blocking voxel (-1: none) and its
            z-depth in its camera [m] (inf: none).
        """
        o = np.ascontiguousarray(origins_m, dtype=np.float64).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        if o.shape != d.shape:
            raise PlannerInputError(f"origins {o.shape} and directions {d.shape} differ")
        voxel = np.full(len(d), -1, np.int64)
        depth = np.full(len(d), np.inf)
        kernels.march_rays(
            o, d, np.ascontiguousarray(blocking, dtype=bool), self.origin_m, self.box_max_m,
            self.voxel_m, np.asarray(self.shape, np.int64), float(min_range_m),
            float(max_range_m), float(step_voxels), voxel, depth,
        )  # fmt: skip
        return voxel, depth


@dataclass(frozen=True)
class _PixelLUT:
    """Pixel of each cell of a fine grid over the undistorted normalized image plane."""

    x0: float
    y0: float
    scale_x: float
    scale_y: float
    n: int
    pixel: np.ndarray  # (n·n,) int32 flat pixel index v·W + u, -1 outside the image
    width: int
    height: int
    geometry: np.ndarray  # (4,) x0, y0, scale_x, scale_y (for the compiled kernels)


@lru_cache(maxsize=8)
def _pixel_lut_cached(key: tuple) -> _PixelLUT:
    K = np.array(key[0]).reshape(3, 3)
    distortion = np.array(key[1])
    H, W = key[2], key[3]
    rays = pixel_rays(K, distortion, H, W)
    x0, x1 = float(rays[..., 0].min()), float(rays[..., 0].max())
    y0, y1 = float(rays[..., 1].min()), float(rays[..., 1].max())
    n = 2 * max(H, W)  # 2 LUT cells per pixel: rounding errors below half a pixel
    gx = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
    gy = y0 + (np.arange(n) + 0.5) * (y1 - y0) / n
    xx, yy = np.meshgrid(gx, gy)
    xy = distort_normalized(np.stack([xx.ravel(), yy.ravel()], axis=-1), distortion)
    u = np.rint(K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * xy[:, 1] + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    # int32: half the memory of int64 for the integration's scattered look-ups
    pixel = np.where(inside, v * W + u, -1).astype(np.int32)
    sx, sy = n / (x1 - x0), n / (y1 - y0)
    return _PixelLUT(x0, y0, sx, sy, n, pixel, W, H, np.array([x0, y0, sx, sy]))


_LAST_LUT: list = [None, None]


def _pixel_lut(K, distortion, H, W) -> _PixelLUT:
    d = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).ravel()
    Kf = np.asarray(K, dtype=np.float64)
    fast = (Kf.tobytes(), d.tobytes(), H, W)
    if _LAST_LUT[0] == fast:  # the same camera as the last call: skip building the key
        return _LAST_LUT[1]
    lut = _pixel_lut_cached((tuple(Kf.ravel().tolist()), tuple(d.tolist()), H, W))
    _LAST_LUT[0], _LAST_LUT[1] = fast, lut
    return lut


def plant_box_from_points(points_world_m: np.ndarray, margin_m: float) -> np.ndarray | None:
    """(2, 3) box around observed plant points with a margin (robust to a few flying points).

    The 0.5 and 99.5 percentiles bound the points, so that a handful of outliers does not
    inflate the box. Returns None for fewer than 10 points.
    """
    pts = np.asarray(points_world_m, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 10:
        return None
    lo = np.percentile(pts, 0.5, axis=0) - margin_m
    hi = np.percentile(pts, 99.5, axis=0) + margin_m
    return np.stack([lo, hi])
