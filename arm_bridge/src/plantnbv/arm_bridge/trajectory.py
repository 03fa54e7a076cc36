"""Time-synchronised joint-space trajectories with velocity and acceleration limits.

All joints move along the straight line ``q(t) = q0 + s(t)·(q1 − q0)`` with one scalar
trapezoidal velocity profile ``s(t)`` (accelerate, cruise, decelerate; a triangle when the cruise
phase vanishes) — the classic synchronised point-to-point profile (Biagiotti & Melchiorri,
*Trajectory Planning for Automatic Machines and Robots*, 2008, §3.2 and §5.1). The profile's
bounds are ``ṡ ≤ min_i v_i/|Δq_i|`` and ``s̈ ≤ min_i a_i/|Δq_i|``, so every joint stays within its
own limits and all joints start and stop together; the path stays a straight line in joint space,
which makes checking it simple and the motion predictable. This is what libbarrett's ``moveTo``
does with its defaults 0.5 rad/s and 0.5 rad/s².

A motion that must start from a non-zero velocity (a preempted goal) first brakes along its
current direction at the acceleration limit (:func:`plan_stop`) and then runs the rest-to-rest
profile from where it stopped (:func:`plan_from_state`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError, TrajectoryError
from plantnbv.arm_bridge.model import N_JOINTS
from plantnbv.common.messages import ReasonCode

REST_SPEED_RAD_S = 1e-9
"""Below this speed on every joint a state is at rest and no braking is planned."""


def _vec7(value, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(N_JOINTS, float(arr))
    if arr.shape != (N_JOINTS,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ArmConfigError(
            f"{name} must be a positive number or {N_JOINTS} positive values, got {value!r}"
        )
    return tuple(float(v) for v in arr)


@dataclasses.dataclass(frozen=True)
class TrajectoryLimits:
    """Motion limits and sampling.

    Attributes:
        max_velocity_rad_s: per-joint velocity limit [rad/s] (a scalar applies to all joints).
        max_acceleration_rad_s2: per-joint acceleration limit [rad/s²].
        command_rate_hz: sampling rate of the streamed setpoints [Hz].
    """

    max_velocity_rad_s: tuple = (0.5,) * N_JOINTS
    max_acceleration_rad_s2: tuple = (0.5,) * N_JOINTS
    command_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "max_velocity_rad_s", _vec7(self.max_velocity_rad_s, "max_velocity_rad_s")
        )
        object.__setattr__(
            self,
            "max_acceleration_rad_s2",
            _vec7(self.max_acceleration_rad_s2, "max_acceleration_rad_s2"),
        )
        r = self.command_rate_hz
        if not (isinstance(r, int | float) and math.isfinite(r) and 1.0 <= r <= 1000.0):
            raise ArmConfigError(f"command_rate_hz must be in [1, 1000] Hz, got {r!r}")

    @property
    def v(self) -> np.ndarray:
        """Velocity limits (7,) [rad/s]."""
        return np.array(self.max_velocity_rad_s)

    @property
    def a(self) -> np.ndarray:
        """Acceleration limits (7,) [rad/s²]."""
        return np.array(self.max_acceleration_rad_s2)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A sampled joint trajectory.

    Attributes:
        t_s: (N,) sample times from the start [s], strictly increasing, ``t_s[0] == 0``.
        q_rad: (N, 7) positions [rad].
        dq_rad_s: (N, 7) velocities [rad/s].
    """

    t_s: np.ndarray
    q_rad: np.ndarray
    dq_rad_s: np.ndarray

    @property
    def duration_s(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t_s[-1])

    @property
    def q_end(self) -> np.ndarray:
        """Final configuration (7,)."""
        return self.q_rad[-1]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Linear interpolation of (q, dq) at time ``t`` [s] (clamped to the ends)."""
        if t <= 0.0:
            return self.q_rad[0].copy(), self.dq_rad_s[0].copy()
        if t >= self.t_s[-1]:
            return self.q_rad[-1].copy(), self.dq_rad_s[-1].copy()
        i = int(np.searchsorted(self.t_s, t, side="right")) - 1
        w = (t - self.t_s[i]) / (self.t_s[i + 1] - self.t_s[i])
        q = (1 - w) * self.q_rad[i] + w * self.q_rad[i + 1]
        dq = (1 - w) * self.dq_rad_s[i] + w * self.dq_rad_s[i + 1]
        return q, dq

    def concat(self, other: Trajectory) -> Trajectory:
        """This trajectory followed by ``other`` (whose first sample must equal our last)."""
        if not np.allclose(self.q_rad[-1], other.q_rad[0], atol=1e-9):
            raise TrajectoryError("concat: trajectories do not meet at the same configuration")
        t = np.concatenate([self.t_s, other.t_s[1:] + self.t_s[-1]])
        return Trajectory(
            t,
            np.vstack([self.q_rad, other.q_rad[1:]]),
            np.vstack([self.dq_rad_s, other.dq_rad_s[1:]]),
        )


def _check(q, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
        raise TrajectoryError(
            f"{name} must be {N_JOINTS} finite values, got {np.asarray(q).tolist()}"
        )
    return q


def _sample_times(duration_s: float, rate_hz: float) -> np.ndarray:
    dt = 1.0 / rate_hz
    n = int(math.floor(duration_s / dt + 1e-9))
    t = np.arange(n + 1) * dt
    if duration_s - t[-1] > 1e-9:
        t = np.append(t, duration_s)
    return t


def trapezoid_profile(
    v_max: float, a_max: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Scalar rest-to-rest profile ``s: [0, T] → [0, 1]`` (Biagiotti & Melchiorri 2008, eq. 3.8).

    Args:
        v_max: bound on ṡ [1/s].
        a_max: bound on s̈ [1/s²].
        t: times at which to evaluate [s]; None-safe only for arrays.

    Returns:
        ``(s, ṡ, T)`` with ``T`` the profile duration.
    """
    if v_max * v_max / a_max >= 1.0:  # triangle: peak velocity sqrt(a) never reaches v_max
        t_a = math.sqrt(1.0 / a_max)
        v_peak = a_max * t_a
        T = 2.0 * t_a
    else:
        t_a = v_max / a_max
        v_peak = v_max
        T = t_a + 1.0 / v_max
    t = np.clip(t, 0.0, T)
    s = np.empty_like(t)
    ds = np.empty_like(t)
    acc = t < t_a
    dec = t > T - t_a
    cru = ~(acc | dec)
    s[acc] = 0.5 * a_max * t[acc] ** 2
    ds[acc] = a_max * t[acc]
    s[cru] = 0.5 * a_max * t_a**2 + v_peak * (t[cru] - t_a)
    ds[cru] = v_peak
    tr = T - t[dec]
    s[dec] = 1.0 - 0.5 * a_max * tr**2
    ds[dec] = a_max * tr
    return s, ds, T


