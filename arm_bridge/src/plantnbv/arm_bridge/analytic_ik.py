"""Closed-form inverse kinematics of the WAM over its swivel angle (a pure core).

The WAM is a spherical shoulder (joints 1–3), an elbow with two 45 mm offsets (joint 4) and a
spherical wrist (joints 5–7). With the DH table of :mod:`~plantnbv.arm_bridge.model` its
flange rotation and wrist centre factor as (checked against pinocchio in the tests)::

    R_0_7 = Rz(q1)·Ry(q2)·Rz(q3) · Ry(q4) · Rz(q5)·Ry(q6)·Rz(q7)
    W     = S + Rz(q1)·Ry(q2)·Rz(q3) · (a + Ry(q4)·b),   a = (a3, 0, d3),  b = (a4, 0, d5)

where ``S`` is the shoulder and ``W = p_flange − d7·z_flange``. So ``|W − S|`` fixes q4 (two
branches), the shoulder rotation is any rotation that takes ``a + Ry(q4)·b`` onto ``W − S``
(one free parameter: the swivel angle ψ about ``W − S``), and each shoulder rotation gives the
wrist rotation, decomposed as ZYZ Euler angles (two branches each). This is the structure of
Singh & Claassens, "An analytical solution for the inverse kinematics of a redundant 7DoF
manipulator with link offsets" (IROS 2010), written here for the sampled swivel angle.

:func:`swivel_solutions` sweeps ψ and returns every sampled solution inside the joint limits.
The IK solver uses it when its seeded start fails: an empty sweep refuses the pose at once
(instead of spending the whole restart budget on random starts), and a non-empty one gives
exact restart seeds.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from plantnbv.arm_bridge.model import SHOULDER_HEIGHT_M, WAM7_DH, WamModel
from plantnbv.common.geometry import cross3

#: Swivel samples of a sweep (0.5° apart).
DEFAULT_SWIVEL_SAMPLES = 720

#: |sin β| below which a ZYZ decomposition is treated as singular and dropped.
_SINGULAR = 1e-6

# DH constants the factorisation uses (see the module docstring).
_A3, _D3 = WAM7_DH[2][0], WAM7_DH[2][2]
_A4 = WAM7_DH[3][0]
_D5 = WAM7_DH[4][2]
_D7 = WAM7_DH[6][2]
_UPPER = np.array([_A3, 0.0, _D3])
_FORE = np.array([_A4, 0.0, _D5])


def _rz(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def _ry(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2] = c, s, -s, c
    out[..., 1, 1] = 1.0
    return out


@numba.njit(cache=True, nogil=True)
def _wrap_into(q: float, lo: float, hi: float) -> float:
    """An angle in [−π, 2π] moved by a multiple of 2π into ``[lo, hi]`` where possible (no
    joint's range is wider than 2π, so at most one representative fits)."""
    base = q - 2.0 * math.pi if q >= math.pi else q  # [−π, π)
    q = base
    if lo < -math.pi:
        alt = base - 2.0 * math.pi
        if (q < lo or q > hi) and lo <= alt <= hi:
            q = alt
    if hi >= math.pi:
        alt = base + 2.0 * math.pi
        if (q < lo or q > hi) and lo <= alt <= hi:
            q = alt
    return q


@numba.njit(cache=True, nogil=True)
def _zyz_in_limits(R: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
    """Both ZYZ Euler decompositions ``R = Rz(α)·Ry(β)·Rz(γ)`` of one rotation, each angle
    wrapped into its limits, into ``out`` (2, 3); a branch that does not fit them is NaN.

    Branch 0 has β ≥ 0; branch 1, ``(α + π, −β, γ + π)``, is the same rotation with β ≤ 0. At
    sin β = 0 (a singular shoulder or wrist) α and γ are not defined: both branches are NaN.
    """
    beta = math.acos(min(max(R[2, 2], -1.0), 1.0))
    alpha = math.atan2(R[1, 2], R[0, 2])
    gamma = math.atan2(R[2, 1], -R[2, 0])
    regular = abs(math.sin(beta)) > _SINGULAR
    for k in range(2):
        a = _wrap_into(alpha + k * math.pi, lo[0], hi[0])
        b = -beta if k else beta
        g = _wrap_into(gamma + k * math.pi, lo[2], hi[2])
        fits = regular and lo[0] <= a <= hi[0] and lo[1] <= b <= hi[1] and lo[2] <= g <= hi[2]
        out[k, 0] = a if fits else np.nan
        out[k, 1] = b if fits else np.nan
        out[k, 2] = g if fits else np.nan


@numba.njit(cache=True, nogil=True)
def _sweep(
    q4: float,
    A: np.ndarray,
    KA: np.ndarray,
    KKA: np.ndarray,
    W0: np.ndarray,
    W1: np.ndarray,
    W2: np.ndarray,
    sin_psi: np.ndarray,
    vers_psi: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> np.ndarray:
    """The solutions of one elbow angle over the swivel samples, (M, 7), in the order
    (shoulder branch, wrist branch, ψ): shoulder ``A + sin ψ·KA + (1 − cos ψ)·KKA``, wrist
    ``W0 + sin ψ·W1 + (1 − cos ψ)·W2`` (see :func:`swivel_solutions`)."""
    n = sin_psi.shape[0]
    sh = np.empty((n, 2, 3))
    wr = np.empty((n, 2, 3))
    Rs = np.empty((3, 3))
    Rw = np.empty((3, 3))
    for i in range(n):
        s, v = sin_psi[i], vers_psi[i]
        for r in range(3):
            for c in range(3):
                Rs[r, c] = A[r, c] + s * KA[r, c] + v * KKA[r, c]
        _zyz_in_limits(Rs, lo[:3], hi[:3], sh[i])
        if np.isnan(sh[i, 0, 0]) and np.isnan(sh[i, 1, 0]):
            wr[i, :, 0] = np.nan  # no shoulder: the wrist does not matter
            continue
        for r in range(3):
            for c in range(3):
                Rw[r, c] = W0[r, c] + s * W1[r, c] + v * W2[r, c]
        _zyz_in_limits(Rw, lo[4:], hi[4:], wr[i])
    out = np.empty((4 * n, 7))
    m = 0
    for bs in range(2):
        for bw in range(2):
            for i in range(n):
                if np.isnan(sh[i, bs, 0]) or np.isnan(wr[i, bw, 0]):
                    continue
                out[m, 0:3] = sh[i, bs]
                out[m, 3] = q4
                out[m, 4:7] = wr[i, bw]
                m += 1
    return out[:m]


def forward_flange(q_rad: np.ndarray) -> np.ndarray:
    """Flange poses in the base frame from the factorised chain (batched).

    Args:
        q_rad: (N, 7) joint positions [rad].

    Returns:
        (N, 4, 4) ``T_base_flange``.
    """
    q = np.atleast_2d(np.asarray(q_rad, dtype=np.float64))
    Rs = _rz(q[:, 0]) @ _ry(q[:, 1]) @ _rz(q[:, 2])
    R4 = _ry(q[:, 3])
    Rw = _rz(q[:, 4]) @ _ry(q[:, 5]) @ _rz(q[:, 6])
    R = Rs @ R4 @ Rw
    u = _UPPER + (R4 @ _FORE)
    W = np.array([0.0, 0.0, SHOULDER_HEIGHT_M]) + np.einsum("nij,nj->ni", Rs, u)
    T = np.zeros((len(q), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = W + _D7 * R[:, :, 2]
    T[:, 3, 3] = 1.0
    return T


@functools.lru_cache(maxsize=4)
def _swivel_terms(n_swivel: int) -> tuple[np.ndarray, np.ndarray]:
    """``sin ψ`` and ``1 − cos ψ`` at the ``n_swivel`` swivel samples (read-only)."""
    psi = np.linspace(0.0, 2.0 * math.pi, n_swivel, endpoint=False)
    sin_psi, vers_psi = np.sin(psi), 1.0 - np.cos(psi)
    sin_psi.flags.writeable = vers_psi.flags.writeable = False
    return sin_psi, vers_psi


def _align(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """A rotation taking unit vector ``u`` onto unit vector ``w`` (Rodrigues)."""
    v = cross3(u, w)
    c = float(u @ w)
    if c < -1.0 + 1e-12:  # opposite: a half turn about any axis normal to u
        axis = cross3(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = cross3(u, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def swivel_solutions(
    wam: WamModel,
    T_base_flange: np.ndarray,
    n_swivel: int = DEFAULT_SWIVEL_SAMPLES,
) -> np.ndarray:
    """Every sampled closed-form IK solution of a flange pose inside the joint limits.

    Args:
        wam: the model (its joint limits; the DH table is the WAM's).
        T_base_flange: 4×4 target pose of the flange in the base frame.
        n_swivel: swivel angles sampled over a full turn.

    Returns:
        (M, 7) joint positions [rad], each within the limits and reproducing the pose exactly
        (to rounding; singular shoulder or wrist samples are dropped). M = 0 when no sampled
        swivel angle, elbow or Euler branch fits the limits: the pose is then out of reach, or
        reachable only in a swivel interval narrower than the sampling step. A non-finite
        pose gives M = 0 too.
    """
    T = np.asarray(T_base_flange, dtype=np.float64)
    lo, hi = wam.lower_rad, wam.upper_rad
    R0 = T[:3, :3]
    w = T[:3, 3] - _D7 * R0[:, 2] - np.array([0.0, 0.0, SHOULDER_HEIGHT_M])
    r = float(np.linalg.norm(w))
    empty = np.zeros((0, 7))
    if r < 1e-9:
        return empty
    # |a + Ry(q4)·b|² = |a|² + |b|² + 2ρ·cos(q4 − φ)
    ax, az, bx, bz = _UPPER[0], _UPPER[2], _FORE[0], _FORE[2]
    kc, ks = ax * bx + az * bz, ax * bz - az * bx
    rho, phi = math.hypot(kc, ks), math.atan2(ks, kc)
    cos_e = (r * r - _UPPER @ _UPPER - _FORE @ _FORE) / (2.0 * rho)
    if abs(cos_e) > 1.0:
        return empty
    e = math.acos(cos_e)
    q4s = np.unique([_wrap_into(t % (2.0 * math.pi), lo[3], hi[3]) for t in (phi + e, phi - e)])
    q4s = q4s[(q4s >= lo[3]) & (q4s <= hi[3])]
    sin_psi, vers_psi = _swivel_terms(n_swivel)
    w_hat = w / r
    Kw = np.array(
        [[0.0, -w_hat[2], w_hat[1]], [w_hat[2], 0.0, -w_hat[0]], [-w_hat[1], w_hat[0], 0.0]]
    )
    out = []
    for q4 in q4s:
        Ry4 = _ry(np.array(q4))
        u = _UPPER + Ry4 @ _FORE
        A = _align(u / np.linalg.norm(u), w_hat)
        # shoulder rotations Rot(w, ψ)·A (Rodrigues), and the wrist rotations they leave,
        # Ry(q4)ᵀ·Rsᵀ·R0, both linear in (1, sin ψ, 1 − cos ψ)
        KA, KKA = Kw @ A, Kw @ Kw @ A
        W0, W1, W2 = Ry4.T @ (A.T @ R0), Ry4.T @ KA.T @ R0, Ry4.T @ KKA.T @ R0
        out.append(_sweep(float(q4), A, KA, KKA, W0, W1, W2, sin_psi, vers_psi, lo, hi))
    return np.concatenate(out) if out else empty


__all__ = ["DEFAULT_SWIVEL_SAMPLES", "forward_flange", "swivel_solutions"]
