"""The segmentation's region growing and the regions' pixel classification as whole-image
NumPy/OpenCV passes.

The planner runs both as compiled loops (:func:`plantnbv.planner.kernels.grow_regions`,
:func:`plantnbv.planner.kernels.classify_jump_pixels`); these vectorised versions (the planner's
own before the kernels) state the same arithmetic another way (OpenCV's erosion for the windows,
its connected components for the graph; all eight line searches advancing together), so the
tests can hold the kernels to them.
"""

from __future__ import annotations

import cv2
import numpy as np


def grow_regions(zs, usable, rx, ry, step, cos_thr, dist_max, seed_min):
    """(labels int32, (nx, ny, nz) float32, has_n) as the kernel computes them."""
    H, W = zs.shape
    s = step
    Xs, Ys = zs * rx.astype(np.float32), zs * ry.astype(np.float32)
    n = [np.full((H, W), np.nan, np.float32) for _ in range(3)]
    c = (slice(s, H - s), slice(s, W - s))
    du = [A[s : H - s, 2 * s :] - A[s : H - s, : W - 2 * s] for A in (Xs, Ys, zs)]
    dv = [A[2 * s :, s : W - s] - A[: H - 2 * s, s : W - s] for A in (Xs, Ys, zs)]
    cx = dv[1] * du[2] - dv[2] * du[1]
    cy = dv[2] * du[0] - dv[0] * du[2]
    cz = dv[0] * du[1] - dv[1] * du[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / np.sqrt(cx * cx + cy * cy + cz * cz)
        sign = np.where(cx * Xs[c] + cy * Ys[c] + cz * zs[c] > 0, -inv, inv)
    for a, v in zip(n, (cx, cy, cz), strict=True):
        a[c] = v * sign
    k = np.ones((2 * s + 1, 2 * s + 1), np.uint8)
    window = cv2.erode(usable.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    has_n = (window > 0) & np.isfinite(n[0])
    nx, ny, nz = n
    grid = np.zeros((2 * H - 1, 2 * W - 1), np.uint8)
    grid[::2, ::2] = has_n
    with np.errstate(invalid="ignore"):
        for axis in (1, 0):
            a = (slice(None), slice(0, W - 1)) if axis == 1 else (slice(0, H - 1), slice(None))
            b = (slice(None), slice(1, W)) if axis == 1 else (slice(1, H), slice(None))
            dx, dy, dz = Xs[b] - Xs[a], Ys[b] - Ys[a], zs[b] - zs[a]
            ok = has_n[a] & has_n[b]
            ok &= nx[a] * nx[b] + ny[a] * ny[b] + nz[a] * nz[b] >= np.float64(cos_thr)
            ok &= np.abs(nx[a] * dx + ny[a] * dy + nz[a] * dz) <= dist_max
            ok &= np.abs(nx[b] * dx + ny[b] * dy + nz[b] * dz) <= dist_max
            if axis == 1:
                grid[::2, 1::2] = ok
            else:
                grid[1::2, ::2] = ok
    n_comp, lab2 = cv2.connectedComponents(grid, connectivity=4, ltype=cv2.CV_32S)
    comp = lab2[::2, ::2]
    sizes = np.bincount(comp.ravel(), minlength=n_comp)
    sizes[0] = 0
    big = np.flatnonzero(sizes >= seed_min)
    lut = np.zeros(n_comp, np.int32)
    lut[big] = np.arange(1, len(big) + 1)
    return lut[comp], (nx, ny, nz), has_n


LINES = ((0, 1), (1, 0), (1, 1), (1, -1))


def classify_pixels(
    labels: np.ndarray, jump: np.ndarray, window_px: int, ys=None, xs=None, transparent=None
):
    """``regions.classify_pixels`` (same arguments and returns), all searches at once."""
    if ys is None:
        ys, xs = np.nonzero(jump)
    w = window_px
    lab = np.pad(labels.astype(np.int32), w, mode="constant", constant_values=-1)
    walk = jump.astype(bool) if transparent is None else (jump.astype(bool) | transparent)
    jp = np.pad(walk, w, mode="constant", constant_values=True)
    # A pixel that a search can stop at: not walked over, inside the image. The searches run on
    # flat indices of the padded images and only for the pixels still searching.
    lab_f = lab.ravel()
    stop_f = ~jp.ravel() & (lab_f >= 0)
    Wp = lab.shape[1]
    base = (ys + w) * Wp + (xs + w)
    n = len(ys)
    # All eight searches (four lines, two directions each) advance together.
    steps = np.array([sg * (dy * Wp + dx) for dy, dx in LINES for sg in (1, -1)])
    hit = np.full(len(steps) * n, -1, np.int32)
    at = (base[None, :] + steps[:, None]).ravel()
    pend = np.arange(len(at))
    step_of = np.repeat(steps, n)
    for k in range(w):
        if k:
            at += step_of
        stop = stop_f[at]
        hit[pend[stop]] = lab_f[at[stop]]
        keep = ~stop
        pend, at, step_of = pend[keep], at[keep], step_of[keep]
        if len(pend) == 0:
            break
    hit = hit.reshape(len(LINES), 2, n)
    h1, h2 = hit[:, 0], hit[:, 1]
    cols = np.arange(n)
    # The first line (in LINES order) that shows a condition gives its leaf (pair).
    t = (h1 > 0) & (h2 > 0) & (h1 != h2)
    first = np.argmax(t, axis=0)
    two = t.any(axis=0)
    pa = np.where(two, np.minimum(h1, h2)[first, cols], 0).astype(np.int32)
    pb = np.where(two, np.maximum(h1, h2)[first, cols], 0).astype(np.int32)
    sm = (h1 > 0) & (h1 == h2)
    same = sm.any(axis=0)
    same_leaf = h1[np.argmax(sm, axis=0), cols]
    e = ((h1 > 0) & (h2 == 0)) | ((h1 == 0) & (h2 > 0))
    edge = e.any(axis=0)
    edge_leaf = np.maximum(h1, h2)[np.argmax(e, axis=0), cols]
    kind = np.zeros(n, np.int8)
    amb = ~two & same & ~edge
    out = ~two & ~amb & edge
    kind[two] = 1
    kind[amb] = 2
    kind[out] = 3
    pa[amb] = pb[amb] = same_leaf[amb]
    pa[out] = pb[out] = edge_leaf[out]
    return ys, xs, kind, pa, pb


def _median(x: np.ndarray) -> float:
    k = (len(x) - 1) // 2
    return float(np.partition(x, k)[k])


def _inverse_depth_plane(pts: np.ndarray):
    w = 1.0 / pts[:, 2]
    A = pts * w[:, None]  # (x/z, y/z, 1)
    keep = None
    for _ in range(2):
        Ak, wk = (A, w) if keep is None else (A[keep], w[keep])
        AtA = Ak.T @ Ak
        try:
            inv = np.linalg.inv(AtA)
        except np.linalg.LinAlgError:
            return np.zeros(3), np.full((3, 3), np.inf), np.inf, len(wk)
        coef = inv @ (Ak.T @ wk)
        res = w - A @ coef
        rk = res if keep is None else res[keep]
        med = _median(rk)
        sigma = 1.4826 * _median(np.abs(rk - med))
        new = np.abs(res - med) <= 3.0 * max(sigma, 1e-12)
        if keep is not None or new.all() or new.sum() < 10:
            break
        keep = new
    return coef, inv, sigma, len(w) if keep is None else int(keep.sum())


def curtain_step(pts_a, pts_b, curtain_rays, max_side=300):
    """``(step_m, noise_m, z_score, n_a, n_b, angle_deg)`` or None, as
    :func:`plantnbv.planner.segmentation.curtain_step` (whose docstring states the method), in
    whole-array NumPy with LAPACK's inverse."""
    pts_a = pts_a[np.all(np.isfinite(pts_a), axis=1) & (pts_a[:, 2] > 0)]
    pts_b = pts_b[np.all(np.isfinite(pts_b), axis=1) & (pts_b[:, 2] > 0)]
    if len(pts_a) < 10 or len(pts_b) < 10 or len(curtain_rays) == 0:
        return None
    pts_a = pts_a[:: max(1, len(pts_a) // max_side)]
    pts_b = pts_b[:: max(1, len(pts_b) // max_side)]
    ca, inv_a, sa, na = _inverse_depth_plane(pts_a)
    cb, inv_b, sb, nb = _inverse_depth_plane(pts_b)
    r = curtain_rays / curtain_rays[:, 2:3]
    wa, wb = r @ ca, r @ cb
    noise_w = max(sa, sb)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        za, zb = 1.0 / wa, 1.0 / wb
        zc = 0.5 * (za + zb)
        var_a = sa**2 * np.einsum("ij,jk,ik->i", r, inv_a, r)
        var_b = sb**2 * np.einsum("ij,jk,ik->i", r, inv_b, r)
        dz = np.abs(za - zb)
        t = dz / (zc**2 * np.sqrt(noise_w**2 + var_a + var_b))
    good = np.isfinite(t) & (wa > 0) & (wb > 0)
    if not good.any():
        return None
    cos = abs(float(ca @ cb)) / max(float(np.linalg.norm(ca) * np.linalg.norm(cb)), 1e-300)
    return (
        _median(dz[good]),
        float(noise_w * _median(zc[good] ** 2)),
        _median(t[good]),
        na,
        nb,
        float(np.degrees(np.arccos(min(cos, 1.0)))),
    )


def smooth_depth(depth, usable, sigma_px):
    """The normalized-convolution smoothing as NumPy passes around OpenCV's filter (the
    planner's own before :func:`plantnbv.planner.kernels.masked_depth32` and
    :func:`plantnbv.planner.kernels.normalized_depth`)."""
    r = max(int(np.ceil(2.0 * sigma_px)), 1)
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    w = (w / w.sum()).astype(np.float32)
    den = usable.astype(np.float32)
    num = np.where(usable, depth, 0.0).astype(np.float32)
    num = cv2.sepFilter2D(num, -1, w, w, borderType=cv2.BORDER_CONSTANT)
    den = cv2.sepFilter2D(den, -1, w, w, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        zs = num / den
    zs[~(usable & (den > 1e-6))] = np.nan
    return zs


def apply_merge(labels, rep, mom, min_pixels):
    """Relabelling by a merge map and dropping the small merged regions, as NumPy calls (the
    planner's own before :func:`plantnbv.planner.kernels.apply_merge`)."""
    lab = rep[labels].astype(np.int32)
    merged = np.zeros_like(mom)
    np.add.at(merged, rep, mom)
    small = merged[:, 0] < min_pixels
    small[0] = False
    lab[small[lab]] = 0
    merged[small] = 0.0
    return lab, merged


def frame_outputs(labels, keep, normals, r0, c0, H, W):
    """Full-frame uint16 labels (``keep[i]`` → ``i + 1``) and float64 normals from a crop's, as
    NumPy calls (the planner's own before :func:`plantnbv.planner.kernels.frame_outputs`)."""
    lut = np.zeros(int(labels.max()) + 1, dtype=np.uint16)
    lut[keep] = np.arange(1, len(keep) + 1, dtype=np.uint16)
    out = np.zeros((H, W), np.uint16)
    nrm = np.full((H, W, 3), np.nan)
    h, w = labels.shape
    out[r0 : r0 + h, c0 : c0 + w] = lut[labels]
    nrm[r0 : r0 + h, c0 : c0 + w] = normals
    return out, nrm
