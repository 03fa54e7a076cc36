"""The scorer's and the region finder's small steps written as NumPy calls.

The planner runs them as compiled loops (:mod:`plantnbv.planner.kernels`) or builds only the
candidates it scores (:func:`plantnbv.planner.scoring.choose_scored`); these versions (the
planner's own before) state the same arithmetic another way, so the tests can hold the planner to
them bit for bit.
"""

from __future__ import annotations

import cv2
import numpy as np

from plantnbv.planner.volume import FREE, OCCUPIED, UNKNOWN, OccupancyVolume


def states(vol: OccupancyVolume) -> np.ndarray:
    """:meth:`OccupancyVolume.states` as masked assignments."""
    s = np.full(vol.n_voxels, UNKNOWN, np.uint8)
    s[vol.observed] = FREE
    s[vol.observed & (vol.log_odds > 0)] = OCCUPIED
    return s


def occupied_centers(vol: OccupancyVolume) -> np.ndarray:
    """:meth:`OccupancyVolume.occupied_centers` from the flat ids."""
    return vol.centers(np.flatnonzero(vol.observed & (vol.log_odds > 0)))


def frontier_near(vol: OccupancyVolume, frontier: np.ndarray, point_m, radius_m: float):
    """Frontier voxels (ids, centres) within ``radius_m`` of a point: a cube, then a sphere."""
    lo = np.floor((point_m - radius_m - vol.origin_m) / vol.voxel_m).astype(int)
    hi = np.floor((point_m + radius_m - vol.origin_m) / vol.voxel_m).astype(int) + 1
    lo = np.clip(lo, 0, vol.shape)
    hi = np.clip(hi, 0, vol.shape)
    if np.any(hi <= lo):
        return np.zeros(0, np.int64), np.zeros((0, 3))
    sub = frontier.reshape(vol.shape)[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    i, j, k = np.nonzero(sub)
    ids = ((i + lo[0]) * vol.shape[1] + (j + lo[1])) * vol.shape[2] + (k + lo[2])
    c = vol.centers(ids)
    near = np.linalg.norm(c - point_m, axis=1) <= radius_m
    return ids[near], c[near]


def ring_points(labels, points_m, pix, w: int, leaf: int) -> np.ndarray:
    """The leaf's points within ``w`` pixels of the region's pixels (a dilated window)."""
    H, W = labels.shape
    r0, r1 = max(pix[:, 0].min() - w, 0), min(pix[:, 0].max() + w + 1, H)
    c0, c1 = max(pix[:, 1].min() - w, 0), min(pix[:, 1].max() + w + 1, W)
    m = np.zeros((r1 - r0, c1 - c0), np.uint8)
    m[pix[:, 0] - r0, pix[:, 1] - c0] = 1
    near = cv2.dilate(m, np.ones((3, 3), np.uint8), iterations=w).astype(bool)
    return points_m[r0:r1, c0:c1][near & (labels[r0:r1, c0:c1] == leaf)]


def unit_mean(pts: np.ndarray) -> np.ndarray:
    """Mean unit ray of points."""
    return (pts / np.linalg.norm(pts, axis=1, keepdims=True)).mean(0)


def ranked_candidates(regions, T_world_camera, scorer, params, leaves_by_id=None, served=()):
    """Every candidate of :func:`region_candidates` made, then ranked as ``choose_scored`` ranks.

    Directions are grouped by their rounded world axis and sign; each direction's lead (the
    largest angle at the start distance) is scored on the coarse grid, every candidate of the
    best ``score_refine`` directions on the full grid.

    Returns:
        The scored candidates in the order the clearance and reachability tests see them.
    """
    from dataclasses import replace

    from plantnbv.planner.scoring import region_candidates

    groups = []
    for i_region, region in enumerate(regions[: params.score_max_regions]):
        mask = scorer.region_mask(region, T_world_camera, leaves_by_id)
        by_dir: dict = {}
        for c in region_candidates(region, T_world_camera, params, i_region in served):
            key = (*np.round(c.axis_world, 6), float(np.sign(c.angle_rad)))
            by_dir.setdefault(key, []).append(c)
        groups += [(mask, cs) for cs in by_dir.values()]
    big = float(np.radians(max(params.score_angles_deg)))

    def scored(pairs, cells):
        poses, masks = [c.T_world_camera for c, _ in pairs], [m for _, m in pairs]
        terms = scorer.predict_many(poses, masks, cells)
        return [
            replace(c, score=scorer.score(t), terms=t)
            for (c, _), t in zip(pairs, terms, strict=True)
        ]

    leads = []
    for mask, cs in groups:
        lead = next(
            (c for c in cs if c.distance_shift_m == 0.0 and abs(abs(c.angle_rad) - big) < 1e-9),
            cs[0],
        )
        leads.append((lead, mask))
    coarse = scored(leads, params.score_coarse_rays)
    best = sorted(range(len(groups)), key=lambda i: -coarse[i].score)[: params.score_refine]
    fine = scored([(c, groups[i][0]) for i in best for c in groups[i][1]], params.score_rays)
    rest = [c for i, c in enumerate(coarse) if i not in set(best)]
    for batch in (fine, rest):
        batch.sort(key=lambda c: (c.fallback, -c.score))
    return fine + rest