def plan_joint_trajectory(q_start, q_goal, limits: TrajectoryLimits) -> Trajectory:
    """Rest-to-rest, time-synchronised trapezoidal trajectory sampled at the command rate.

    Args:
        q_start: (7,) start configuration [rad].
        q_goal: (7,) goal configuration [rad].
        limits: velocity / acceleration limits and command rate.

    Returns:
        :class:`Trajectory` from ``q_start`` to exactly ``q_goal`` (last sample), zero velocity at
        both ends.

    Raises:
        TrajectoryError: non-finite or wrongly shaped input.
    """
    q0 = _check(q_start, "q_start")
    q1 = _check(q_goal, "q_goal")
    delta = q1 - q0
    mag = np.abs(delta)
    if float(np.max(mag)) < 1e-12:
        return Trajectory(np.zeros(1), q1[None].copy(), np.zeros((1, N_JOINTS)))
    moving = mag > 1e-12
    v_s = float(np.min(limits.v[moving] / mag[moving]))
    a_s = float(np.min(limits.a[moving] / mag[moving]))
    _, _, T = trapezoid_profile(v_s, a_s, np.zeros(1))
    t = _sample_times(T, limits.command_rate_hz)
    s, ds, _ = trapezoid_profile(v_s, a_s, t)
    s[-1], ds[-1] = 1.0, 0.0
    q = np.clip(q0 + s[:, None] * delta, np.minimum(q0, q1), np.maximum(q0, q1))
    q[-1] = q1  # exact goal, no rounding
    dq = ds[:, None] * delta
    return Trajectory(t, q, dq)


