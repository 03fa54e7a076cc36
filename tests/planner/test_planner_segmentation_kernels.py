"""The segmentation's building blocks that its fast path relies on, against plain references."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from plantnbv.planner.segmentation import (
    _fill,
    _plane_of,
    _rms_about,
    meeting_pixels,
    planes_from_moments,
    smooth_depth,
    spread_labels,
)


def _moment_row(pts: np.ndarray) -> np.ndarray:
    x, y, z = pts.T
    return np.array(
        [len(x), x.sum(), y.sum(), z.sum(), x @ x, x @ y, x @ z, y @ y, y @ z, z @ z], float
    )


def _lapack_plane(m: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, float]:
    """The reference: LAPACK's eigen-decomposition of the row's covariance."""
    cnt = max(m[0], 1.0)
    c = m[1:4] / cnt
    s = np.array([[m[4], m[5], m[6]], [m[5], m[7], m[8]], [m[6], m[8], m[9]]]) / cnt
    w, v = np.linalg.eigh(s - np.outer(c, c))
    n = v[:, 0] if v[:, 0] @ c <= 0 else -v[:, 0]
    return n, float(-(n @ c)), c, float(np.sqrt(max(w[0], 0.0)))


def test_closed_form_plane_agrees_with_lapack_and_falls_back_when_degenerate():
    rng = np.random.default_rng(3)
    rows = []
    for _ in range(300):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        k = int(rng.integers(20, 800))
        noise = 10 ** rng.uniform(-5, -3)
        pts = (
            rng.uniform(-0.03, 0.03, (k, 1)) * u
            + rng.uniform(-0.01, 0.01, (k, 1)) * v
            + rng.normal(0.0, noise, (k, 1)) * n
            + [0.01, -0.02, 0.3]
        )
        rows.append(_moment_row(pts))
    # all points equal (zero covariance) and a line (double eigenvalue): LAPACK's answer
    degenerate = [np.tile([0.0, 0.0, 0.4], (10, 1)), np.outer(np.linspace(0, 0.1, 30), [1, 0, 0])]
    rows += [_moment_row(pts + [0, 0, 0.3]) for pts in degenerate]
    m = np.array(rows)
    bn, bd, bc, brms = planes_from_moments(m)
    for k, row in enumerate(m):
        ln, ld, lc, lrms = _lapack_plane(row)
        normal, offset, centroid, rms = _plane_of(row.tolist())
        for got_n, got_d, got_c, got_rms in ((normal, offset, centroid, rms),
                                             (bn[k], bd[k], bc[k], brms[k])):  # fmt: skip
            assert abs(np.linalg.norm(got_n) - 1.0) < 1e-12
            if k < 300:
                np.testing.assert_allclose(got_n, ln, atol=1e-7)
                assert abs(got_d - ld) < 1e-9
                assert abs(got_rms - lrms) <= 1e-6 * lrms
            else:  # degenerate: the fallback gives LAPACK's vector exactly
                np.testing.assert_array_equal(got_n, ln)
                assert got_rms < 1e-9
            np.testing.assert_allclose(got_c, lc, atol=1e-12)
        # the RMS about the region's own plane is its residual
        if k < 300:
            assert abs(_rms_about(row.tolist(), normal, offset) - rms) <= 1e-3 * rms + 1e-9


def test_spread_and_meeting_pixels_against_a_plain_loop():
    rng = np.random.default_rng(5)
    labels = np.zeros((40, 50), np.int32)
    labels[5:15, 5:20] = 1
    labels[5:15, 24:40] = 2  # 4 px from label 1
    labels[25:35, 5:45] = 3  # 10 px below both
    through = rng.random(labels.shape) > 0.1
    spread = spread_labels(labels, through, 3)
    # the reference: a geodesic growth by 3×3 maximum filters, 3 steps, through ``through``
    ref = labels.copy()
    for _ in range(3):
        grown = ndimage.maximum_filter(ref, 3, mode="constant", cval=0)
        take = through & (labels == 0) & (ref == 0) & (grown > 0)
        ref[take] = grown[take]
    np.testing.assert_array_equal(spread, ref)
    code, idx_p, idx_q = meeting_pixels(spread)
    L = int(spread.max()) + 1
    got = set(zip(code.tolist(), idx_p.tolist(), idx_q.tolist(), strict=True))
    want = set()
    H, W = spread.shape
    flat = spread.ravel()
    for i in range(H * W):
        y, x = divmod(i, W)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            if 0 <= y + dy < H and 0 <= x + dx < W:
                j = (y + dy) * W + x + dx
                a, b = int(flat[i]), int(flat[j])
                if a > 0 and b > 0 and a != b:
                    lo, hi = (i, j) if a < b else (j, i)
                    want.add((min(a, b) * L + max(a, b), lo, hi))
    assert got == want
    assert {c // L for c, _, _ in got} | {c % L for c, _, _ in got} == {1, 2}  # 3 is too far


def test_fill_takes_the_nearer_of_two_neighbouring_planes_within_the_distance():
    H, W = 12, 12
    X, Y = np.meshgrid(np.arange(W) * 0.001, np.arange(H) * 0.001)
    Z = np.full((H, W), 0.3)
    Z[:, 7:] = 0.3 + 0.002  # right half 2 mm deeper: its own plane
    lab = np.zeros((H, W), np.int32)
    lab[:, :5] = 1
    lab[:, 8:] = 2
    usable = np.ones((H, W), bool)
    usable[0, 5] = False  # not usable: stays empty
    rows = [np.vstack([X[lab == k], Y[lab == k], Z[lab == k]]).T for k in (1, 2)]
    mom = np.vstack([np.zeros(10), _moment_row(rows[0]), _moment_row(rows[1])])

    from plantnbv.planner.config import SegmentationParams

    out = _fill(lab, usable, X, Y, Z, SegmentationParams(fill_dist_m=0.001), mom)
    assert (out[1:, 5:7] == 1).all()  # columns 5, 6 lie on plane 1
    assert (out[:, 7] == 2).all()  # column 7 lies on plane 2, one ring from label 2
    assert out[0, 5] == 0
    assert (out[:, :5] == 1).all() and (out[:, 8:] == 2).all()  # labels stay


def test_smoothing_ignores_unusable_pixels():
    depth = np.full((20, 20), 0.5)
    depth[:, 10:] = 0.9
    usable = np.ones_like(depth, bool)
    usable[:, 10] = False
    usable[:, 11] = False
    zs = smooth_depth(depth, usable, 1.0)
    assert np.isnan(zs[:, 10:12]).all()
    # no smearing across the unusable band (the kernel reaches 2 px)
    np.testing.assert_allclose(zs[:, :10], 0.5, atol=1e-6)
    np.testing.assert_allclose(zs[:, 12:], 0.9, atol=1e-6)


def test_compiled_region_growing_agrees_with_the_vectorised_reference():
    """Normals, the edge test and the component numbering (raster order of the first pixel) of
    the compiled region growing, against OpenCV's erosion and connected components."""
    from planner_sim import sim_frame

    from helpers import segmentation_reference as ref
    from plantnbv.common.geometry import pixel_rays
    from plantnbv.planner import kernels

    for name, seed in (("plant", 4), ("occlusion", 1), ("random", 2)):
        _, _, r, fl = sim_frame(name, seed)
        depth = r.depth_m.astype(np.float64)
        usable = np.isfinite(depth) & ((fl & 1) != 0) & ((fl & 0b11110) == 0)
        rays = pixel_rays(r.K, r.distortion, *depth.shape)
        zs = smooth_depth(depth, usable, 1.0)
        rx, ry = rays[..., 0].astype(np.float32), rays[..., 1].astype(np.float32)
        H, W = depth.shape
        for step, cos_thr, dmax in ((2, 0.978, 0.003), (1, 0.95, 0.002)):
            n = [np.full((H, W), np.nan, np.float32) for _ in range(3)]
            lab = np.empty((H, W), np.int32)
            count = kernels.grow_regions(zs, usable, rx, ry, step, cos_thr, dmax, 10, *n, lab)
            want, want_n, has_n = ref.grow_regions(zs, usable, rx, ry, step, cos_thr, dmax, 10)
            assert count == want.max() >= 2
            np.testing.assert_array_equal(lab, want)
            np.testing.assert_array_equal(np.isfinite(n[0]), has_n)
            for got, exp in zip(n, want_n, strict=True):
                np.testing.assert_array_equal(got[has_n], exp[has_n])
            # The moments of the regions, summed in the pixels' order as np.bincount does.
            idx = np.flatnonzero(lab.ravel())
            X, Y, Z = ((depth * rays[..., i]).ravel() for i in range(3))
            mom = kernels.label_moments(lab.ravel(), idx, X, Y, Z, count + 1)
            li = lab.ravel()[idx]
            for col, w in ((0, None), (1, X[idx]), (6, X[idx] * Z[idx]), (9, Z[idx] ** 2)):
                np.testing.assert_array_equal(
                    mom[:, col], np.bincount(li, weights=w, minlength=count + 1)
                )


