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
solid angle of a grid cell, so the terms are areas [m²] and the score
``weight_target · target + weight_frontier · frontier`` is the predicted new surface area.
``unknown_m3`` is the volume of the distinct target / shadow voxels met.

A candidate is refused when its camera centre, or a point of its straight path from the current
camera (or of the arc about the pivot), comes within ``clearance_m`` of observed surface
(occupied voxels and the frame's surface points, a k-d tree), or when the arm bridge says it is
unreachable; the best remaining candidate is the goal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from plantnbv.common.geometry import rotation_about_axis
from plantnbv.planner.config import NBVParams
from plantnbv.planner.nbv import NBVGoalPose, _as_bool
from plantnbv.planner.regions import JumpRegion
from plantnbv.planner.volume import OCCUPIED, UNKNOWN, OccupancyVolume


@dataclass(frozen=True, eq=False)
class Candidate(NBVGoalPose):
    """A candidate goal (:class:`~plantnbv.planner.nbv.NBVGoalPose`) and its prediction.

    Attributes:
        score: predicted new surface area [m²] (NaN before scoring).
        terms: the score's terms.
    """

    score: float = float("nan")
    terms: dict[str, float] = field(default_factory=dict)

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
        na = np.linalg.norm(a)
        if na < 1e-6:
            return
        a = a / na
        # Both signs are tried, so an axis and its opposite are the same candidate set.
        if all(abs(a @ b) < np.cos(np.radians(8.0)) for b, _ in out):
            out.append((a, rule))

    add(np.cross(region.normal, mhat), "paper")
    if np.linalg.norm(region.far_direction) > 0.5:
        add(np.cross(-mhat, region.far_direction), "far_side")
    base = out[0][0] if out else None
    if base is None:
        x = np.array([1.0, 0.0, 0.0]) - mhat[0] * mhat
        base = x / np.linalg.norm(x)
    other = np.cross(mhat, base)
    for k in range(n_ring):
        phi = np.pi * k / max(n_ring, 1)  # axes over a half turn: signs cover the other half
        add(np.cos(phi) * base + np.sin(phi) * other, "ring")
    return out


def region_candidates(
    region: JumpRegion, T_world_camera: np.ndarray, params: NBVParams
) -> list[Candidate]:
    """Every candidate pose for one region (unscored)."""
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
    out: list[Candidate] = []
    for axis, rule in candidate_axes(region, params.score_ring_axes):
        for ang in params.score_angles_deg:
            for s in (1.0, -1.0):
                theta = s * np.radians(ang)
                Rm = rotation_about_axis(axis, theta)
                T_cg = np.eye(4)
                T_cg[:3, :3] = Rm
                T_cg[:3, 3] = m - Rm @ m
                T_rot = T_world_camera @ T_cg
                for d in dists:
                    T = T_rot
                    shift = dist - d
                    if shift != 0.0:
                        Tz = np.eye(4)
                        Tz[:3, 3] = shift * mhat
                        T = T_rot @ Tz
                    out.append(
                        Candidate(T, R_wc @ axis, float(theta), pivot_w, rule, float(shift), region)
                    )
    return out


class ViewScorer:
    """Predicts what candidate views would see, from one volume state.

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
        ids = volume.boundary_voxels(st)
        centers = volume.voxel_centers()[ids].astype(np.float64)
        state = st[ids]
        occ = volume.occupied_centers()
        pts = [occ]
        if surface_points_world_m is not None and len(surface_points_world_m):
            pts.append(np.asarray(surface_points_world_m, dtype=np.float64).reshape(-1, 3))
        allpts = np.concatenate(pts)
        self.tree = cKDTree(allpts) if len(allpts) else None
        # Unknown space far from every observed surface is taken as empty (the plant continues
        # near what was seen): it neither occludes nor counts. What stays is the z-buffer set.
        keep = state == OCCUPIED
        unknown = state == UNKNOWN
        if len(occ) and unknown.any():
            d, _ = cKDTree(occ).query(
                centers[unknown], distance_upper_bound=params.frontier_radius_m
            )
            keep[np.flatnonzero(unknown)[np.isfinite(d)]] = True
        self.ids, self.centers, self.state = ids[keep], centers[keep], state[keep]
        self.centers32 = self.centers.astype(np.float32)
        self.frontier = self.state == UNKNOWN
        # The first unknown layer the current view itself meets is no gain for any view (the
        # thin skin behind measured surfaces, and what the current view already looked into).
        self.looked = volume.looked[self.ids].copy()
        n = params.score_rays
        # Solid angle of one cell of the ray grid, at the image centre [sr].
        self.cell_sr = (self.width / n / self.K[0, 0]) * (self.height / n / self.K[1, 1])
        self.n_voxels = len(self.ids)

    def mark_looked(self, T_world_camera: np.ndarray, cells: int) -> int:
        """Mark the unknown voxels a view meets first (on a ``cells``-grid) as looked into.

        Returns:
            How many voxels were marked.
        """
        winner, _ = self.volume.first_seen(
            T_world_camera, self.K, self.distortion, self.height, self.width, cells, self.ids,
            self.centers32, min_range_m=self.params.min_range_m,
        )  # fmt: skip
        pos = winner[winner >= 0]
        new = (self.state[pos] == UNKNOWN) & ~self.looked[pos]
        self.looked[pos[new]] = True
        self.volume.looked[self.ids[pos[new]]] = True
        return int(new.sum())

    # -- per region ----------------------------------------------------------------------------

    def region_mask(
        self, region: JumpRegion, T_world_camera: np.ndarray, leaves_by_id: dict | None = None
    ) -> np.ndarray:
        """Boundary voxels that are unknown target space of ``region`` (bool per voxel).

        Args:
            region: the region (camera frame).
            T_world_camera: the current pose.
            leaves_by_id: the frame's leaves by label (camera frame); gives the occluded leaf's
                plane for an occlusion (default: the region's own plane).
        """
        p = self.params
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        unknown = self.state == UNKNOWN
        pivot = R @ region.median_point_m + t
        c = self.centers
        near = np.linalg.norm(c - pivot, axis=1) <= p.target_radius_m
        mask = np.zeros(len(c), bool)
        # The target leaf's plane patch: the occluded leaf (occlusion) or the merged plane.
        plane_normal, plane_point = self._target_plane(region, leaves_by_id or {})
        if plane_normal is not None:
            n_w = R @ plane_normal
            d = np.abs((c - (R @ plane_point + t)) @ n_w)
            mask |= near & (d <= p.target_plane_tol_m)
        # The curtain's shadow: behind each mixed point along its ray.
        pts = region.points_m
        if len(pts):
            step = self.volume.voxel_m
            depths = np.arange(0.0, p.shadow_depth_m + 1e-9, step)
            rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
            sh = (pts[:, None, :] + depths[None, :, None] * rays[:, None, :]).reshape(-1, 3)
            tree = cKDTree(sh @ R.T + t)
            dd, _ = tree.query(c[unknown & near], distance_upper_bound=step)
            idx = np.flatnonzero(unknown & near)
            mask[idx[np.isfinite(dd)]] = True
        return mask & unknown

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

    def predict(self, T_world_camera: np.ndarray, target_mask: np.ndarray) -> dict[str, float]:
        """Predicted terms of one camera pose (see the module docstring)."""
        p = self.params
        winner, rng = self.volume.first_seen(
            T_world_camera,
            self.K,
            self.distortion,
            self.height,
            self.width,
            p.score_rays,
            self.ids,
            self.centers32,
            min_range_m=p.min_range_m,
        )
        met = winner >= 0
        pos = winner[met]
        rr = rng[met]
        st = self.state[pos]
        seen = (st == UNKNOWN) & ~self.looked[pos] & (rr <= p.max_range_m)
        area = rr * rr * self.cell_sr
        tgt = seen & target_mask[pos]
        fr = seen & ~tgt & self.frontier[pos]
        uniq = np.unique(pos[tgt])
        target_m2 = float(area[tgt].sum())
        frontier_m2 = float(area[fr].sum())
        return {
            "target_m2": target_m2,
            "frontier_m2": frontier_m2,
            "unknown_m3": float(len(uniq)) * self.volume.voxel_m**3,
            "known_rays": float(((st == OCCUPIED) & (rr <= p.max_range_m)).sum()),
        }

    def score(self, terms: dict[str, float]) -> float:
        """The weighted predicted new area [m²]."""
        p = self.params
        return p.weight_target * terms["target_m2"] + p.weight_frontier * terms["frontier_m2"]

    def clearance_m(self, T_from: np.ndarray, cand: Candidate, n_path: int = 8) -> float:
        """Smallest distance of the candidate camera and its path to observed surface [m]."""
        if self.tree is None:
            return float("inf")
        a, b = T_from[:3, 3], cand.T_world_camera[:3, 3]
        s = np.linspace(0.0, 1.0, n_path + 1)[:, None]
        straight = a + s * (b - a)
        # The arc about the pivot that a pure rotation sweeps (then the slide along the ray).
        arc = []
        for f in s[1:-1, 0]:
            Rm = rotation_about_axis(cand.axis_world, f * cand.angle_rad)
            arc.append(Rm @ (a - cand.pivot_world_m) + cand.pivot_world_m)
        pts = np.concatenate([straight, np.array(arc).reshape(-1, 3)])
        d, _ = self.tree.query(pts)
        return float(np.min(d))


def choose_scored(
    regions: list[JumpRegion],
    T_world_camera: np.ndarray,
    scorer: ViewScorer,
    params: NBVParams,
    reachable: Callable[[np.ndarray, np.ndarray], object] | None = None,
    max_queries: int = 12,
    leaves_by_id: dict | None = None,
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
        max_queries: at most this many reachability queries (best candidates first).
        leaves_by_id: the frame's leaves by label (for the occluded leaf's plane).

    Returns:
        (best candidate or None, notes on refusals, number of candidates scored).
    """
    notes: list[str] = []
    # Coarse to fine: every direction (axis, sign) at the largest angle from the start distance,
    # then the other angles and distances of the best ``score_refine`` directions.
    groups: list[tuple[JumpRegion, np.ndarray, list[Candidate]]] = []
    for region in regions[: params.score_max_regions]:
        mask = scorer.region_mask(region, T_world_camera, leaves_by_id)
        by_dir: dict[tuple[float, float, float, float], list[Candidate]] = {}
        for c in region_candidates(region, T_world_camera, params):
            key = (*np.round(c.axis_world, 6), float(np.sign(c.angle_rad)))
            by_dir.setdefault(key, []).append(c)
        groups += [(region, mask, cs) for cs in by_dir.values()]
    big_rad = float(np.radians(max(params.score_angles_deg)))

    def scored_copy(c: Candidate, mask: np.ndarray) -> Candidate:
        terms = scorer.predict(c.T_world_camera, mask)
        return replace(c, score=scorer.score(terms), terms=terms)

    first: list[tuple[Candidate, int]] = []
    for gi, (_, mask, cs) in enumerate(groups):
        lead = next(
            (c for c in cs if c.distance_shift_m == 0.0 and abs(abs(c.angle_rad) - big_rad) < 1e-9),
            cs[0],
        )
        first.append((scored_copy(lead, mask), gi))
    scored = [c for c, _ in first]
    for c, gi in sorted(first, key=lambda x: -x[0].score)[: params.score_refine]:
        _, mask, cs = groups[gi]
        scored += [scored_copy(o, mask) for o in cs if o.T_world_camera is not c.T_world_camera]
    scored.sort(key=lambda c: -c.score)
    queries = 0
    refused_clearance = 0
    for c in scored:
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
