"""A simulated Barrett WAM: a rate-limited position-controlled arm with a heartbeat.

The sim integrates streamed setpoints at ``rate_hz`` (≥ 100 Hz): between setpoints it extrapolates
the last one with its feed-forward velocity (for at most ``extrapolate_s``), and tracks the result
with a velocity command that is feed-forward plus a correction bounded by the braking law
``|v| ≤ √(2·a·|e|)`` (time-optimal approach to a point; Biagiotti & Melchiorri 2008, §3.2), then
clipped to the joint's velocity and acceleration limits — an ideal position servo with the WAM's
rate limits. When setpoints stop for longer than ``heartbeat_timeout_s`` while a motion is active,
the arm brakes at its acceleration limit and latches ``fault`` (like the real WAM's streamed mode,
which drops after ~0.3 s without messages) until :meth:`clear_fault`.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np

from plantnbv.arm_bridge.arm import ARMS, Arm, ArmReading, DriverContext, check_setpoint
from plantnbv.arm_bridge.errors import ArmConfigError, ArmDriverError
from plantnbv.arm_bridge.model import (
    DEFAULT_START_Q_RAD,
    N_JOINTS,
    WAM7_LOWER_RAD,
    WAM7_UPPER_RAD,
)
from plantnbv.common.messages import ArmStatus
from plantnbv.common.rate import Rate, Worker
from plantnbv.common.timeutil import now_ns


@dataclasses.dataclass(frozen=True)
class SimWAMConfig:
    """Simulated WAM settings.

    Attributes:
        rate_hz: integration rate [Hz] (≥ 100).
        max_velocity_rad_s: joint velocity limit of the simulated hardware [rad/s].
        max_acceleration_rad_s2: joint acceleration limit [rad/s²].
        heartbeat_timeout_s: stop and fault after this long without setpoints during motion [s].
        extrapolate_s: how long a setpoint is extrapolated with its velocity [s].
        reach_tolerance_rad: |q − setpoint| below which a motion counts as reached [rad].
        still_velocity_rad_s: |dq| below which the arm counts as still [rad/s].
    """

    rate_hz: float = 250.0
    max_velocity_rad_s: float = 1.5
    max_acceleration_rad_s2: float = 10.0
    heartbeat_timeout_s: float = 0.3
    extrapolate_s: float = 0.05
    reach_tolerance_rad: float = 1e-5
    still_velocity_rad_s: float = 1e-3

    def __post_init__(self) -> None:
        if not (isinstance(self.rate_hz, int | float) and 100.0 <= self.rate_hz <= 2000.0):
            raise ArmConfigError(
                f"SimWAMConfig.rate_hz must be in [100, 2000] Hz, got {self.rate_hz!r}"
            )
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ArmConfigError(f"SimWAMConfig.{f.name} must be > 0, got {v!r}")


@ARMS.register("sim")
class SimWAM(Arm):
    """Simulated WAM (see module docstring).

    Args:
        q0_rad: start configuration (default :data:`DEFAULT_START_Q_RAD`).
        config: :class:`SimWAMConfig`.
        lower_rad, upper_rad: joint limits; setpoints outside are rejected.
        threaded: run the integrator in a background thread after :meth:`connect`; with
            ``False`` the owner calls :meth:`step` (deterministic tests).
        clock: monotonic clock in seconds (injectable for tests).
    """

    def __init__(
        self,
        q0_rad=DEFAULT_START_Q_RAD,
        config: SimWAMConfig | None = None,
        lower_rad=WAM7_LOWER_RAD,
        upper_rad=WAM7_UPPER_RAD,
        threaded: bool = True,
        clock=time.monotonic,
    ) -> None:
        self.config = config or SimWAMConfig()
        self.lower = np.asarray(lower_rad, dtype=np.float64)
        self.upper = np.asarray(upper_rad, dtype=np.float64)
        q0 = np.asarray(q0_rad, dtype=np.float64)
        if q0.shape != (N_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ArmConfigError(f"q0_rad must be {N_JOINTS} finite values, got {q0_rad!r}")
        if np.any(q0 < self.lower - 1e-9) or np.any(q0 > self.upper + 1e-9):
            raise ArmConfigError(f"q0_rad {q0.tolist()} is outside the joint limits")
        self.clock = clock
        self.threaded = threaded
        self._lock = threading.Lock()
        self._q = q0.copy()
        self._dq = np.zeros(N_JOINTS)
        self._sp_q: np.ndarray | None = None
        self._sp_dq = np.zeros(N_JOINTS)
        self._sp_time = 0.0
        self._goal_seq = -1
        self._status = ArmStatus.IDLE
        self._message = ""
        self._fault = False
        self._last_step: float | None = None
        self._worker = Worker(self._run, "SimWAM")
        self.steps = 0

    @classmethod
    def from_context(cls, ctx: DriverContext) -> SimWAM:
        """An in-process simulated WAM at the bridge's start configuration."""
        return cls(ctx.q0_rad, ctx.config.sim, ctx.lower_rad, ctx.upper_rad)

    # --- Arm API -------------------------------------------------------------------------------

    def connect(self) -> None:
        if self.threaded and not self._worker.running:
            self._last_step = self.clock()
            self._worker.start()

    def close(self) -> None:
        self._worker.stop()

    def state(self) -> ArmReading:
        with self._lock:
            return ArmReading(
                self._q.copy(),
                self._dq.copy(),
                self._status,
                self._message,
                now_ns(),
                self._goal_seq,
            )

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        q, dq = check_setpoint(
            q_rad, dq_rad_s, self.lower, self.upper, self.config.max_velocity_rad_s
        )
        with self._lock:
            if self._fault:
                raise ArmDriverError(f"arm is in fault ({self._message}); clear_fault() first")
            self._sp_q = q.copy()
            self._sp_dq = dq.copy()
            self._sp_time = self.clock()
            self._goal_seq = int(goal_seq)
            if self._status in (ArmStatus.IDLE, ArmStatus.REACHED):
                self._status = ArmStatus.MOVING

    def clear_fault(self) -> str:
        """Unlatch a fault; the arm holds where it stopped until the next setpoint."""
        with self._lock:
            was = self._message if self._fault else ""
            self._fault = False
            self._message = ""
            self._sp_q = None
            if self._status == ArmStatus.FAULT:
                self._status = ArmStatus.IDLE
        return f"fault cleared ({was})" if was else "no fault"

    @property
    def q(self) -> np.ndarray:
        """Current joint positions (copy)."""
        with self._lock:
            return self._q.copy()

    # --- integration ---------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.config.rate_hz
        rate = Rate(self.config.rate_hz, stop_event=self._worker.stop_event, clock=self.clock)
        while True:
            now = self.clock()
            dt = min(now - (self._last_step or now), 5 * period)
            self._last_step = now
            if dt > 0:
                self.step(dt, now)
            if not rate.sleep():
                break

    def step(self, dt_s: float, now_s: float | None = None) -> None:
        """Advance the simulation by ``dt_s`` seconds (``now_s``: clock time at the end)."""
        cfg = self.config
        now = self.clock() if now_s is None else now_s
        vmax, amax = cfg.max_velocity_rad_s, cfg.max_acceleration_rad_s2
        with self._lock:
            self.steps += 1
            q, dq = self._q, self._dq
            if self._fault or self._sp_q is None:
                target_v = np.zeros(N_JOINTS)  # hold: brake to rest
            else:
                age = now - self._sp_time
                active = bool(
                    np.any(np.abs(self._sp_dq) > 0.0)
                    or np.max(np.abs(self._sp_q - q)) > cfg.reach_tolerance_rad
                    or np.max(np.abs(dq)) > cfg.still_velocity_rad_s
                )
                if active and age > cfg.heartbeat_timeout_s:
                    self._fault = True
                    self._status = ArmStatus.FAULT
                    self._message = (
                        f"heartbeat lost: no setpoint for {age:.2f} s "
                        f"(> {cfg.heartbeat_timeout_s} s) during motion; stopped"
                    )
                    target_v = np.zeros(N_JOINTS)
                else:
                    ext = min(max(age + dt_s, 0.0), cfg.extrapolate_s)
                    ff = self._sp_dq if age + dt_s <= cfg.extrapolate_s else np.zeros(N_JOINTS)
                    ref = np.clip(self._sp_q + self._sp_dq * ext, self.lower, self.upper)
                    e = ref - (q + ff * dt_s)
                    corr = np.sign(e) * np.minimum(
                        np.abs(e) / dt_s, np.sqrt(2.0 * amax * np.abs(e))
                    )
                    target_v = ff + corr
            v = np.clip(target_v, dq - amax * dt_s, dq + amax * dt_s)
            v = np.clip(v, -vmax, vmax)
            q_new = np.clip(q + v * dt_s, self.lower, self.upper)
            self._dq = (q_new - q) / dt_s
            self._q = q_new
            if not self._fault and self._sp_q is not None:
                err = float(np.max(np.abs(self._sp_q - self._q)))
                still = float(np.max(np.abs(self._dq))) <= cfg.still_velocity_rad_s
                if err <= cfg.reach_tolerance_rad and still and not np.any(self._sp_dq):
                    self._status = ArmStatus.REACHED
                elif self._status != ArmStatus.IDLE or err > cfg.reach_tolerance_rad:
                    self._status = ArmStatus.MOVING
