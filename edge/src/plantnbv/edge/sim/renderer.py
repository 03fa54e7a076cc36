"""CW-ToF image formation by ray casting: supersampled phasor sums, noise, ground truth.

Model (see ``docs/simulator.md``). A continuous-wave ToF pixel correlates the returned light with
the modulation; its four-phase samples give one complex value (a phasor) whose argument is the
round-trip phase and whose modulus the amplitude (Lange & Seitz, "Solid-state time-of-flight range
camera", IEEE J. Quantum Electron. 37(3), 2001). A pixel integrates light over its footprint, so
its phasor is the sum of the returns of every surface it sees: ``P = Σ_k a_k·exp(i·4πf·r_k/c)`` with
``a_k ∝ albedo·cos(θ_k)/r_k²`` (Lambertian return of the camera's own illumination). A footprint
spanning a leaf edge and the background gives a phase between the two: the mixed ("flying",
jump-edge) pixels of Fuchs & May (2008) and May et al. (2009), the curtain of the paper's Fig. 3.

Each pixel's footprint is sampled by ``supersample × supersample`` sub-rays through the lens
distortion model (pixel sub-positions undistorted with
:func:`plantnbv.common.geometry.undistort_points`); the measured radial range
``r = c·arg(P)/(4πf)`` becomes z-depth along the pixel *centre* ray of
:func:`plantnbv.common.geometry.pixel_rays`, so ``backproject(depth_m, pixel_rays(...))`` puts the
point on that ray at the measured range.

Adaptive supersampling (``CameraModel.adaptive``, default on): a first cast of the pixel centres
and corners finds the pixels whose footprint is one smooth surface (same surface id at the centre
and the four corners, z spread below ``mixed_depth_m / 2``); only the other pixels get the full
sub-ray grid, the smooth ones take their centre return (the footprint average of a smooth surface
equals its centre value to second order). ``adaptive=False`` casts every sub-ray; both are
measured side by side in ``bench/bench_sim.py`` and compared in the tests.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from plantnbv.common.geometry import (
    check_pose,
    distort_normalized,
    pixel_rays,
    undistort_points,
)
from plantnbv.common.geometry import project as project_points
from plantnbv.edge.sim import mesh as leafmesh
from plantnbv.edge.sim.camera_model import CameraModel
from plantnbv.edge.sim.errors import SimError
from plantnbv.edge.sim.scene import SURFACE_STEM, Scene

_SAMPLE_SPACING_M = 0.0008  # pitch of the fixed leaf surface samples (≈ 0.64 mm² each)
_VISIBLE_EPS_M = 1.0e-3  # a sample is visible if the first hit is at most this much in front


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One simulated frame and its ground truth (all arrays H×W unless noted)."""

    depth_m: np.ndarray  # float32 z-depth along the optical axis, NaN invalid
    amplitude: np.ndarray  # float32 |P| in counts (clipped at saturation_level)
    saturated: np.ndarray  # bool, amplitude above the saturation level
    low_amplitude: np.ndarray  # bool, amplitude below low_amplitude_threshold
    gt_leaf_id: np.ndarray  # int32 leaf id at the pixel centre, 0 = none
    gt_mixed: np.ndarray  # bool, footprint spans surfaces more than mixed_depth_m apart (in z)
    K: np.ndarray  # (3,3)
    distortion: np.ndarray  # (5,) [k1 k2 p1 p2 k3] (zeros if distortion disabled)
    T_world_camera: np.ndarray  # (4,4)
    stamp_ns: int
    gt_depth_m: (
        np.ndarray
    )  # float32 noise-free z-depth of the surface at the pixel centre, NaN none


@dataclass(frozen=True)
class LeafTruth:
    """True geometry of one leaf (world frame). The plane is ``normal_world · x = offset_m``;
    the normal is the least-squares plane's, oriented upward (+z)."""

    normal_world: np.ndarray  # (3,)
    offset_m: float
    area_m2: float
    centroid_world: np.ndarray  # (3,) area-weighted
    rms_m: float  # RMS distance of the blade from its plane (how far from planar)