def test_cross_normals_keep_the_window_normals_and_are_exact_on_a_plane():
    """``cross``: the window normals unchanged where the whole window is usable; elsewhere every
    usable pixel with a usable neighbour on both axes gets a normal, the plane's own on a
    noise-free plane intercut by excluded pixels; isolated usable pixels get none."""
    from helpers import segmentation_reference as ref
    from plantnbv.common.geometry import pixel_rays
    from plantnbv.planner import kernels

    K = np.array([[120.0, 0.0, 100.0], [0.0, 120.0, 100.0], [0.0, 0.0, 1.0]])
    rays = pixel_rays(K, None, 200, 200)
    n_true = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    depth = 0.3 / -(rays @ n_true)  # the plane n·x = 0.3, facing the camera
    rng = np.random.default_rng(3)
    usable = rng.random((200, 200)) > 0.25  # intercut: most 5×5 windows are not usable
    zs = np.where(usable, depth, np.nan).astype(np.float32)
    rx, ry = rays[..., 0].astype(np.float32), rays[..., 1].astype(np.float32)
    out = {}
    for cross in (False, True):
        n = [np.full((200, 200), np.nan, np.float32) for _ in range(3)]
        lab = np.empty((200, 200), np.int32)
        kernels.grow_regions(zs, usable, rx, ry, 2, 0.978, 0.003, 10, *n, lab, cross)
        out[cross] = np.stack(n, -1)
    _, _, has_window = ref.grow_regions(zs, usable, rx, ry, 2, 0.978, 0.003, 10)
    win, crs = out[False], out[True]
    np.testing.assert_array_equal(np.isfinite(win[..., 0]), has_window)
    np.testing.assert_array_equal(crs[has_window], win[has_window])
    u = usable
    row_nb = np.zeros_like(u)
    row_nb[:, 1:] |= u[:, :-1]
    row_nb[:, :-1] |= u[:, 1:]
    col_nb = np.zeros_like(u)
    col_nb[1:] |= u[:-1]
    col_nb[:-1] |= u[1:]
    want = u & row_nb & col_nb
    assert want.sum() > 5 * has_window.sum()
    np.testing.assert_array_equal(np.isfinite(crs[..., 0]), want)
    err = np.degrees(np.arccos(np.clip(np.abs(crs[want] @ n_true), 0, 1)))
    assert err.max() < 0.1


