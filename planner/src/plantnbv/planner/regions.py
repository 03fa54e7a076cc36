"""Jump-edge regions of interest (paper Sec. 2.2–2.3; docs/planner.md, "Algorithm").

The jump-edge (mixed, flying) pixels are kept by the edge filter and are the NBV signal. They are
grouped into 8-connected clusters (after linking pixels less than ``link_gap_px`` apart, since
the filter flags a curtain with gaps); a cluster with at least ``min_points`` (the paper's 20) points
is a candidate. Each jump-edge pixel looks along the four image lines through it (row, column,
both diagonals), in both directions, for the first pixel that is not a jump edge within
``window_px``: a leaf label, or background (invalid or OUT_OF_BOX); unlabelled pixels inside the
box (leaf borders no plane took) are walked over like jump edges. Along one line it sees

- two *different* leaves on its two sides: it lies **between two planes** (occlusion),
- the *same* leaf on both sides: it lies **inside one plane** (ambiguity), unless some line
  sees that leaf against background,
- a leaf and background: it is on the leaf's **outline** (ignored).

The paper computes the NBV from "the jump-edge points that fulfill the condition" (Sec. 2.3),
so a region is the subset of a cluster's pixels with one condition and one leaf (pair); a cluster
may yield several regions (e.g. the part of an occluder's outline that runs over the occluded
leaf, and the part that runs over the background, which is dropped). For an occlusion the
occluding plane is the nearer one along the ray through the region's median point (paper,
footnote 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from plantnbv.planner import kernels
from plantnbv.planner.config import RegionParams
from plantnbv.planner.segmentation import JUMP_EDGE, OUT_OF_BOX, VALID, LeafPlane

OCCLUSION = "occlusion"
AMBIGUITY = "ambiguity"
OUTLINE = "outline"

_KERNEL_3 = np.ones((3, 3), np.uint8)


def _dilate(mask: np.ndarray, iterations: int) -> np.ndarray:
    """Binary dilation by the 3×3 square, ``iterations`` times (zero outside the image)."""
    return cv2.dilate(mask.view(np.uint8), _KERNEL_3, iterations=iterations).view(bool)


@dataclass(frozen=True, eq=False)
class JumpRegion:
    """A jump-edge region (camera frame).

    Attributes:
        kind: "occlusion", "ambiguity" or "outline".
        cluster: id of the 8-connected jump-edge cluster it belongs to (1..).
        pixels: (N, 2) int (row, col) of its jump-edge pixels.
        points_m: (N, 3) their 3-D points [m].
        median_point_m: component-wise median of ``points_m`` [m] (the paper's m).
        leaf_ids: occlusion: (occluding, occluded); ambiguity / outline: (leaf,).
        normal: unit normal of the occluding / containing plane, towards the camera.
        far_direction: unit vector ⟂ m̂ from the near side of the edge to its far side (the
            side whose surface lies deeper: the occluded leaf, or the deeper of two merged
            leaves); zeros when undetermined. Used by the "reveal" sign rule.
    """

    kind: str
    cluster: int
    pixels: np.ndarray
    points_m: np.ndarray
    median_point_m: np.ndarray
    leaf_ids: tuple[int, ...]
    normal: np.ndarray
    far_direction: np.ndarray

    @property
    def n_points(self) -> int:
        """Number of jump-edge points in the region."""
        return int(len(self.points_m))


def classify_pixels(
    labels: np.ndarray, jump: np.ndarray, window_px: int, ys=None, xs=None, transparent=None
):
    """Condition of jump-edge pixels and the leaf (pair) each refers to.

    Args:
        labels: (H, W) leaf labels.
        jump: (H, W) jump-edge mask (the pixels a search walks over).
        transparent: (H, W) further pixels a search walks over (unlabelled pixels inside the
            plant's box: border pixels no plane took); default none.
        window_px: search radius along each line [px].
        ys, xs: the pixels to classify (default: every jump-edge pixel).

    Returns:
        (ys, xs, kind, a, b): kind int8 per pixel: 0 none, 1 occlusion (between two leaves),
        2 ambiguity (inside one leaf), 3 outline; leaf ids ``a < b`` for occlusions, ``a == b``
        otherwise, 0 for none.
    """
    if ys is None:
        ys, xs = np.nonzero(jump)
    walk = jump.astype(bool) if transparent is None else (jump.astype(bool) | transparent)
    kind, pa, pb = kernels.classify_jump_pixels(
        np.ascontiguousarray(labels, dtype=np.int32), np.ascontiguousarray(walk),
        np.ascontiguousarray(ys, dtype=np.int64), np.ascontiguousarray(xs, dtype=np.int64),
        int(window_px),
    )  # fmt: skip
    return ys, xs, kind, pa, pb


def _plane_range(leaf: LeafPlane, mhat: np.ndarray) -> float:
    """Distance along the unit ray ``mhat`` at which it meets ``leaf``'s plane (inf if never)."""
    den = float(leaf.normal @ mhat)
    if abs(den) < 1e-6:
        return float(np.linalg.norm(leaf.centroid_m))
    t = -leaf.offset_m / den
    return t if t > 0 else float("inf")


def _perp_unit(v: np.ndarray, mhat: np.ndarray) -> np.ndarray:
    v = v - (v @ mhat) * mhat
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.zeros(3)


def find_regions(
    flags: np.ndarray,
    labels: np.ndarray,
    points_m: np.ndarray,
    leaves: list[LeafPlane],
    params: RegionParams | None = None,
    keep_outlines: bool = False,
) -> list[JumpRegion]:
    """Jump-edge regions of interest of one frame.

    Args:
        flags: (H, W) PixelFlag bitmask.
        labels: (H, W) leaf labels from :func:`plantnbv.planner.segmentation.segment_leaves`.
        points_m: (H, W, 3) camera-frame points (NaN where invalid).
        leaves: the leaves (``leaves[i].id == i + 1``).
        params: region parameters.
        keep_outlines: also return "outline" regions (for figures and statistics).

    Returns:
        Regions with at least ``min_points`` points, occlusions and ambiguities first, each
        group by decreasing size.
    """
    p = params or RegionParams()
    fl = np.asarray(flags)
    # A point is finite when the sum of its coordinates is (NaN and ±inf propagate).
    points_m = np.ascontiguousarray(points_m, dtype=np.float64)
    jump = ((fl & JUMP_EDGE) != 0) & kernels.finite_points(points_m)
    if p.exclude_out_of_box:
        jump &= (fl & OUT_OF_BOX) == 0
    if jump.sum() < p.min_points:
        return []
    eight = np.ones((3, 3), bool)
    if p.link_gap_px > 0:
        linked = _dilate(jump, p.link_gap_px)
        lab_linked, n_clusters = ndimage.label(linked, structure=eight)
        clusters = np.where(jump, lab_linked, 0)
    else:
        clusters, n_clusters = ndimage.label(jump, structure=eight)
    sizes = np.bincount(clusters.ravel(), minlength=n_clusters + 1)
    sizes[0] = 0
    good = sizes >= p.min_points
    if not good.any():
        return []
    jump_all = (np.asarray(flags) & JUMP_EDGE) != 0
    ys, xs = np.nonzero(good[clusters] & jump)
    background = ((fl & VALID) == 0) | ((fl & OUT_OF_BOX) != 0)
    transparent = (labels == 0) & ~background & ~jump_all
    ys, xs, k, a, b = classify_pixels(labels, jump_all, p.window_px, ys, xs, transparent)
    w = p.window_px
    keep = k > 0
    ys, xs = ys[keep], xs[keep]
    k, a, b = k[keep].astype(np.int64), a[keep].astype(np.int64), b[keep].astype(np.int64)
    cl = clusters[ys, xs].astype(np.int64)
    n_lab = len(leaves) + 1
    code = ((cl * 4 + k) * n_lab + a) * n_lab + b
    uniq, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    yx = np.stack([ys, xs], axis=1)
    regions: list[JumpRegion] = []
    by_id = {leaf.id: leaf for leaf in leaves}
    for j in np.flatnonzero(counts >= p.min_points):
        c = int(uniq[j])
        rb = c % n_lab
        c //= n_lab
        ra = c % n_lab
        c //= n_lab
        rk = c % 4
        rc = c // 4
        if rk == 3 and not keep_outlines:
            continue
        if ra not in by_id or rb not in by_id:
            continue
        pix = yx[inv == j]
        pts = points_m[pix[:, 0], pix[:, 1]]
        m = kernels.column_medians(pts)
        mhat = m / math.sqrt(m.dot(m))  # as np.linalg.norm
        if rk == 1:
            la, lb = by_id[ra], by_id[rb]
            front, back = (la, lb) if _plane_range(la, mhat) <= _plane_range(lb, mhat) else (lb, la)
            far = _side_direction(labels, points_m, pix, front.id, back.id, w, mhat)
            regions.append(
                JumpRegion(
                    OCCLUSION, rc, pix, pts, m, (front.id, back.id), front.normal.copy(), far
                )
            )
        else:
            leaf = by_id[ra]
            far = _step_direction(labels, points_m, pix, leaf, w, mhat) if rk == 2 else np.zeros(3)
            regions.append(
                JumpRegion(
                    AMBIGUITY if rk == 2 else OUTLINE,
                    rc,
                    pix,
                    pts,
                    m,
                    (leaf.id,),
                    leaf.normal.copy(),
                    far,
                )
            )
    order = {OCCLUSION: 0, AMBIGUITY: 0, OUTLINE: 1}
    regions.sort(key=lambda r: (order[r.kind], -r.n_points))
    return regions


def _side_direction(labels, points_m, pix, front_id, back_id, w, mhat) -> np.ndarray:
    """Unit direction ⟂ m̂ from the occluder's pixels next to the edge to the occluded leaf's."""
    rows, cols = np.ascontiguousarray(pix[:, 0]), np.ascontiguousarray(pix[:, 1])
    # Compare directions (unit rays), so that the depth difference does not dominate.
    f, n_f, b, n_b = kernels.ring_unit_means(labels, points_m, rows, cols, w, front_id, back_id)
    if n_f == 0 or n_b == 0:
        return np.zeros(3)
    return _perp_unit(b - f, mhat)


def _step_direction(labels, points_m, pix, leaf: LeafPlane, w, mhat) -> np.ndarray:
    """Unit direction ⟂ m̂ from the nearer to the deeper side of a step inside one plane.

    The leaf's pixels next to the region are split by their signed distance to the leaf's plane
    (positive = towards the camera): the deeper half is the far side.
    """
    rows, cols = np.ascontiguousarray(pix[:, 0]), np.ascontiguousarray(pix[:, 1])
    pts = kernels.ring_points(labels, points_m, rows, cols, w, leaf.id)
    if len(pts) < 4:
        return np.zeros(3)
    s = pts @ leaf.normal + leaf.offset_m
    med = np.median(s)
    hi, lo = pts[s > med], pts[s <= med]
    if len(hi) == 0 or len(lo) == 0:
        return np.zeros(3)
    hd = hi / np.linalg.norm(hi, axis=1, keepdims=True)
    ld = lo / np.linalg.norm(lo, axis=1, keepdims=True)
    return _perp_unit(ld.mean(0) - hd.mean(0), mhat)