def _undistort_near(uv: np.ndarray, xy0: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Undistort pixel positions ``uv`` (N,2) starting from nearby solutions ``xy0`` (N,2).

    Newton on the Brown–Conrady model with its analytic Jacobian; sub-pixel positions start
    from their pixel centre's undistorted coordinates, so a few steps reach 1e-12. Any point
    that does not converge falls back to :func:`plantnbv.common.geometry.undistort_points`.
    """
    k1, k2, p1, p2, k3 = dist
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = xy0[:, 0].copy(), xy0[:, 1].copy()
    for _ in range(8):
        r2 = x * x + y * y
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d rad / d(r²) · 2
        fx = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        if max(np.max(np.abs(fx)), np.max(np.abs(fy))) < 1e-13:
            break
        a = rad + x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        b = x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        d = rad + y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        det = a * d - b * b
        x = x - (d * fx - b * fy) / det
        y = y - (-b * fx + a * fy) / det
    xy = np.stack([x, y], axis=-1)
    bad = np.flatnonzero(
        np.max(np.abs(distort_normalized(xy, dist) - np.stack([xd, yd], -1)), 1) > 1e-10
    )
    if bad.size:
        xy[bad] = undistort_points(uv[bad], K, dist)
    return xy


@lru_cache(maxsize=8)
def camera_rays(cam: CameraModel) -> dict[str, np.ndarray]:
    """Unit ray directions (camera frame) of pixel centres, corners and sub-pixel samples.

    Cached per camera model (the model is a frozen, hashable dataclass).
    """
    H, W, S = cam.height, cam.width, cam.supersample
    K, dist = cam.K, cam.distortion_coeffs
    centre = pixel_rays(K, dist, H, W).reshape(-1, 3)
    centre_norm = np.linalg.norm(centre, axis=1)
    out = {"centre": centre / centre_norm[:, None], "centre_norm": centre_norm}
    vc, uc = np.mgrid[0 : H + 1, 0 : W + 1].astype(np.float64) - 0.5
    xy = undistort_points(np.stack([uc.ravel(), vc.ravel()], -1), K, dist)
    corner = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    out["corner"] = corner / np.linalg.norm(corner, axis=1, keepdims=True)
    out["xy_min"] = xy.min(axis=0)
    out["xy_max"] = xy.max(axis=0)
    if S > 1:
        off = (np.arange(S) + 0.5) / S - 0.5
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        uu = u.reshape(-1, 1, 1) + off[None, None, :]
        vv = v.reshape(-1, 1, 1) + off[None, :, None]
        uv = np.stack(np.broadcast_arrays(uu, vv), -1).reshape(-1, 2)
        xy0 = np.repeat(centre[:, :2], S * S, axis=0)
        xy = _undistort_near(uv, xy0, K, dist)
        sub = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        sub /= np.linalg.norm(sub, axis=1, keepdims=True)
        out["sub"] = sub.reshape(H * W, S * S, 3).astype(np.float32)
    out["pass1"] = np.concatenate([out["centre"], out["corner"]]) if S > 1 else out["centre"]
    out["dz_pass1"] = np.ascontiguousarray(out["pass1"][:, 2])
    for a in out.values():
        a.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _scatter_otf(height: int, width: int, sigma_px: float) -> np.ndarray:
    """FFT of a normalized Gaussian PSF on a 2× zero-padded grid (no wrap-around)."""
    Hp, Wp = 2 * height, 2 * width
    y = np.fft.fftfreq(Hp) * Hp
    x = np.fft.fftfreq(Wp) * Wp
    g = np.exp(-0.5 * (y[:, None] ** 2 + x[None, :] ** 2) / sigma_px**2)
    return np.fft.fft2(g / g.sum())


class Renderer:
    """Renders a :class:`Scene` through a :class:`CameraModel` from any camera pose.

    Builds the open3d ``RaycastingScene`` once; :meth:`render` is then a pure function of the
    pose, the seed and the noise switch.
    """

    def __init__(self, scene: Scene, camera: CameraModel | None = None) -> None:
        self.scene = scene
        self.camera = camera if camera is not None else CameraModel.camcube3()
        m = scene.build_mesh()
        self._tri_surface = m["surface_id"]
        self._tri_leaf = m["leaf_id"]
        self._tri_albedo = m["albedo"]
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(
            o3d.core.Tensor(m["vertices"].astype(np.float32)),
            o3d.core.Tensor(m["triangles"].astype(np.uint32)),
        )
        self.n_triangles = len(m["triangles"])
        # Leaf ground truth and fixed surface samples.
        self._truth: dict[int, LeafTruth] = {}
        self._samples: dict[int, np.ndarray] = {}
        for leaf in scene.leaves:
            v, t = leafmesh.leaf_mesh(leaf)
            areas = leafmesh.triangle_areas(v, t)
            area = float(areas.sum())
            cent = (areas[:, None] * v[t].mean(axis=1)).sum(0) / area
            pts = leafmesh.leaf_samples(leaf, _SAMPLE_SPACING_M)
            c0 = pts.mean(axis=0)
            _, sv, vt = np.linalg.svd(pts - c0, full_matrices=False)
            n = vt[2] if vt[2][2] >= 0 else -vt[2]
            self._truth[leaf.id] = LeafTruth(
                normal_world=n,
                offset_m=float(n @ c0),
                area_m2=area,
                centroid_world=cent,
                rms_m=float(sv[2] / np.sqrt(len(pts))),
            )
            self._samples[leaf.id] = pts
        self._sample_ids = np.concatenate(
            [np.full(len(p), i, dtype=np.int32) for i, p in self._samples.items()]
        ) if self._samples else np.zeros(0, np.int32)  # fmt: skip
        self._sample_pts = (
            np.concatenate(list(self._samples.values())) if self._samples else np.zeros((0, 3))
        )

    # ------------------------------------------------------------------ ground truth
    def leaf_truth(self) -> dict[int, LeafTruth]:
        """Per leaf id: true plane (normal, offset), area, centroid."""
        return dict(self._truth)

    def sample_area_m2(self, leaf_id: int) -> float:
        """Surface area each fixed sample of ``leaf_id`` stands for [m²]."""
        if leaf_id not in self._samples:
            raise SimError(f"no leaf with id {leaf_id}; ids are {sorted(self._samples)}")
        return self._truth[leaf_id].area_m2 / len(self._samples[leaf_id])

    def leaf_samples(self, leaf_id: int) -> np.ndarray:
        """The fixed surface samples (N,3) of a leaf, world frame (read-only)."""
        return self._samples[leaf_id]

    def visible_samples(self, T_world_camera: np.ndarray, stride: int = 1) -> dict[int, np.ndarray]:
        """Which fixed surface samples of each leaf the camera sees from this pose.

        A sample is visible if it projects into the image, lies beyond the minimum range, and
        the first surface along the ray from the camera centre to it is the sample itself
        (within 1 mm). Union the masks over views and multiply by :meth:`sample_area_m2` for
        the observed area. ``stride`` > 1 tests every stride-th sample only (the same subset
        on every call; the others are reported not visible), for cheap ranking of many
        candidate poses.
        """
        T = check_pose(T_world_camera, "T_world_camera")
        if not (isinstance(stride, int) and stride >= 1):
            raise SimError(f"stride={stride!r}: expected an int >= 1")
        cam = self.camera
        R, o = T[:3, :3], T[:3, 3]
        sample_pts = self._sample_pts[::stride]
        pc = (sample_pts - o) @ R
        z = pc[:, 2]
        ok = z > 1e-6
        zz = np.where(ok, z, 1.0)
        xy = pc[:, :2] / zz[:, None]
        rays = camera_rays(cam)
        ok &= np.all((xy >= rays["xy_min"]) & (xy <= rays["xy_max"]), axis=1)
        uv = project_points(
            np.where(ok[:, None], pc, [0.0, 0.0, 1.0]), cam.K, cam.distortion_coeffs
        )
        ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] < cam.width - 0.5)
        ok &= (uv[:, 1] >= -0.5) & (uv[:, 1] < cam.height - 0.5)
        dist = np.linalg.norm(pc, axis=1)
        ok &= dist >= cam.min_range_m
        idx = np.flatnonzero(ok)
        if idx.size:
            d = (sample_pts[idx] - o) / dist[idx, None]
            rays6 = np.concatenate([np.broadcast_to(o, d.shape), d], axis=1).astype(np.float32)
            t_hit = self._rc.cast_rays(o3d.core.Tensor(rays6))["t_hit"].numpy()
            ok[idx] = t_hit >= dist[idx] - _VISIBLE_EPS_M
        tested = np.zeros(len(self._sample_pts), dtype=bool)
        tested[::stride] = ok
        out = {}
        for leaf_id in self._samples:
            out[leaf_id] = tested[self._sample_ids == leaf_id]
        return out

    def visible_share(self, T_world_camera: np.ndarray) -> dict[int, float]:
        """Visible area / true area of each leaf from this pose."""
        return {k: float(v.mean()) for k, v in self.visible_samples(T_world_camera).items()}

    # ------------------------------------------------------------------ rendering
    def _cast(self, origin: np.ndarray, dirs_world: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.empty((len(dirs_world), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs_world
        ans = self._rc.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy()
        hit = np.isfinite(t)
        prim = np.where(hit, prim, 0).astype(np.int64)
        cos = np.abs(np.einsum("ij,ij->i", ans["primitive_normals"].numpy(), dirs_world)).astype(
            np.float64
        )
        return {"t": t.astype(np.float64), "prim": prim, "hit": hit, "cos": cos}

    def _returns(self, c: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per ray: amplitude a = gain·(t_int/1 ms)·albedo·cos/r² (0 on a miss), phase 4πfr/c."""
        cam = self.camera
        gain = cam.amplitude_gain * (cam.integration_time_s / 1e-3)
        r = np.where(c["hit"], c["t"], 1.0)
        a = np.where(c["hit"], gain * self._tri_albedo[c["prim"]] * c["cos"] / (r * r), 0.0)
        return a, cam.phase_per_m * r

    def render(
        self,
        T_world_camera: np.ndarray,
        seed: int = 0,
        noise: bool = True,
        stamp_ns: int | None = None,
    ) -> RenderResult:
        """Render one frame from ``T_world_camera`` (4×4, camera optical frame → world).

        Args:
            T_world_camera: camera pose.
            seed: seed of the noise generator (numpy ``default_rng``).
            noise: add shot noise and phase jitter.
            stamp_ns: frame timestamp; default the wall clock.

        Raises:
            GeometryError: the pose is not a finite rigid transform.
        """
        T = check_pose(T_world_camera, "T_world_camera")
        cam = self.camera
        H, W, S = cam.height, cam.width, cam.supersample
        n_px = H * W
        R, o = T[:3, :3], T[:3, 3]
        rays = camera_rays(cam)
        full = S > 1 and not cam.adaptive
        # --- pass 1: pixel centres (+ corners when adaptive)
        if full:
            cam_dirs = np.concatenate([rays["centre"], rays["sub"].reshape(-1, 3)])
        else:
            cam_dirs = rays["pass1"]
        hits = self._cast(o, cam_dirs @ R.T)
        a_all, ph_all = self._returns(hits)
        cen = slice(0, n_px)
        a_c, ph_c = a_all[cen], ph_all[cen]
        hit_c = hits["hit"][cen]
        z_c = np.where(hit_c, hits["t"][cen] * rays["centre"][:, 2], np.nan)
        gt_leaf = np.where(hit_c, self._tri_leaf[hits["prim"][cen]], 0).astype(np.int32)

        # Per pixel phasor relative to a reference phase φ_ref (no wrap in the sum itself).
        P = a_c.astype(np.complex128)
        ph_ref = ph_c.copy()
        gt_mixed = np.zeros(n_px, dtype=bool)
        if S > 1:
            if full:
                sub_idx = np.arange(n_px)
                off = n_px
                a_s = a_all[off:].reshape(n_px, S * S)
                ph_s = ph_all[off:].reshape(n_px, S * S)
                hit_s = hits["hit"][off:].reshape(n_px, S * S)
                t_s = hits["t"][off:].reshape(n_px, S * S)
                prim_s = hits["prim"][off:].reshape(n_px, S * S)
            else:
                sub_idx = self._complex_pixels(hits, rays, n_px, R)
                if sub_idx.size:
                    sub_dirs = rays["sub"][sub_idx]
                    h2 = self._cast(o, sub_dirs.reshape(-1, 3) @ R.T.astype(np.float32))
                    a2, p2 = self._returns(h2)
                    a_s = a2.reshape(-1, S * S)
                    ph_s = p2.reshape(-1, S * S)
                    hit_s = h2["hit"].reshape(-1, S * S)
                    t_s = h2["t"].reshape(-1, S * S)
                    prim_s = h2["prim"].reshape(-1, S * S)
            if sub_idx.size:
                k = np.argmax(a_s, axis=1)
                ref = np.take_along_axis(ph_s, k[:, None], axis=1)[:, 0]
                d_ph = ph_s - ref[:, None]
                P[sub_idx] = (a_s * np.exp(1j * d_ph)).sum(axis=1) / (S * S)
                ph_ref[sub_idx] = ref
                # Ground truth: the footprint holds another surface more than mixed_depth_m
                # away (in z) from the strongest return's surface.
                zs = t_s * (rays["sub"][:, :, 2] if full else sub_dirs[:, :, 2])
                sid_s = np.where(hit_s, self._tri_surface[prim_s], -1)
                sid_ref = np.take_along_axis(sid_s, k[:, None], axis=1)
                z_ref = np.take_along_axis(zs, k[:, None], axis=1)
                with np.errstate(invalid="ignore"):  # sub-rays that miss have t = inf
                    far = np.abs(zs - z_ref) > cam.mixed_depth_m
                other = hit_s & (sid_s != sid_ref) & far
                gt_mixed[sub_idx] = other.any(axis=1)

        signal = np.abs(P)
        if cam.scattering_enabled and cam.scattering_share > 0:
            P = self._scatter(P, ph_ref)
        rng = np.random.default_rng(seed)
        if noise:
            A0 = np.abs(P)
            sigma_n = cam.noise_kappa * np.sqrt(A0 + cam.ambient_offset)
            g = rng.standard_normal((3, n_px))
            P = P + sigma_n * (g[0] + 1j * g[1])
            if cam.phase_noise_floor_rad > 0:
                P = P * np.exp(1j * cam.phase_noise_floor_rad * g[2])
        A = np.abs(P)
        phase = ph_ref + np.angle(P)
        if cam.wrap_enabled:
            phase = np.mod(phase, 2.0 * np.pi)
        r = phase / cam.phase_per_m
        has_return = (signal > 0) | (cam.scattering_enabled and cam.scattering_share > 0)
        valid = has_return & (r >= cam.min_range_m) & (A > 0)
        depth = np.where(valid, r / rays["centre_norm"], np.nan)
        saturated = cam.saturation_level < A
        amplitude = np.where(has_return, np.minimum(A, cam.saturation_level), 0.0)
        low = amplitude < cam.low_amplitude_threshold
        shape = (H, W)
        return RenderResult(
            depth_m=depth.reshape(shape).astype(np.float32),
            amplitude=amplitude.reshape(shape).astype(np.float32),
            saturated=saturated.reshape(shape),
            low_amplitude=low.reshape(shape),
            gt_leaf_id=gt_leaf.reshape(shape),
            gt_mixed=gt_mixed.reshape(shape),
            K=cam.K,
            distortion=cam.distortion_coeffs,
            T_world_camera=T.copy(),
            stamp_ns=int(time.time_ns() if stamp_ns is None else stamp_ns),
            gt_depth_m=z_c.reshape(shape).astype(np.float32),
        )

    def _complex_pixels(
        self, hits: dict[str, np.ndarray], rays: dict[str, np.ndarray], n_px: int, R: np.ndarray
    ) -> np.ndarray:
        """Indices of pixels whose centre + 4 corners do not see one smooth surface."""
        cam = self.camera
        H, W = cam.height, cam.width
        sid = np.where(hits["hit"], self._tri_surface[hits["prim"]], -1)
        z = np.where(hits["hit"], hits["t"] * rays["dz_pass1"], np.nan)
        sc = sid[:n_px].reshape(H, W)
        zc = z[:n_px].reshape(H, W)
        sk = sid[n_px:].reshape(H + 1, W + 1)
        zk = z[n_px:].reshape(H + 1, W + 1)
        corners_s = (sk[:-1, :-1], sk[:-1, 1:], sk[1:, :-1], sk[1:, 1:])
        corners_z = (zk[:-1, :-1], zk[:-1, 1:], zk[1:, :-1], zk[1:, 1:])
        differ = np.zeros((H, W), dtype=bool)
        zmax = np.where(np.isnan(zc), -np.inf, zc)
        zmin = np.where(np.isnan(zc), np.inf, zc)
        for s_k, z_k in zip(corners_s, corners_z, strict=True):
            differ |= s_k != sc
            zz = np.where(np.isnan(z_k), zc, z_k)
            zmax = np.maximum(zmax, np.where(np.isnan(zz), -np.inf, zz))
            zmin = np.minimum(zmin, np.where(np.isnan(zz), np.inf, zz))
        spread = np.where(np.isfinite(zmax) & np.isfinite(zmin), zmax - zmin, 0.0)
        differ |= spread > 0.5 * cam.mixed_depth_m
        differ |= sc >= SURFACE_STEM  # thin, strongly curved stems and petioles: always sample
        return np.flatnonzero(differ.ravel())

    def _scatter(self, P: np.ndarray, ph_ref: np.ndarray) -> np.ndarray:
        """Lens/sensor scattering: a share of every pixel's light spread by a broad PSF.

        ``P_abs' = (1 − s)·P_abs + s·(PSF ⊛ P_abs)`` on absolute phasors (Mure-Dubois & Hügli,
        "Real-time scattering compensation for time-of-flight camera", ICVS 2007, model the
        scattered signal as such a convolution); returned relative to each pixel's φ_ref.
        """
        cam = self.camera
        H, W = cam.height, cam.width
        Pa = (P * np.exp(1j * ph_ref)).reshape(H, W)
        pad = np.zeros((2 * H, 2 * W), dtype=np.complex128)
        pad[:H, :W] = Pa
        conv = np.fft.ifft2(np.fft.fft2(pad) * _scatter_otf(H, W, cam.scattering_sigma_px))[:H, :W]
        s = cam.scattering_share
        out = (1.0 - s) * Pa + s * conv
        return out.ravel() * np.exp(-1j * ph_ref)
