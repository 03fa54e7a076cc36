"""Camera pose of a frame from the arm's state stream (pure core of the node's pose stamping).

:class:`PoseTracker` keeps the recent :class:`~plantnbv.common.messages.ArmState` samples and
answers, for a frame's acquisition time, the camera pose (interpolated between the two states
around that time: linear in translation, geodesic in rotation) and whether the arm was settled
(status not ``moving``/``fault`` and every joint speed below ``settle_dq_rad_s`` for at least
``settle_time_s`` before the frame).

A state stamped further in the future than ``max_future_s`` (a wrong clock, or a forged state)
is refused and counted in ``future``: were it kept, every later honest state would look older
than it and be dropped, freezing the pose until the wall clock caught up with the bad stamp.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from plantnbv.common.geometry import rotation_about_axis
from plantnbv.common.messages import ArmState, ArmStatus
from plantnbv.common.timeutil import now_ns
from plantnbv.edge.errors import InputError


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Axis·angle vector of a rotation matrix (inverse of Rodrigues' formula), angle in [0, π]."""
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-9:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # near π: axis from the symmetric part R = 2aaᵀ − I
        M = (R + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * np.sin(theta))
    return np.asarray(w * theta, dtype=np.float64)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose a fraction ``alpha`` ∈ [0, 1] of the way from ``T0`` to ``T1``.

    Translation linearly, rotation along the geodesic ``R0·exp(α·log(R0ᵀR1))`` (the SLERP of the
    rotation, Shoemake 1985).
    """
    a = float(np.clip(alpha, 0.0, 1.0))
    R0, R1 = T0[:3, :3], T1[:3, :3]
    w = rotation_log(R0.T @ R1)
    angle = float(np.linalg.norm(w))
    R = R0 if angle < 1e-12 else R0 @ rotation_about_axis(w / angle, a * angle)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (1.0 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


@dataclass(frozen=True)
class PoseAt:
    """Answer of :meth:`PoseTracker.pose_at`."""

    T_world_camera: np.ndarray | None  # None: no arm state yet
    arm_state_seq: int  # seq of the nearer of the two states used (-1: none)
    settled: bool
    age_s: float  # frame time − newest state time [s] (negative: frame older than the state)


class PoseTracker:
    """Recent arm states → camera pose and settledness at a given time. Thread-safe.

    Args:
        settle_time_s: how long the arm must have been still before a frame counts as settled [s].
        settle_dq_rad_s: joint speed below which a joint counts as still [rad/s].
        history_s: how much state history to keep for interpolation [s].
        max_future_s: clock skew allowed between the arm's host and this one: a state stamped
            later than now + ``max_future_s`` is refused [s].
        clock_ns: the clock "now" is read from (tests pass a fake one).
    """

    def __init__(
        self,
        settle_time_s: float = 0.3,
        settle_dq_rad_s: float = 0.01,
        history_s: float = 2.0,
        max_future_s: float = 0.5,
        clock_ns: Callable[[], int] = now_ns,
    ) -> None:
        if not settle_time_s >= 0:
            raise InputError(f"settle_time_s must be >= 0 s, got {settle_time_s}")
        if not settle_dq_rad_s > 0:
            raise InputError(f"settle_dq_rad_s must be > 0 rad/s, got {settle_dq_rad_s}")
        if not max_future_s >= 0:
            raise InputError(f"max_future_s must be >= 0 s, got {max_future_s}")
        self.settle_ns = int(settle_time_s * 1e9)
        self.max_future_ns = int(max_future_s * 1e9)
        self._clock_ns = clock_ns
        self.settle_dq = float(settle_dq_rad_s)
        self.history_ns = int(history_s * 1e9)
        self._lock = threading.Lock()
        self._states: deque[tuple[int, np.ndarray, int]] = (
            deque()
        )  # (stamp_ns, T, seq), stamps increasing
        self._last_unsettled_ns: int | None = None  # newest state that was moving
        self._latest_status = ""
        self.received = 0
        self.out_of_order = 0
        self.future = 0

    @property
    def has_state(self) -> bool:
        with self._lock:
            return bool(self._states)

    def update(self, state: ArmState) -> bool:
        """Add an arm state; False if refused (older than the newest, or from the future)."""
        stamp = int(state.stamp_ns)
        T = np.asarray(state.T_world_camera, dtype=np.float64)
        dq = np.asarray(state.dq_rad_s, dtype=np.float64)
        moving = state.status in (ArmStatus.MOVING, ArmStatus.FAULT) or not np.all(
            np.abs(dq) < self.settle_dq
        )
        if stamp > self._clock_ns() + self.max_future_ns:
            with self._lock:
                self.future += 1
            return False
        with self._lock:
            if self._states and stamp < self._states[-1][0]:
                self.out_of_order += 1
                return False
            self.received += 1
            self._states.append((stamp, T, int(state.seq)))
            if moving:
                self._last_unsettled_ns = stamp
            self._latest_status = state.status
            while len(self._states) > 2 and self._states[1][0] < stamp - self.history_ns:
                self._states.popleft()
        return True

    def pose_at(self, stamp_ns: int) -> PoseAt:
        """Camera pose and settledness at time ``stamp_ns`` (no extrapolation past the ends)."""
        with self._lock:
            if not self._states:
                return PoseAt(None, -1, True, 0.0)
            states = self._states
            newest = states[-1]
            age_s = (stamp_ns - newest[0]) / 1e9
            if stamp_ns >= newest[0]:
                T, seq = newest[1].copy(), newest[2]
            elif stamp_ns <= states[0][0]:
                T, seq = states[0][1].copy(), states[0][2]
            else:
                # newest-first scan: frames are usually newer than all but the last few states
                i = len(states) - 1
                while i > 0 and states[i - 1][0] > stamp_ns:
                    i -= 1
                (t0, T0, s0), (t1, T1, s1) = states[i - 1], states[i]
                alpha = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 1.0
                T = interpolate_pose(T0, T1, alpha)
                seq = s1 if alpha >= 0.5 else s0
            if self._latest_status == ArmStatus.FAULT:
                settled = False
            elif self._last_unsettled_ns is None:
                settled = True  # never seen moving: at rest since the first state
            else:
                settled = stamp_ns - self._last_unsettled_ns >= self.settle_ns
            return PoseAt(T, seq, bool(settled), age_s)


class FramePoser:
    """Which pose a frame is stamped with, and which pose the simulator renders from.

    The rules, in order: a frame the source rendered from a pose it asked for carries that pose
    (and its settledness); else, unless ``pose_source`` is ``camera``, the arm's pose at the
    frame's time once an arm state has arrived; else the configured ``default_pose`` when
    ``pose_source`` is ``arm``; else the camera's own pose (settled unless it says otherwise);
    else ``default_pose``; else the identity. Thread-safe (the simulator asks from its thread).

    Args:
        tracker: the arm states received.
        pose_source: ``auto``, ``arm`` or ``camera``.
        default_pose: 4×4 ``T_world_camera`` to use without an arm state (None: none).
    """

    def __init__(self, tracker: PoseTracker, pose_source: str, default_pose: Any = None) -> None:
        self.tracker = tracker
        self.pose_source = pose_source
        self.default_pose = (
            None if default_pose is None else np.asarray(default_pose, dtype=np.float64)
        )
        self._rendered: PoseAt | None = None
        self._lock = threading.Lock()

    def _use_arm(self) -> bool:
        return self.pose_source != "camera" and self.tracker.has_state

    def for_render(self, now: int | None = None) -> np.ndarray | None:
        """The pose a simulated camera renders its next frame from (None: its start pose)."""
        rendered = (
            self.tracker.pose_at(now_ns() if now is None else now) if self._use_arm() else None
        )
        with self._lock:
            self._rendered = rendered
        if rendered is not None:
            return rendered.T_world_camera
        return self.default_pose if self.pose_source == "arm" else None

    def for_frame(
        self,
        stamp_ns: int,
        T_world_camera: np.ndarray | None,
        arm_settled: bool | None,
        pose_from_provider: bool,
    ) -> tuple[np.ndarray, bool, int]:
        """``(T_world_camera, arm_settled, arm_state_seq)`` of a camera frame.

        Args:
            stamp_ns: the frame's acquisition time.
            T_world_camera: the pose the camera itself reports (None: none).
            arm_settled: what the camera says of the arm's rest (None: nothing).
            pose_from_provider: the source rendered from :meth:`for_render`'s pose.
        """
        if pose_from_provider:
            with self._lock:
                rendered = self._rendered
            if rendered is not None and rendered.T_world_camera is not None:
                T = np.asarray(T_world_camera, dtype=np.float64)
                return T, rendered.settled, rendered.arm_state_seq
        if self._use_arm():
            pa = self.tracker.pose_at(stamp_ns)
            if pa.T_world_camera is not None:
                return pa.T_world_camera, pa.settled, pa.arm_state_seq
        if self.pose_source == "arm" and self.default_pose is not None:
            return self.default_pose, True, -1
        if T_world_camera is not None:
            settled = True if arm_settled is None else bool(arm_settled)
            return np.asarray(T_world_camera, dtype=np.float64), settled, -1
        if self.default_pose is not None:
            return self.default_pose, True, -1
        return np.eye(4), True, -1