def plan_stop(q, dq, limits: TrajectoryLimits) -> Trajectory:
    """Brake from velocity ``dq`` to rest along the current direction at the acceleration limit.

    All joints decelerate uniformly and stop together after ``T = max_i |dq_i| / a_i``.

    Returns:
        :class:`Trajectory` starting at ``(q, dq)`` and ending at rest.
    """
    q = _check(q, "q")
    dq = _check(dq, "dq")
    if float(np.max(np.abs(dq))) < REST_SPEED_RAD_S:
        return Trajectory(np.zeros(1), q[None].copy(), np.zeros((1, N_JOINTS)))
    T = float(np.max(np.abs(dq) / limits.a))
    t = _sample_times(T, limits.command_rate_hz)
    if len(t) == 1:  # a braking shorter than the time resolution still starts at dq
        t = np.array([0.0, T])
    frac = 1.0 - t / T
    qs = q + dq[None] * (t - 0.5 * t * t / T)[:, None]
    dqs = dq[None] * frac[:, None]
    dqs[-1] = 0.0
    return Trajectory(t, qs, dqs)


def plan_from_state(q, dq, q_goal, limits: TrajectoryLimits) -> Trajectory:
    """Trajectory to ``q_goal`` from a possibly moving state: brake, then rest-to-rest."""
    stop = plan_stop(q, dq, limits)
    return stop.concat(plan_joint_trajectory(stop.q_end, q_goal, limits))


class LimitViolation(NamedTuple):
    """One way a trajectory breaks its limits: the typed cause and the text for people."""

    code: ReasonCode
    text: str

    def __str__(self) -> str:
        return self.text


def check_trajectory_limits(
    traj: Trajectory,
    limits: TrajectoryLimits,
    lower_rad: np.ndarray,
    upper_rad: np.ndarray,
    tol: float = 1e-6,
) -> list[LimitViolation]:
    """Independent check of a sampled trajectory against position, velocity and acceleration limits.

    Velocities are checked on the samples and on finite differences of the positions; the
    accelerations on finite differences of the velocity samples.

    Returns:
        The violations, position first (empty when the trajectory is within limits).
    """
    out: list[LimitViolation] = []
    q, dq, t = traj.q_rad, traj.dq_rad_s, traj.t_s
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(t))):
        return [LimitViolation(ReasonCode.NON_FINITE, "non-finite values in trajectory")]
    if np.any(q < lower_rad - tol) or np.any(q > upper_rad + tol):
        j = int(np.argmax(np.max(np.maximum(lower_rad - q, q - upper_rad), axis=0)))
        out.append(
            LimitViolation(
                ReasonCode.JOINT_LIMITS,
                f"position limit: joint J{j + 1} leaves [{lower_rad[j]}, {upper_rad[j]}]",
            )
        )
    v = limits.v
    a = limits.a
    if np.any(np.abs(dq) > v * (1 + tol) + tol):
        out.append(
            LimitViolation(
                ReasonCode.VELOCITY_LIMITS,
                f"velocity limit: max |dq| {np.max(np.abs(dq), axis=0).round(4).tolist()} > {list(v)}",
            )
        )
    if len(t) > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            out.append(
                LimitViolation(ReasonCode.BAD_GOAL, "sample times are not strictly increasing")
            )
            return out
        vfd = np.diff(q, axis=0) / dt[:, None]
        if np.any(np.abs(vfd) > v * (1 + tol) + tol):
            out.append(
                LimitViolation(
                    ReasonCode.VELOCITY_LIMITS,
                    "velocity limit exceeded between samples (finite difference of positions)",
                )
            )
        afd = np.diff(dq, axis=0) / dt[:, None]
        if np.any(np.abs(afd) > a * (1 + tol) + tol):
            out.append(
                LimitViolation(
                    ReasonCode.ACCELERATION_LIMITS,
                    f"acceleration limit: max |ddq| {np.max(np.abs(afd), axis=0).round(4).tolist()}"
                    f" > {list(a)}",
                )
            )
    return out
