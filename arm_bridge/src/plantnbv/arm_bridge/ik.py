"""Inverse kinematics: damped least squares on the SE(3) log error, with random restarts.

Per start: error ``e = log6(T(q)⁻¹ · T_target)``, its Jacobian ``−Jlog6 · J_body``, a
Levenberg–Marquardt step with damping ``λ₀ + ‖e‖²``, a joint-limit-avoidance nullspace term, a
capped step projected into the limits. The first start is the seed (the current configuration);
on a stall the solver restarts from random in-limit configurations until the time budget runs
out. The method, its sources and its measured figures: docs/arm_bridge.md, "IK".
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Concatenate, ParamSpec

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from plantnbv.arm_bridge.analytic_ik import DEFAULT_SWIVEL_SAMPLES, swivel_solutions
from plantnbv.arm_bridge.errors import ArmConfigError, IKError
from plantnbv.arm_bridge.kinematics import pose_error
from plantnbv.arm_bridge.model import WamModel


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Solver settings.

    Attributes:
        tol_position_m: convergence threshold on the position error [m].
        tol_rotation_rad: convergence threshold on the rotation error [rad].
        max_iters: iterations per start before a restart.
        time_budget_s: wall-clock budget over all starts [s].
        max_restarts: maximum random restarts after the seed start.
        damping: λ₀, the constant part of the LM damping [m², rad² mixed units].
        max_step_rad: cap on the largest joint change per iteration [rad].
        nullspace_gain: gain k of the joint-limit-avoidance nullspace term [1].
        stall_iters: restart when the error has not improved by 1 % over this many iterations.
        max_total_iters: iterations over all starts (0: no limit but the time budget). A run
            bounded by iterations gives the same answer on any machine and under any load (the
            evaluation bounds its IK so); the time budget still caps the wall clock.
        analytic_restarts: when the seeded start fails, sweep the closed-form solutions over
            the swivel angle (:func:`~plantnbv.arm_bridge.analytic_ik.swivel_solutions`):
            none inside the limits refuses the pose at once, otherwise the ones nearest the
            seed are the next starts (before any random one).
        analytic_starts: how many closed-form solutions to try as starts.
        swivel_samples: swivel angles of the sweep over a full turn.
        sweep_after_iters: with ``analytic_restarts``, the sweep does not wait for the seeded
            start to stall: it runs when that start has not converged after this many
            iterations, and an empty sweep ends it there (an unreachable pose is refused
            after a few iterations, not after the stall). Seeded starts that converge take a
            median of 6 iterations on the loop's moves (docs/arm_bridge.md, "IK").
    """

    tol_position_m: float = 1e-5
    tol_rotation_rad: float = 1e-4
    max_iters: int = 100
    time_budget_s: float = 0.05
    max_restarts: int = 200
    damping: float = 1e-6
    max_step_rad: float = 0.5
    nullspace_gain: float = 0.05
    stall_iters: int = 12
    max_total_iters: int = 0
    analytic_restarts: bool = True
    analytic_starts: int = 3
    swivel_samples: int = DEFAULT_SWIVEL_SAMPLES
    sweep_after_iters: int = 8

    def __post_init__(self) -> None:
        for name in (
            "tol_position_m",
            "tol_rotation_rad",
            "time_budget_s",
            "damping",
            "max_step_rad",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ArmConfigError(f"IKConfig.{name} must be a positive number, got {v!r}")
        for name in (
            "max_iters",
            "stall_iters",
            "analytic_starts",
            "swivel_samples",
            "sweep_after_iters",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ArmConfigError(f"IKConfig.{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.max_total_iters, int) and self.max_total_iters >= 0):
            raise ArmConfigError(
                f"IKConfig.max_total_iters must be an integer >= 0, got {self.max_total_iters!r}"
            )
        if not isinstance(self.analytic_restarts, bool):
            raise ArmConfigError(
                f"IKConfig.analytic_restarts must be true or false, got {self.analytic_restarts!r}"
            )
        if not (isinstance(self.max_restarts, int) and self.max_restarts >= 0):
            raise ArmConfigError(f"IKConfig.max_restarts must be >= 0, got {self.max_restarts!r}")
        if not (np.isfinite(self.nullspace_gain) and self.nullspace_gain >= 0):
            raise ArmConfigError(
                f"IKConfig.nullspace_gain must be >= 0, got {self.nullspace_gain!r}"
            )


@dataclasses.dataclass(frozen=True)
class IKResult:
    """A converged IK solution.

    Attributes:
        q: (7,) joint positions inside the limits [rad].
        position_error_m: final position residual [m].
        rotation_error_rad: final rotation residual [rad].
        iterations: total iterations over all starts.
        attempts: starts used (1 = converged from the seed).
        time_s: solve time [s].
    """

    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    attempts: int
    time_s: float


def _solve_from(
    wam: WamModel,
    data: pin.Data,
    fid: int,
    M_target: pin.SE3,
    q0: np.ndarray,
    cfg: IKConfig,
    mid: np.ndarray,
    inv_range2: np.ndarray,
    deadline: float,
    max_iters: int,
    probe_at: int = 0,
    probe: Callable[[], bool] | None = None,
):
    """One DLS run from ``q0`` of at most ``max_iters`` iterations.

    ``probe`` (if given) is asked once, when iteration ``probe_at`` has not converged; the run
    stops there when it answers False.

    Returns:
        (converged, q, err_pos, err_rot, iterations).
    """
    model = wam.model
    lo, hi = wam.lower_rad, wam.upper_rad
    q = np.clip(q0, lo, hi)
    best_norm = np.inf
    best_q = q
    best_e = None
    last_improve = 0
    tol_p2 = cfg.tol_position_m**2
    tol_r2 = cfg.tol_rotation_rad**2
    it = 0
    for it in range(1, max_iters + 1):
        # one forward pass (computeJointJacobians updates data.oMi) for the pose and the Jacobian
        pin.computeJointJacobians(model, data, q)
        M = pin.updateFramePlacement(model, data, fid)
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL)
        dM = M.actInv(M_target)  # T(q)^-1 T_target
        e = pin.log6(dM).vector
        # Convergence: test the actual position / rotation residuals (cheap on dM).
        p_err2 = float(dM.translation @ dM.translation)
        r_err2 = float(e[3:] @ e[3:])
        if p_err2 < tol_p2 and r_err2 < tol_r2:
            return True, q, np.sqrt(p_err2), np.sqrt(r_err2), it
        n2 = float(e @ e)
        if n2 < best_norm * 0.98:
            best_norm, best_q, best_e, last_improve = n2, q, (p_err2, r_err2), it
        elif it - last_improve > cfg.stall_iters:
            break
        if time.perf_counter() > deadline:
            break
        if it == probe_at and probe is not None and not probe():
            break
        # d e / d q = −Jlog6(dM⁻¹)·J (pinocchio IK example); Je is its negative, so the DLS step
        # Δq = −(de/dq)ᵀ(…)⁻¹ e becomes +Jeᵀ(…)⁻¹ e.
        Je = pin.Jlog6(dM.inverse()) @ J
        JJt = Je @ Je.T
        JJt.flat[::7] += cfg.damping + n2  # + λI
        # (JeJeᵀ + λI) is symmetric positive definite: LAPACK's Cholesky solver (dposv) takes a
        # quarter of numpy.linalg.solve's per-call time at this size, which dominates here
        grad = -(q - mid) * inv_range2  # ascent direction of "away from limits"
        rhs = np.empty((6, 2))
        rhs[:, 0] = e
        rhs[:, 1] = Je @ grad
        _c, y, info = _dposv(JJt, rhs)
        if info != 0:
            y = np.linalg.solve(JJt, rhs)
        # the step, plus the nullspace projection (I − Jeᵀ(JeJeᵀ+λI)⁻¹Je)·grad of the gradient
        # (from the same solve, without forming the 7×7 projector)
        dq = Je.T @ y[:, 0]
        if cfg.nullspace_gain > 0.0:
            dq += cfg.nullspace_gain * (grad - Je.T @ y[:, 1])
        m = float(np.abs(dq).max())
        if m > cfg.max_step_rad:
            dq *= cfg.max_step_rad / m
        q = (q + dq).clip(lo, hi)
    if best_e is None:
        return False, q, np.inf, np.inf, it
    return False, best_q, np.sqrt(best_e[0]), np.sqrt(best_e[1]), it


def solve_ik(
    wam: WamModel,
    T_base_target: np.ndarray,
    q_seed,
    config: IKConfig | None = None,
    frame: str = "camera",
    rng: np.random.Generator | None = None,
) -> IKResult:
    """Joint configuration that puts ``frame`` at ``T_base_target``.

    Args:
        wam: the model.
        T_base_target: 4×4 target pose of ``frame`` in the base frame.
        q_seed: (7,) start configuration, normally the current one (the solver prefers the
            solution nearest to it).
        config: solver settings.
        frame: ``"flange"`` or ``"camera"``.
        rng: random generator for restarts (default: a fresh unseeded one).

    Returns:
        :class:`IKResult`.

    Raises:
        IKError: no start converged within the budget; carries the best residual.
        KinematicsError: bad ``q_seed`` or ``frame``.
    """
    t0 = time.perf_counter()
    cfg = config or IKConfig()
    q_seed = wam.check_q(q_seed, "q_seed")
    T = np.asarray(T_base_target, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise IKError(f"target must be a finite 4x4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise IKError("target rotation is not a proper rotation matrix")
    fid = wam.frame_id(frame)
    data = wam.data
    M_target = pin.SE3(T)
    rng = rng if rng is not None else np.random.default_rng()
    mid = 0.5 * (wam.lower_rad + wam.upper_rad)
    inv_range2 = 1.0 / (wam.upper_rad - wam.lower_rad) ** 2
    deadline = t0 + cfg.time_budget_s
    best = (np.inf, np.inf, None)
    iterations = 0
    attempts = 0
    q0 = q_seed
    exact_starts: list[np.ndarray] | None = None  # closed-form starts, swept after the seed's

    def sweep_finds_some() -> bool:
        nonlocal exact_starts
        exact_starts = _exact_starts(wam, T, frame, q_seed, cfg)
        return bool(exact_starts)

    while True:
        attempts += 1
        cap = cfg.max_iters
        if cfg.max_total_iters:
            cap = min(cap, cfg.max_total_iters - iterations)
        probe = sweep_finds_some if cfg.analytic_restarts and attempts == 1 else None
        ok, q, ep, er, it = _solve_from(
            wam, data, fid, M_target, q0, cfg, mid, inv_range2, deadline, cap,
            cfg.sweep_after_iters, probe,
        )  # fmt: skip
        iterations += it
        if ok:
            return IKResult(
                q.copy(), float(ep), float(er), iterations, attempts, time.perf_counter() - t0
            )
        if ep + er < best[0] + best[1]:
            best = (ep, er, q.copy())
        if cfg.analytic_restarts and attempts == 1:
            if exact_starts is None:  # the seeded start stalled before the probe
                exact_starts = _exact_starts(wam, T, frame, q_seed, cfg)
            if not exact_starts:
                raise _not_converged(
                    frame, attempts, iterations, t0, best, cfg,
                    f"no configuration within the joint limits reaches the pose (closed-form "
                    f"sweep of {cfg.swivel_samples} swivel angles)",
                )  # fmt: skip
        if attempts > cfg.max_restarts or time.perf_counter() > deadline:
            break
        if cfg.max_total_iters and iterations >= cfg.max_total_iters:
            break
        q0 = exact_starts.pop(0) if exact_starts else wam.random_q(rng)
    raise _not_converged(frame, attempts, iterations, t0, best, cfg)


def _exact_starts(
    wam: WamModel, T_base_target: np.ndarray, frame: str, q_seed: np.ndarray, cfg: IKConfig
) -> list[np.ndarray]:
    """The closed-form solutions of the target nearest ``q_seed`` (max-norm), nearest first."""
    T_base_flange = T_base_target
    if frame == "camera":
        T_base_flange = T_base_target @ np.linalg.inv(wam.T_flange_camera)
    sols = swivel_solutions(wam, T_base_flange, cfg.swivel_samples)
    if len(sols) == 0:
        return []
    order = np.argsort(np.abs(sols - q_seed).max(axis=1), kind="stable")[: cfg.analytic_starts]
    return [sols[i] for i in order]


def _not_converged(
    frame: str,
    attempts: int,
    iterations: int,
    t0: float,
    best: tuple,
    cfg: IKConfig,
    why: str = "",
) -> IKError:
    head = f"IK did not converge for frame {frame!r} after {attempts} starts in "
    if why:
        head = f"IK: {why}; the seeded start stopped after "
    return IKError(
        f"{head}{(time.perf_counter() - t0) * 1e3:.1f} ms: best residual {best[0]:.3g} m / "
        f"{best[1]:.3g} rad, tolerance {cfg.tol_position_m:g} m / {cfg.tol_rotation_rad:g} rad",
        position_error_m=best[0],
        rotation_error_rad=best[1],
        q_best=best[2],
        attempts=attempts,
        iterations=iterations,
    )


_P = ParamSpec("_P")


def _in_world_frame(
    solve: Callable[Concatenate[WamModel, np.ndarray, _P], IKResult],
) -> Callable[Concatenate[WamModel, np.ndarray, _P], IKResult]:
    """``solve`` for a target in the world frame; the other arguments keep ``solve``'s types."""

    def solve_ik_world(
        wam: WamModel, T_world_target: np.ndarray, /, *args: _P.args, **kwargs: _P.kwargs
    ) -> IKResult:
        """:func:`solve_ik` for a target in the world frame (``T_base_world · T_world_target``).

        Args:
            wam: the model.
            T_world_target: 4×4 target pose of ``frame`` in the world frame.
            *args, **kwargs: the other arguments of :func:`solve_ik` (``q_seed``, ``config``,
                ``frame``, ``rng``), forwarded unchanged and type-checked as its own.

        Returns:
            :class:`IKResult`.

        Raises:
            IKError, KinematicsError: as :func:`solve_ik`.
        """
        T = np.asarray(T_world_target, dtype=np.float64)
        if T.shape != (4, 4):
            raise IKError(f"target must be a 4x4 pose, got shape {T.shape}")
        return solve(wam, wam.T_base_world @ T, *args, **kwargs)

    solve_ik_world.__qualname__ = "solve_ik_world"
    return solve_ik_world


solve_ik_world = _in_world_frame(solve_ik)


__all__ = ["IKConfig", "IKResult", "solve_ik", "solve_ik_world", "pose_error"]