def test_compiled_curtain_step_agrees_with_the_array_reference():
    """The split test's local fits (outlier refit, prediction errors, medians) against NumPy
    with LAPACK's inverse, on random pairs of sides: gaps, outliers, invalid points, slivers."""
    from helpers import segmentation_reference as ref
    from plantnbv.planner.segmentation import curtain_step

    rng = np.random.default_rng(11)
    curtain = np.stack([np.zeros(20), np.linspace(-0.05, 0.05, 20), np.ones(20)], axis=1)
    seen_none = seen_step = 0
    for _ in range(200):
        scale = [0.03, 0.03, 10 ** rng.uniform(-4, -2.5)]
        pa = rng.normal(size=(int(rng.integers(5, 900)), 3)) * scale + [-0.04, 0.0, 0.3]
        pb = rng.normal(size=(int(rng.integers(5, 900)), 3)) * scale + [0.04, 0.0, 0.3]
        pb[:, 2] += rng.uniform(0.0, 0.02)
        pa[rng.random(len(pa)) < 0.05] = np.nan
        pb[rng.random(len(pb)) < 0.03, 2] += 0.05  # outliers the refit drops
        if rng.random() < 0.1:
            pa[:, 1] = 0.0  # a sliver: its tilt is undetermined
        got, want = curtain_step(pa, pb, curtain), ref.curtain_step(pa, pb, curtain)
        assert (got is None) == (want is None)
        if got is None:
            seen_none += 1
            continue
        seen_step += 1
        assert (got.n_a, got.n_b) == want[3:5]
        np.testing.assert_allclose(
            [got.step_m, got.noise_m, got.z_score], want[:3], rtol=1e-6, atol=1e-12
        )
        assert abs(got.angle_deg - want[5]) < 1e-4
    assert seen_none > 0 and seen_step > 100


