"""Valid messages with plain defaults, for tests and benchmarks: give only the fields under test.

Each builder returns a message that passes the codec's validation; keyword arguments are wire
field names and replace the defaults.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from plantnbv.common.messages import ArmState, ArmStatus, Frame, NBVGoal


def frame(depth_m: np.ndarray | None = None, **fields: Any) -> Frame:
    """A Frame around ``depth_m`` (H×W float32 [m]; default 2×2 zeros).

    Width and height follow ``depth_m``; amplitude and flags are zeros of its shape, the pose is
    the identity and K a pinhole of focal length W centred on the image.
    """
    depth = np.zeros((2, 2), np.float32) if depth_m is None else np.asarray(depth_m, np.float32)
    h, w = depth.shape
    base: dict[str, Any] = {
        "seq": 0,
        "stamp_ns": time.time_ns(),
        "camera_id": "test",
        "width": w,
        "height": h,
        "K": np.array([[w, 0.0, w / 2], [0.0, w, h / 2], [0.0, 0.0, 1.0]]),
        "distortion": np.zeros(5),
        "depth_m": depth,
        "amplitude": np.zeros(depth.shape, np.float32),
        "flags": np.zeros(depth.shape, np.uint8),
        "T_world_camera": np.eye(4),
        "arm_settled": True,
    }
    return Frame(**(base | fields))


def arm_state(seq: int = 0, **fields: Any) -> ArmState:
    """An idle ArmState at q = 0 with the identity camera pose (stamp 1000 + seq ns)."""
    base: dict[str, Any] = {
        "seq": seq,
        "stamp_ns": 1_000 + seq,
        "q_rad": np.zeros(7),
        "dq_rad_s": np.zeros(7),
        "T_world_camera": np.eye(4),
        "status": ArmStatus.IDLE,
    }
    return ArmState(**(base | fields))


def nbv_goal(T_world_camera_goal: np.ndarray, **fields: Any) -> NBVGoal:
    """An NBVGoal to ``T_world_camera_goal``: goal 1 of planner "test", a zero turn about +z."""
    base: dict[str, Any] = {
        "seq": 1,
        "stamp_ns": time.time_ns(),
        "frame_seq": 0,
        "planner_id": "test",
        "reason": "test",
        "target_leaf": -1,
        "T_world_camera_goal": T_world_camera_goal,
        "axis": np.array([0.0, 0.0, 1.0]),
        "angle_rad": 0.0,
        "pivot_m": np.asarray(T_world_camera_goal)[:3, 3],
    }
    return NBVGoal(**(base | fields))
