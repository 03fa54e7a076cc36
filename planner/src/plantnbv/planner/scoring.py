"""The scored next best view ``ours``: candidates per region, predicted by ray casting the volume.

For every jump-edge region (occlusion / ambiguity) the candidates are rotations of the current
camera about axes through the region's median point m (the paper's pivot), all perpendicular to
the viewing ray m̂ (the paper's family of moves, Sec. 2.3):

- the paper's axis n × m̂ and the far-side axis (−m̂) × far (the far side of the edge), plus a
  ring of ``score_ring_axes`` axes evenly spaced about m̂ (so the prediction, not a hand rule,
  picks the direction);
- both signs, each angle of ``score_angles_deg`` (10° and 45°);
- the start distance and the working distance (``working_distance_m``), the pivot keeping its
  pixel.

A *coverage* pseudo-region (:func:`coverage_region`: the middle of the plant, no target term)
gets, with ``coverage_family = "sphere"``, turns about that middle onto every direction of the
upper view sphere instead (:func:`sphere_moves`), at the distance that frames the plant seen so
far (:meth:`ViewScorer.framing_distance_m`).

Each candidate camera casts a ``score_rays × score_rays`` grid of view rays (same intrinsics)
through the occupancy volume (:class:`~plantnbv.planner.volume.OccupancyVolume`, a z-buffer over
the voxels a ray can meet first). A ray that first meets *unknown* space will measure something
new there; what it is likely to be decides its weight:

- **target**: unknown space on the target leaf's plane patch (the occluded leaf for an
  occlusion, the merged plane for an ambiguity; within ``target_plane_tol_m`` of the plane and
  ``target_radius_m`` of m) or in the shadow of the region's curtain of mixed pixels (up to
  ``shadow_depth_m`` behind each of them, where the mixed rays did not carve);
- **frontier**: other unknown space within ``frontier_radius_m`` of observed surface (the plant
  continues near what was seen: new surface of the plant, the system's coverage metric).

Each ray stands for its footprint at the range it meets unknown space, ``range² · Ω`` with Ω the
solid angle of a grid cell (with ``surface_incidence_max_deg`` = θ_max > 0, its footprint on the
plane of the observed surface nearest to that voxel, ``range² · Ω / max(|cos θ|, cos θ_max)``:
a leaf goes on in its own plane, :func:`~plantnbv.planner.kernels.frontier_normals`), so the
terms are areas [m²] and the score ``weight_target · target + weight_frontier · frontier`` is
the predicted new surface area.
``unknown_m3`` is the volume of the distinct target / shadow voxels met.

A candidate is refused when its camera centre, or a point of its straight path from the current
camera (or of the arc about the pivot), comes within ``clearance_m`` of observed surface
(occupied voxels and the frame's surface points, a k-d tree), or when the arm bridge says it is
unreachable; the best remaining candidate is the goal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from plantnbv.common.geometry import cross3, pixel_rays, rotation_about_axis
from plantnbv.common.messages import COVERAGE_GOAL
from plantnbv.planner import kernels
from plantnbv.planner.config import NBVParams
from plantnbv.planner.nbv import NBVGoalPose, _as_bool, choose_axis
from plantnbv.planner.regions import JumpRegion
from plantnbv.planner.volume import UNKNOWN, OccupancyVolume

COVERAGE = COVERAGE_GOAL  # the region kind of a coverage view (NBVGoal.region_kind)
# Clearance tests measured against every surface point before the k-d tree pays for itself.
_BRUTE_CLEARANCE_CALLS = 4
_COS_8DEG = float(np.cos(np.radians(8.0)))  # axes nearer than 8° (either sign) are one
_PATH_STEP_RAD = float(np.radians(10.0))  # a long arc is checked at least every 10°
_SPHERE_MIN_RAD = float(np.radians(5.0))  # a view-sphere direction this near the current: no move
SPHERE_RULE = "sphere"  # the axis rule of a view-sphere candidate (the goal's reason)


@dataclass(frozen=True, eq=False)
class Candidate(NBVGoalPose):
    """A candidate goal (:class:`~plantnbv.planner.nbv.NBVGoalPose`) and its prediction.

    Attributes:
        score: predicted new surface area [m²] (NaN before scoring).
        terms: the score's terms.
        fallback: tried only after every candidate that is not a fallback was refused.
    """

    score: float = float("nan")
    terms: dict[str, float] = field(default_factory=dict)
    fallback: bool = False

    @property
    def label(self) -> str:
        """Short description, e.g. ``ring+45deg@0.20m``."""
        s = "+" if self.angle_rad >= 0 else "-"
        return f"{self.axis_rule}{s}{abs(np.degrees(self.angle_rad)):.0f}deg"


def candidate_axes(region: JumpRegion, n_ring: int) -> list[tuple[np.ndarray, str]]:
    """Rotation axes (camera frame, unit, ⟂ m̂) to try for a region, without near-duplicates.

    The paper's n × m̂ first, then the far-side axis, then a ring of ``n_ring`` axes about m̂
    starting at the paper's axis (or the camera's x axis when n ∥ m̂).
    """
    m = region.median_point_m
    mhat = m / np.linalg.norm(m)
    out: list[tuple[np.ndarray, str]] = []

    def add(a: np.ndarray, rule: str) -> None:
        a = a - (a @ mhat) * mhat
        na = math.sqrt(a.dot(a))  # np.linalg.norm of a vector, without its overhead
        if na < 1e-6:
            return
        a = a / na
        # Both signs are tried, so an axis and its opposite are the same candidate set.
        if all(abs(a @ b) < _COS_8DEG for b, _ in out):
            out.append((a, rule))

    add(cross3(region.normal, mhat), "paper")
    if np.linalg.norm(region.far_direction) > 0.5:
        add(cross3(-mhat, region.far_direction), "far_side")
    base = out[0][0] if out else None
    if base is None:
        x = np.array([1.0, 0.0, 0.0]) - mhat[0] * mhat
        base = x / np.linalg.norm(x)
    other = cross3(mhat, base)
    for k in range(n_ring):
        phi = np.pi * k / max(n_ring, 1)  # axes over a half turn: signs cover the other half
        add(np.cos(phi) * base + np.sin(phi) * other, "ring")
    return out


@dataclass(frozen=True, eq=False)
class _RegionMoves:
    """The candidate moves of one region before their poses are made (see :func:`_region_moves`).

    Row ``i`` is one (axis, angle) rotation; each row has one candidate per start distance in
    ``dists``. Poses and candidates are made only for the rows and distances asked for.
    """

    region: JumpRegion
    T_rot: np.ndarray  # (rows, 4, 4) the rotated poses, before the slide along the ray
    axes: np.ndarray  # (rows, 3) rotation axis per row (camera frame)
    thetas: np.ndarray  # (rows,) angle per row [rad]
    rules: list[str]  # the axis rule per row
    n_thetas: int  # rows per axis
    fallback_from: int  # rows of an axis from this angle index on are fallbacks
    dists: list[float]  # the candidates' distances to the pivot [m]
    dist_m: float  # the pivot's current distance [m]
    mhat: np.ndarray  # unit ray to the pivot (camera frame)
    R_wc: np.ndarray
    pivot_w: np.ndarray

    def pose(self, i: int, j: int) -> np.ndarray:
        """Pose of row ``i`` at distance ``dists[j]``."""
        shift = self.dist_m - self.dists[j]
        T = self.T_rot[i].copy()
        if shift != 0.0:
            T[:3, 3] += shift * (T[:3, :3] @ self.mhat)  # slide along the ray to the pivot
        return T

    def candidate(
        self,
        i: int,
        j: int,
        T: np.ndarray | None = None,
        score: float = float("nan"),
        terms: dict[str, float] | None = None,
    ) -> Candidate:
        """The candidate of row ``i`` at distance ``dists[j]`` (its pose ``T`` if made)."""
        return Candidate(
            self.pose(i, j) if T is None else T,
            self.R_wc @ self.axes[i],
            float(self.thetas[i]),
            self.pivot_w,
            self.rules[i],
            float(self.dist_m - self.dists[j]),
            self.region,
            score=score,
            terms={} if terms is None else terms,
            fallback=i % self.n_thetas >= self.fallback_from,
        )


def _region_moves(
    region: JumpRegion,
    T_world_camera: np.ndarray,
    params: NBVParams,
    served_before: bool,
    framing_m: float | None = None,
) -> _RegionMoves:
    """Every (axis, angle) rotation of one region's candidates (see :func:`region_candidates`).

    ``framing_m``: the distance of view-sphere candidates to the pivot (default: the current
    one and the working distance, as every region's).
    """
    m = region.median_point_m
    dist = float(np.linalg.norm(m))
    mhat = m / dist
    lo, hi = params.working_distance_m
    dists = [dist]
    wd = min(max(dist, lo), hi)
    if abs(wd - dist) > 0.005:
        dists.append(wd)
    R_wc, t_wc = T_world_camera[:3, :3], T_world_camera[:3, 3]
    pivot_w = R_wc @ m + t_wc
    if region.kind == COVERAGE and params.coverage_family == "sphere":
        if framing_m is not None:
            dists = [float(framing_m)]
        a, th = sphere_moves(region, R_wc, params)
        rules = [SPHERE_RULE] * len(a)
        return _RegionMoves(
            region, T_world_camera @ _rotations_about(a, th, m), a, th, rules, 1, 1, dists,
            dist, mhat, R_wc, pivot_w,
        )  # fmt: skip
    axes = candidate_axes(region, params.score_ring_axes)
    thetas = [s * np.radians(a) for a in params.score_angles_deg for s in (1.0, -1.0)]
    fallback_from = len(thetas)
    if region.kind == "ambiguity" and params.ambiguity_move == "paper" and not served_before:
        # Two leaves merged into one plane: the paper's move, +angle about n × m̂ (the ray to the
        # pivot swings towards the plane's normal), told the pair apart in 90 % of merged scenes vs
        # 69 % for the best-scored candidate, whose score values new surface, not the parallax
        # that separates the pair (docs/planner.md, "Ambiguity: the paper's move"). The axis is
        # the paper rule's own (:func:`~plantnbv.planner.nbv.choose_axis`: n × m̂ is undefined
        # when the leaf faces the camera); the paper's incremental step is the fallback when
        # the full move is refused.
        axis_c, _, rule_c = choose_axis(
            region, replace(params, axis_rule="paper", sign_rule="paper")
        )
        axes, dists = [(axis_c, rule_c)], [dist]
        thetas = [np.radians(a) for a in sorted(params.score_angles_deg, reverse=True)]
        fallback_from = 1
    a = np.array([ax for ax, _ in axes for _ in thetas]).reshape(-1, 3)
    th = np.tile(np.array(thetas), len(axes))
    rules = [rule for _, rule in axes for _ in thetas]
    return _RegionMoves(
        region, T_world_camera @ _rotations_about(a, th, m), a, th, rules, len(thetas),
        fallback_from, dists, dist, mhat, R_wc, pivot_w,
    )  # fmt: skip


def _rotations_about(a: np.ndarray, th: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(rows, 4, 4) rotations by ``th[i]`` about unit axes ``a[i]`` through the point ``m``
    (camera frame), every one at once (Rodrigues' formula)."""
    Kx = np.zeros((len(a), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
    Kx -= Kx.transpose(0, 2, 1)
    Rm = np.eye(3) + np.sin(th)[:, None, None] * Kx + (1 - np.cos(th))[:, None, None] * (Kx @ Kx)
    T_cg = np.tile(np.eye(4), (len(a), 1, 1))
    T_cg[:, :3, :3] = Rm
    T_cg[:, :3, 3] = m - Rm @ m
    return T_cg


def sphere_directions_world(params: NBVParams) -> np.ndarray:
    """(D, 3) unit directions of the view sphere, from the pivot towards the camera (world).

    ``sphere_tilts_deg`` from ``sphere_up_world`` (0: straight above), each tilt but 0 at
    ``sphere_azimuths`` evenly spaced azimuths: the upper view sphere of the object-centred
    NBV literature (Delmerico et al., "A comparison of volumetric information gain metrics for
    active 3D object reconstruction", Autonomous Robots 42, 2018: candidates on a sphere about
    the object, each looking at its centre).
    """
    up = np.asarray(params.sphere_up_world, dtype=np.float64)
    up = up / np.linalg.norm(up)
    x = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(up, x)
    out = []
    for tilt in np.radians(params.sphere_tilts_deg):
        n_az = 1 if tilt < 1e-9 else params.sphere_azimuths
        for az in 2 * np.pi * np.arange(n_az) / n_az:
            out.append(np.cos(tilt) * up + np.sin(tilt) * (np.cos(az) * x + np.sin(az) * y))
    return np.array(out).reshape(-1, 3)


def sphere_moves(
    region: JumpRegion, R_wc: np.ndarray, params: NBVParams
) -> tuple[np.ndarray, np.ndarray]:
    """(axes (rows, 3), angles (rows,)) in the camera frame that turn the camera about the
    region's pivot onto each direction of the view sphere (:func:`sphere_directions_world`).

    A turn about ``d0 × u`` by the angle between them takes the camera's direction from the
    pivot, ``d0``, onto ``u``; the camera keeps looking at the pivot (it is a rotation about
    an axis through it, as every other candidate, so the path check and the arm's move are the
    same). Directions within 5° of the current one are no move and are left out.
    """
    d0 = -region.median_point_m / np.linalg.norm(region.median_point_m)
    u = sphere_directions_world(params) @ R_wc  # rows R_wcᵀ·u_w: the directions, camera frame
    c = np.cross(d0, u)
    sin_t, cos_t = np.linalg.norm(c, axis=1), u @ d0
    theta = np.arctan2(sin_t, cos_t)
    keep = (theta >= _SPHERE_MIN_RAD) & (sin_t >= 1e-6)
    return (c[keep] / sin_t[keep, None]).reshape(-1, 3), theta[keep]


def region_candidates(
    region: JumpRegion, T_world_camera: np.ndarray, params: NBVParams, served_before: bool = False
) -> list[Candidate]:
    """Every candidate pose for one region (unscored).

    Args:
        region: the region (camera frame).
        T_world_camera: current camera pose.
        params: NBV parameters.
        served_before: the region's pivot or leaf was aimed at before; an ambiguity region gets every
            candidate, not only the paper's move, which did not tell the pair apart.
    """
    moves = _region_moves(region, T_world_camera, params, served_before)
    return [
        moves.candidate(i, j) for i in range(len(moves.thetas)) for j in range(len(moves.dists))
    ]


class ViewScorer:
    """Predicts what candidate views would see, from one volume state.

    The prediction marches a grid of view rays through the volume
    (:meth:`~plantnbv.planner.volume.OccupancyVolume.first_hit`) to the first voxel that is
    occupied or unknown near observed surface; unknown space far from every observed surface is
    taken as empty (the plant continues near what was seen): it neither occludes nor counts.

    Args:
        volume: the occupancy volume (already holding the current frame).
        K, distortion, height, width: the camera's intrinsics (candidates use the same).
        params: NBV parameters.
        surface_points_world_m: (N, 3) observed surface points of the current frame, for the
            clearance test together with the occupied voxels.
    """

    def __init__(
        self,
        volume: OccupancyVolume,
        K: np.ndarray,
        distortion,
        height: int,
        width: int,
        params: NBVParams,
        surface_points_world_m: np.ndarray | None = None,
    ) -> None:
        self.volume = volume
        self.K = np.asarray(K, dtype=np.float64)
        self.distortion = distortion
        self.height, self.width = int(height), int(width)
        self.params = params
        st = volume.states()
        self.state = st
        occ = volume.occupied_centers_of(st)
        self.occupied_m = occ  # (N, 3) centres of the occupied voxels, world frame [m]
        pts = [occ]
        if surface_points_world_m is not None and len(surface_points_world_m):
            pts.append(np.asarray(surface_points_world_m, dtype=np.float64).reshape(-1, 3))
        self._surface_points = np.ascontiguousarray(np.concatenate(pts))
        self._tree: cKDTree | None = None
        self._clearance_calls = 0
        # Unknown space within frontier_radius_m (a cube, L∞) of an occupied voxel; it blocks
        # rays as the occupied voxels do.
        r = int(np.floor(params.frontier_radius_m / volume.voxel_m + 1e-9))
        shape = np.asarray(volume.shape, np.int64)
        self.frontier, self.blocking, n_near_obs, n_occ = kernels.frontier_masks(st, shape, r)
        # The plane a ray's new surface lies in: the nearest observed surface's (a leaf goes on
        # in its own plane), so the area a ray stands for is its footprint on that plane.
        if params.surface_incidence_max_deg > 0:
            self.normals = kernels.frontier_normals(st, shape, self.frontier, r)
            self.cos_min = float(np.cos(np.radians(params.surface_incidence_max_deg)))
        else:
            self.normals, self.cos_min = np.zeros((0, 3), np.float32), 1.0
        # Prior that an unknown voxel near observed surface holds surface: the share of the
        # observed voxels near surface that are surface (about a sheet's thickness over the
        # shell's; 1 when nothing near surface was observed free).
        self.frontier_prior = n_occ / n_near_obs if n_near_obs and params.frontier_prior else 1.0
        # The first unknown layer the current view itself meets is no gain for any view (the
        # thin skin behind measured surfaces, and what the current view already looked into).
        self.looked = volume.looked.copy()
        n = params.score_rays
        # Solid angle of one cell of the ray grid, at the image centre [sr].
        self.cell_sr = (self.width / n / self.K[0, 0]) * (self.height / n / self.K[1, 1])
        self.n_voxels = int(self.blocking.sum())
        self._rays: dict[int, np.ndarray] = {}

    def framing_distance_m(self, pivot_world_m: np.ndarray) -> float:
        """Distance from ``pivot_world_m`` at which the observed plant fills the field of view.

        The plant's radius is the ``framing_percentile`` (default 100: the farthest) of the
        occupied voxels' distances to the pivot (every view so far); a sphere of that radius
        fits a cone of half-angle α (the narrower half field of view) at radius / sin α. Kept
        between the working distance's lower bound and 3/4 of the prediction's range
        (``max_range_m``): the view must still see the plant's far side.
        """
        p = self.params
        lo, far = p.working_distance_m[0], 0.75 * p.max_range_m
        occ = self.occupied_m
        if not len(occ):
            return lo
        radius = float(
            np.percentile(np.linalg.norm(occ - pivot_world_m, axis=1), p.framing_percentile)
        )
        alpha = math.atan(min(0.5 * self.width / self.K[0, 0], 0.5 * self.height / self.K[1, 1]))
        return float(min(max(radius / math.sin(alpha), lo), far))

    def rays(self, cells: int) -> np.ndarray:
        """(cells², 3) view rays (z = 1) through the centres of a ``cells × cells`` image grid."""
        if cells not in self._rays:
            all_rays = pixel_rays(self.K, self.distortion, self.height, self.width)
            u = ((np.arange(cells) + 0.5) * self.width / cells).astype(np.int64)
            v = ((np.arange(cells) + 0.5) * self.height / cells).astype(np.int64)
            self._rays[cells] = np.asarray(all_rays[v[:, None], u[None, :]]).reshape(-1, 3)
        return self._rays[cells]

    def first_hit(self, T_world_camera: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat voxel id (-1: none) and z-depth [m] each ray of a ``cells``-grid meets first."""
        p = self.params
        return self.volume.first_hit(
            T_world_camera,
            self.rays(cells),
            self.blocking,
            min_range_m=p.min_range_m,
            max_range_m=p.max_range_m,
        )

    def mark_looked(self, T_world_camera: np.ndarray, cells: int) -> int:
        """Mark the unknown voxels a view meets first (on a ``cells``-grid) as looked into.

        The volume already marks the layer behind every measured pixel when it integrates a
        frame (:meth:`~plantnbv.planner.volume.OccupancyVolume.integrate`); for the pose of its
        last frame only the candidates' own ray grid (``score_rays``) is marched here, for the
        rays that pass beside the measured surfaces.

        Returns:
            How many voxels were marked here.
        """
        last = self.volume.last_pose
        # np.allclose(last, T, atol=1e-9) of two finite poses, without its overhead
        if last is not None and np.all(
            np.abs(last - T_world_camera) <= 1e-9 + 1e-5 * np.abs(T_world_camera)
        ):
            cells = min(cells, self.params.score_rays)
        vox, _ = self.first_hit(T_world_camera, cells)
        vox = vox[vox >= 0]
        new = vox[(self.state[vox] == UNKNOWN) & ~self.looked[vox]]
        self.looked[new] = True
        self.volume.looked[new] = True
        return int(len(np.unique(new)))

    # -- per region ----------------------------------------------------------------------------

    def region_mask(
        self, region: JumpRegion, T_world_camera: np.ndarray, leaves_by_id: dict | None = None
    ) -> np.ndarray:
        """Voxels that are unknown target space of ``region`` (bool per voxel of the volume).

        Args:
            region: the region (camera frame).
            T_world_camera: the current pose.
            leaves_by_id: the frame's leaves by label (camera frame); gives the occluded leaf's
                plane for an occlusion (default: the region's own plane).
        """
        p = self.params
        if region.kind == COVERAGE:  # no target: the frontier alone is scored
            return np.zeros(len(self.state), bool)
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        pivot = R @ region.median_point_m + t
        vol = self.volume
        ids, c = kernels.frontier_near(
            self.frontier, np.asarray(vol.shape, np.int64), vol.origin_m, vol.voxel_m, pivot,
            float(p.target_radius_m),
        )  # fmt: skip
        sel = np.zeros(len(ids), bool)
        # The target leaf's plane patch: the occluded leaf (occlusion) or the merged plane.
        plane_normal, plane_point = self._target_plane(region, leaves_by_id or {})
        if plane_normal is not None:
            n_w = R @ plane_normal
            sel |= np.abs((c - (R @ plane_point + t)) @ n_w) <= p.target_plane_tol_m
        # The curtain's shadow: behind each mixed point along its ray.
        pts = region.points_m
        if len(pts) and len(c):
            step = vol.voxel_m
            depths = np.arange(0.0, p.shadow_depth_m + 1e-9, step)
            rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
            sh = (pts[:, None, :] + depths[None, :, None] * rays[:, None, :]).reshape(-1, 3)
            sel |= kernels.near_samples(
                np.ascontiguousarray(sh @ R.T + t), np.ascontiguousarray(ids, dtype=np.int64),
                np.ascontiguousarray(c), vol.origin_m, step, np.asarray(vol.shape, np.int64),
                vol.n_voxels,
            )  # fmt: skip
        mask = np.zeros(len(self.state), bool)
        mask[ids[sel]] = True
        return mask

    @staticmethod
    def _target_plane(region: JumpRegion, leaves_by_id: dict):
        """(normal, point on it) of the target plane in the camera frame."""
        if region.kind == "occlusion" and len(region.leaf_ids) > 1:
            back = leaves_by_id.get(region.leaf_ids[1])
            if back is not None:
                n = np.asarray(back.normal, dtype=np.float64)
                return n, -float(back.offset_m) * n  # the point of the plane nearest the camera
        return region.normal, region.median_point_m

    # -- per candidate -------------------------------------------------------------------------

    def predict(
        self, T_world_camera: np.ndarray, target_mask: np.ndarray, cells: int | None = None
    ) -> dict[str, float]:
        """Predicted terms of one camera pose (see the module docstring).

        Args:
            T_world_camera: the candidate pose.
            target_mask: :meth:`region_mask` of the region served.
            cells: rays per image side (default ``score_rays``); the areas do not depend on it.
        """
        return self.predict_many([T_world_camera], [target_mask], cells)[0]

    def predict_many(
        self, poses: list[np.ndarray], target_masks: list[np.ndarray], cells: int | None = None
    ) -> list[dict[str, float]]:
        """:meth:`predict` of many poses, their rays marched in one batch."""
        p = self.params
        n = p.score_rays if cells is None else int(cells)
        if not poses:
            return []
        by_id = {id(m): m for m in target_masks}  # a region's mask is shared by its candidates
        slot = {key: i for i, key in enumerate(by_id)}
        vol = self.volume
        out = kernels.score_poses(
            np.ascontiguousarray(np.stack(poses), dtype=np.float64), self.rays(n), self.blocking,
            vol.origin_m, vol.box_max_m, vol.voxel_m, np.asarray(vol.shape, np.int64),
            float(p.min_range_m), float(p.max_range_m), self.state, self.looked, self.frontier,
            np.stack(list(by_id.values())), np.array([slot[id(m)] for m in target_masks]),
            float(self.cell_sr), float((p.score_rays / n) ** 2), self.normals, self.cos_min,
        )  # fmt: skip
        v3 = vol.voxel_m**3
        return [
            {
                "target_m2": float(row[0]),
                "frontier_m2": float(row[1]),
                "unknown_m3": float(row[2]) * v3,
                "known_rays": float(row[3]),
                "frontier_prior": float(self.frontier_prior),
            }
            for row in out
        ]

    def score(self, terms: dict[str, float]) -> float:
        """The weighted predicted new area [m²]."""
        p = self.params
        prior = terms.get("frontier_prior", 1.0)
        return (
            p.weight_target * terms["target_m2"] + p.weight_frontier * prior * terms["frontier_m2"]
        )

    @property
    def tree(self) -> cKDTree | None:
        """k-d tree of the observed surface points (None without points), built on first use."""
        if self._tree is None and len(self._surface_points):
            self._tree = cKDTree(self._surface_points)
        return self._tree

    def clearance_m(self, T_from: np.ndarray, cand: Candidate, n_path: int = 8) -> float:
        """Smallest distance of the candidate camera and its path to observed surface [m].

        The first few candidates (usually the first is the goal) are measured point by point
        against every surface point; the k-d tree is built only when more are asked for. Both
        give the same distance to the last bit.
        """
        if not len(self._surface_points):
            return float("inf")
        a, b = T_from[:3, 3], cand.T_world_camera[:3, 3]
        n_path = max(n_path, math.ceil(abs(cand.angle_rad) / _PATH_STEP_RAD))
        s = np.linspace(0.0, 1.0, n_path + 1)[:, None]
        straight = a + s * (b - a)
        # The arc about the pivot that a pure rotation sweeps (then the slide along the ray).
        arc = _arc_points(cand.axis_world, s[1:-1, 0] * cand.angle_rad, a, cand.pivot_world_m)
        pts = np.concatenate([straight, arc.reshape(-1, 3)])
        self._clearance_calls += 1
        if self._tree is None and self._clearance_calls <= _BRUTE_CLEARANCE_CALLS:
            return float(kernels.nearest_distance_m(pts, self._surface_points))
        tree = self.tree
        assert tree is not None
        d, _ = tree.query(pts)
        return float(np.min(d))


def _arc_points(
    axis: np.ndarray, angles_rad: np.ndarray, start_m: np.ndarray, pivot_m: np.ndarray
) -> np.ndarray:
    """(A, 3) ``start_m`` rotated about the axis through ``pivot_m`` by each angle.

    Each rotation is :func:`~plantnbv.common.geometry.rotation_about_axis`'s Rodrigues matrix
    (the same operations), with the axis' cross-product matrix made once for all angles.
    """
    if not len(angles_rad):
        return np.zeros((0, 3))
    first = rotation_about_axis(axis, float(angles_rad[0]))  # checks and normalises the axis
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    Kx = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    KK = Kx @ Kx
    eye = np.eye(3)
    rel = start_m - pivot_m
    out = [first @ rel + pivot_m]
    for t in angles_rad[1:]:
        out.append((eye + np.sin(t) * Kx + (1.0 - np.cos(t)) * KK) @ rel + pivot_m)
    return np.array(out)


def choose_scored(
    regions: list[JumpRegion],
    T_world_camera: np.ndarray,
    scorer: ViewScorer,
    params: NBVParams,
    reachable: Callable[[np.ndarray, np.ndarray], object] | None = None,
    max_queries: int | None = None,
    leaves_by_id: dict | None = None,
    served_before: Collection[int] = (),
    extra_regions: Sequence[JumpRegion] = (),
) -> tuple[Candidate | None, list[str], int]:
    """The best predicted candidate over the regions that is safe and reachable.

    Args:
        regions: the regions to serve (camera frame), in priority order; the first
            ``score_max_regions`` are scored.
        T_world_camera: current camera pose.
        scorer: the predictor.
        params: NBV parameters.
        reachable: ``reachable(T_world_camera, pivot_world_m)`` (bool or a reply with
            ``.reachable``); None: every pose is reachable.
        max_queries: at most this many reachability queries (best candidates first; None:
            ``params.reach_max_queries``).
        leaves_by_id: the frame's leaves by label (for the occluded leaf's plane).
        served_before: indices (into ``regions``) of regions whose pivot or leaf was aimed at
            before (:func:`region_candidates`).
        extra_regions: scored after the first ``score_max_regions`` of ``regions`` (a
            :func:`coverage_region`, whose candidates compete with the regions' on one score).

    Returns:
        (best candidate or None, notes on refusals, number of candidates scored).
    """
    notes: list[str] = []
    R_wc, t_wc = T_world_camera[:3, :3], T_world_camera[:3, 3]
    # Coarse to fine: every direction (axis, sign) at the largest angle from the start distance,
    # then the other angles and distances of the best ``score_refine`` directions. A direction's
    # candidates are (row, distance) pairs of its region's moves; poses are made only for the
    # candidates scored.
    groups: list[tuple[_RegionMoves, np.ndarray, list[tuple[int, int]]]] = []
    served = set(served_before)
    scored_regions = [
        (region, i in served) for i, region in enumerate(regions[: params.score_max_regions])
    ] + [(region, False) for region in extra_regions]
    for region, aimed_before in scored_regions:
        mask = scorer.region_mask(region, T_world_camera, leaves_by_id)
        framing = None
        if region.kind == COVERAGE and params.coverage_family == "sphere":
            framing = scorer.framing_distance_m(R_wc @ region.median_point_m + t_wc)
        moves = _region_moves(region, T_world_camera, params, aimed_before, framing)
        # The axes differ by more than 8° (candidate_axes), so a direction is (axis, sign).
        by_dir: dict[tuple[int, float], list[tuple[int, int]]] = {}
        for i in range(len(moves.thetas)):
            key = (i // moves.n_thetas, float(np.sign(moves.thetas[i])))
            by_dir.setdefault(key, []).extend((i, j) for j in range(len(moves.dists)))
        groups += [(moves, mask, cs) for cs in by_dir.values()]
    big_rad = float(np.radians(max(params.score_angles_deg)))

    def scored_batch(
        items: list[tuple[_RegionMoves, np.ndarray, int, int, np.ndarray]], cells: int
    ) -> list[dict[str, float]]:
        return scorer.predict_many([T for *_, T in items], [m for _, m, *_ in items], cells)

    leads = []
    for moves, mask, cs in groups:
        i, j = next(
            (
                (i, j)
                for i, j in cs
                if moves.dist_m - moves.dists[j] == 0.0
                and abs(abs(float(moves.thetas[i])) - big_rad) < 1e-9
            ),
            cs[0],
        )
        leads.append((moves, mask, i, j, moves.pose(i, j)))
    # Every direction on a coarse ray grid, then every variant of the best directions on the
    # full grid; the coarse rest stay as fallbacks for refused candidates.
    coarse_terms = scored_batch(leads, params.score_coarse_rays)
    coarse_scores = [scorer.score(t) for t in coarse_terms]
    best_dirs = sorted(range(len(groups)), key=lambda g: -coarse_scores[g])[: params.score_refine]
    # A lead scored on the same grid is not cast again (a pose's terms depend on it alone).
    same_grid = params.score_coarse_rays == params.score_rays
    fine_items: list[tuple[_RegionMoves, np.ndarray, int, int, np.ndarray]] = []
    fine_terms: list[dict[str, float] | None] = []
    for g in best_dirs:
        moves, mask, cs = groups[g]
        for i, j in cs:
            if same_grid and (i, j) == leads[g][2:4]:
                fine_items.append(leads[g])
                fine_terms.append(dict(coarse_terms[g]))
            else:
                fine_items.append((moves, mask, i, j, moves.pose(i, j)))
                fine_terms.append(None)
    todo = [k for k, t in enumerate(fine_terms) if t is None]
    new_terms = scored_batch([fine_items[k] for k in todo], params.score_rays)
    for k, new in zip(todo, new_terms, strict=True):
        fine_terms[k] = new
    fine = []
    for (moves, _, i, j, T), terms in zip(fine_items, fine_terms, strict=True):
        assert terms is not None
        fine.append(moves.candidate(i, j, T, scorer.score(terms), terms))
    chosen = set(best_dirs)
    rest = [
        moves.candidate(i, j, T, coarse_scores[g], coarse_terms[g])
        for g, (moves, _, i, j, T) in enumerate(leads)
        if g not in chosen
    ]
    for batch in (fine, rest):  # fallbacks after every other candidate, then by score
        batch.sort(key=lambda c: (c.fallback, -c.score))
    scored = fine + rest
    if max_queries is None:
        max_queries = params.reach_max_queries
    queries = 0
    refused_clearance = 0
    refused: list[np.ndarray] = []  # view-sphere directions (from the pivot) the arm refused
    cos_near = math.cos(math.radians(params.refused_neighbour_deg))
    deferred: list[Candidate] = []
    for c, first_pass in _query_order(scored, deferred):
        u = None
        if c.region.kind == COVERAGE and params.refused_neighbour_deg > 0.0:
            u = c.T_world_camera[:3, 3] - c.pivot_world_m
            u = u / math.sqrt(float(u @ u))
            if first_pass and any(float(u @ r) > cos_near for r in refused):
                deferred.append(c)
                continue
        clear = scorer.clearance_m(T_world_camera, c)
        if clear < params.clearance_m:
            refused_clearance += 1
            continue
        c.terms["clearance_m"] = clear
        if reachable is not None:
            if queries >= max_queries:
                notes.append(f"stopped after {queries} reachability queries")
                break
            queries += 1
            try:
                ok, why = _as_bool(reachable(c.T_world_camera, c.pivot_world_m))
            except Exception as exc:  # noqa: BLE001 - the bridge may fail in any way
                ok, why = False, f"reachability query failed: {exc}"
            if not ok:
                notes.append(f"{c.region.kind} {c.label}: {why}")
                if u is not None:
                    refused.append(u)
                continue
        if refused_clearance:
            notes.append(
                f"{refused_clearance} better candidates within {params.clearance_m * 100:.0f} cm "
                "of observed surface"
            )
        return c, notes, len(scored)
    if refused_clearance:
        notes.append(
            f"{refused_clearance} candidates within {params.clearance_m * 100:.0f} cm "
            "of observed surface"
        )
    return None, notes, len(scored)


def _query_order(scored: list[Candidate], deferred: list[Candidate]):
    """``(candidate, True)`` in ``scored``'s order, then ``(candidate, False)`` for those the
    caller deferred meanwhile (only in the first pass), in the order they were deferred."""
    for c in scored:
        yield c, True
    for c in deferred:
        yield c, False


def coverage_region(points_camera_m: np.ndarray) -> JumpRegion | None:
    """A pseudo-region of kind ``coverage`` about the middle of the observed plant.

    Its pivot is the component-wise median of the frame's surface points (camera frame), its
    plane faces the camera, it has no jump-edge points and no far side: the candidates about it
    are the ring of axes ⟂ the view ray (:func:`region_candidates`). None without points.
    """
    pts = np.asarray(points_camera_m, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 10:
        return None
    m = np.median(pts, axis=0)
    mhat = m / np.linalg.norm(m)
    return JumpRegion(
        COVERAGE, 0, np.zeros((0, 2), np.int64), np.zeros((0, 3)), m, (), -mhat, np.zeros(3)
    )


def choose_coverage(
    T_world_camera: np.ndarray,
    scorer: ViewScorer,
    params: NBVParams,
    points_camera_m: np.ndarray,
    reachable: Callable[[np.ndarray, np.ndarray], object] | None = None,
    max_queries: int | None = None,
) -> tuple[Candidate | None, list[str], int]:
    """The best predicted coverage view when no jump-edge region is left to serve.

    A user monitoring a plant wants the rest of it seen even when no occlusion or ambiguity
    remains in the view: the candidates are rotations about the middle of the observed plant
    (:func:`coverage_region`), scored by their frontier term alone (new plant surface), refused
    on clearance and reachability as every candidate. The paper's rules (``paper45``,
    ``incr10``) keep their stop rule: this is for the scored strategy only.

    Returns:
        As :func:`choose_scored`; the candidate's region has kind ``coverage``.
    """
    region = coverage_region(points_camera_m)
    if region is None:
        return None, ["no observed plant points for a coverage view"], 0
    best, notes, n = choose_scored(
        [region], T_world_camera, scorer, params, reachable, max_queries=max_queries
    )
    if best is not None and not best.score > 0.0:
        return None, [*notes, "no coverage view predicts new surface"], n
    return best, notes, n