def test_segmentation_glue_kernels_agree_bit_for_bit_with_the_numpy_calls_they_replace():
    """Smoothing, merge relabelling, filled moments, areas and the full-frame outputs of the
    compiled stages, against the NumPy calls that did the same (bit-identical: same float32 and
    float64 operations in the same order)."""
    from planner_sim import sim_frame

    from helpers import segmentation_reference as ref
    from plantnbv.common.geometry import pixel_rays
    from plantnbv.planner import kernels
    from plantnbv.planner.segmentation import _jacobian_of

    rng = np.random.default_rng(3)
    for name, seed in (("plant", 4), ("occlusion", 1)):
        _, _, r, fl = sim_frame(name, seed)
        depth = r.depth_m.astype(np.float64)
        usable = np.isfinite(depth) & ((fl & 1) != 0) & ((fl & 0b11110) == 0)
        for sigma in (1.0, 1.5):
            got, want = smooth_depth(depth, usable, sigma), ref.smooth_depth(depth, usable, sigma)
            assert got.dtype == want.dtype == np.float32
            np.testing.assert_array_equal(got.view(np.uint32)[usable], want.view(np.uint32)[usable])
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        rays = pixel_rays(r.K, r.distortion, *depth.shape)
        H, W = depth.shape
        zs = smooth_depth(depth, usable, 1.0)
        rx, ry = rays[..., 0].astype(np.float32), rays[..., 1].astype(np.float32)
        X, Y = depth * rays[..., 0], depth * rays[..., 1]
        n, nx, ny, nz, lab, mom = kernels.regions_and_moments(
            zs, usable, rx, ry, 2, 0.978, 0.003, 10, X, Y, depth
        )
        assert n >= 2
        rep = np.arange(n + 1)
        rep[1:] = rng.integers(1, n + 1, n)  # any map of labels to labels
        got_lab, got_m = kernels.apply_merge(lab, rep, mom, 30)
        want_lab, want_m = ref.apply_merge(lab, rep, mom, 30)
        np.testing.assert_array_equal(got_lab, want_lab)
        np.testing.assert_array_equal(got_m, want_m)
        # Border-filled labels: a random half of the unlabelled pixels joins label 1.
        filled = got_lab.copy()
        free = (filled == 0) & (rng.random(filled.shape) < 0.5)
        filled[free] = 1
        new = np.flatnonzero((got_lab.ravel() == 0) & (filled.ravel() > 0))
        Zf = np.ascontiguousarray(depth).ravel()
        want_f = got_m + kernels.label_moments(filled.ravel(), new, X.ravel(), Y.ravel(), Zf, n + 1)
        np.testing.assert_array_equal(
            kernels.filled_moments(got_lab, filled, X, Y, np.ascontiguousarray(depth), got_m),
            want_f,
        )
        # Areas read at a crop offset of the frame's rays, against the flat sums.
        r0, c0 = 7, 11
        crop = filled[r0:, c0:].copy()
        nrm = rng.normal(size=(n + 1, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        n0, n1, n2 = np.ascontiguousarray(nrm.T)
        jac = _jacobian_of(rays)
        got_a = kernels.leaf_areas(
            crop, np.ascontiguousarray(depth[r0:, c0:]), rays, jac, r0, c0, n0, n1, n2, 0.2, n + 1
        )
        li = crop.ravel()
        z, a, b = depth[r0:, c0:].ravel(), rays[r0:, c0:, 0].ravel(), rays[r0:, c0:, 1].ravel()
        ndotr = np.maximum(
            np.abs(n0[li] * a + n1[li] * b + n2[li]), np.sqrt(a * a + b * b + 1.0) * 0.2
        )
        fp = z * z * jac[r0:, c0:].ravel() / ndotr
        sel = li > 0
        np.testing.assert_allclose(
            got_a, np.bincount(li[sel], fp[sel], minlength=n + 1), rtol=1e-12
        )
        # Full-frame outputs of a crop.
        present = np.unique(crop[crop > 0])
        keep = rng.permutation(present)[: max(1, len(present) // 2)].astype(np.int64)
        got_o, got_n = kernels.frame_outputs(
            crop, keep, nx[r0:, c0:].copy(), ny[r0:, c0:].copy(), nz[r0:, c0:].copy(), r0, c0, H, W
        )
        want_o, want_n = ref.frame_outputs(
            crop, keep, np.stack([nx, ny, nz], axis=-1)[r0:, c0:], r0, c0, H, W
        )
        np.testing.assert_array_equal(got_o, want_o)
        np.testing.assert_array_equal(got_n, want_n)


def test_pair_codes_are_ordered_as_a_stable_argsort():
    """The radix sort of the meeting pixels' pair codes gives NumPy's stable order (ties keep
    the raster order of the pixels, which the curtain samples depend on)."""
    from plantnbv.planner import kernels

    rng = np.random.default_rng(11)
    for n, top in ((0, 1), (1, 0), (40, 3), (5000, 2601), (3000, 10**6), (500, 10**12)):
        code = rng.integers(0, top + 1, n).astype(np.int64)
        np.testing.assert_array_equal(
            kernels._stable_code_order(code), np.argsort(code, kind="stable")
        )
