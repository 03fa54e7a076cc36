"""The plan made for a path-checked reachability query, kept for the goal that follows it."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from plantnbv.arm_bridge.planning import PlanResult


class PlanCache:
    """The plan made for the last path-checked reachability query, for the goal that follows it.

    The planner asks ``arm/reachable`` with the goal's pose and pivot and then publishes that very
    goal, so the bridge would plan the same move twice. A plan is reused only for the same pose
    and pivot (exactly: the goal carries the queried values), from a configuration within
    ``q_tol_rad`` of the one it was planned from, with the arm at rest, and within ``max_age_s``.

    Args:
        q_tol_rad: largest joint difference from the planned start [rad].
        max_age_s: how long a plan stays valid [s].
        clock: monotonic time [s] (injectable for tests).
    """

    def __init__(
        self,
        q_tol_rad: float = 1e-6,
        max_age_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.q_tol_rad = float(q_tol_rad)
        self.max_age_s = float(max_age_s)
        self.clock = clock
        self.hits = 0
        self._lock = threading.Lock()
        self._entry: tuple[float, np.ndarray, np.ndarray, np.ndarray, PlanResult] | None = None
        self._starts: tuple[bytes, dict[float, np.ndarray | None]] = (b"", {})

    def backed_off_start(
        self, q_start: np.ndarray, retreat_m: float, solve: Callable[[], np.ndarray | None]
    ) -> np.ndarray | None:
        """The IK solution of the start view backed off by ``retreat_m`` (None: out of reach).

        Every goal planned from one start (the planner's reachability questions of one plan)
        backs off the same start pose by the same distances, so ``solve`` runs once per start
        configuration and distance; a new start configuration forgets the old ones.
        """
        key = np.asarray(q_start, dtype=np.float64).tobytes()
        with self._lock:
            k, memo = self._starts
            if k != key:
                memo = {}
                self._starts = (key, memo)
            if retreat_m in memo:
                q = memo[retreat_m]
                return None if q is None else q.copy()
        q = solve()
        with self._lock:
            memo[retreat_m] = None if q is None else q.copy()
        return q

    def put(self, q_start, T_world_camera, pivot_m, plan: PlanResult) -> None:
        """Remember ``plan`` (from ``q_start`` at rest to ``T_world_camera`` about ``pivot_m``)."""
        entry = (
            self.clock(),
            np.array(q_start, dtype=np.float64),
            np.array(T_world_camera, dtype=np.float64),
            np.array(pivot_m, dtype=np.float64),
            plan,
        )
        with self._lock:
            self._entry = entry

    def get(self, q_start, dq_start, T_world_camera, pivot_m) -> PlanResult | None:
        """The remembered plan if it is valid for this start state and goal, else None."""
        with self._lock:
            entry = self._entry
        if entry is None or pivot_m is None:
            return None
        t, q0, T0, p0, plan = entry
        if self.clock() - t > self.max_age_s or np.any(np.asarray(dq_start) != 0.0):
            return None
        if not (
            np.array_equal(T0, np.asarray(T_world_camera, dtype=np.float64))
            and np.array_equal(p0, np.asarray(pivot_m, dtype=np.float64))
            and float(np.max(np.abs(q0 - np.asarray(q_start, dtype=np.float64)))) <= self.q_tol_rad
        ):
            return None
        self.hits += 1
        return plan
