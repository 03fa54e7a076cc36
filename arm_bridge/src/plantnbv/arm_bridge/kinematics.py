"""Forward kinematics and Jacobians of the WAM (pure functions over a :class:`WamModel`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from plantnbv.arm_bridge.errors import ArmConfigError, KinematicsError
from plantnbv.arm_bridge.model import WamModel

_REFERENCES = {
    "local": pin.ReferenceFrame.LOCAL,
    "world": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}


def frame_pose(wam: WamModel, q, frame: str = "flange") -> np.ndarray:
    """Pose of ``frame`` in the base frame.

    Args:
        wam: the model.
        q: (7,) joint positions [rad].
        frame: ``"flange"`` or ``"camera"``.

    Returns:
        4×4 ``T_base_<frame>``.
    """
    q = wam.check_q(q)
    fid = wam.frame_id(frame)
    data = wam.data
    pin.forwardKinematics(wam.model, data, q)
    return pin.updateFramePlacement(wam.model, data, fid).homogeneous.copy()


def fk(wam: WamModel, q) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of flange and camera.

    Args:
        wam: the model.
        q: (7,) joint positions [rad].

    Returns:
        ``(T_base_flange, T_base_camera)``, 4×4 each.
    """
    q = wam.check_q(q)
    data = wam.data
    pin.forwardKinematics(wam.model, data, q)
    T_f = pin.updateFramePlacement(wam.model, data, wam.flange_id).homogeneous.copy()
    T_c = pin.updateFramePlacement(wam.model, data, wam.camera_id).homogeneous.copy()
    return T_f, T_c


def camera_pose_world(wam: WamModel, q) -> np.ndarray:
    """``T_world_camera`` = ``T_world_base · T_base_camera(q)``."""
    return wam.T_world_base @ frame_pose(wam, q, "camera")


def jacobian(wam: WamModel, q, frame: str = "flange", reference: str = "world") -> np.ndarray:
    """Geometric Jacobian (6×7, rows ``[v; ω]``) of ``frame``.

    Args:
        wam: the model.
        q: (7,) joint positions [rad].
        frame: ``"flange"`` or ``"camera"``.
        reference: ``"world"`` — linear velocity of the frame origin and angular velocity, both in
            base-frame axes (pinocchio ``LOCAL_WORLD_ALIGNED``); ``"local"`` — the body twist in the
            frame's own axes (pinocchio ``LOCAL``).

    Returns:
        (6, 7) float64.
    """
    q = wam.check_q(q)
    if reference not in _REFERENCES:
        raise KinematicsError(f"reference must be one of {sorted(_REFERENCES)}, got {reference!r}")
    fid = wam.frame_id(frame)
    pin.forwardKinematics(wam.model, wam.data, q)
    return pin.computeFrameJacobian(wam.model, wam.data, q, fid, _REFERENCES[reference]).copy()


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position [m] and rotation [rad] distance between two poses.

    Returns:
        ``(‖p_a − p_b‖, ‖log(R_aᵀ R_b)‖)``.
    """
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    R = T_a[:3, :3].T @ T_b[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return dp, float(np.arccos(c))


def camera_poses_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera poses (N, 4, 4) in the world for configurations (N, 7), batched.

    The same product pinocchio forms for the serial chain — per joint its placement in the parent,
    then the rotation about its z axis, then the camera frame's placement on joint 7 — evaluated
    for all N configurations at once with numpy, since a path check needs the camera at every
    trajectory sample (hundreds per move) and one pinocchio call per sample costs ~6 µs of
    Python overhead each. Equal to :func:`frame_pose` to rounding (tested).
    """
    q = np.atleast_2d(np.asarray(q_path, dtype=np.float64))
    model = wam.model
    n = len(q)
    T = np.broadcast_to(wam.T_world_base, (n, 4, 4)).copy()
    rz = np.zeros((n, 4, 4))
    rz[:, 2, 2] = rz[:, 3, 3] = 1.0
    for j in range(1, model.njoints):
        c, s_ = np.cos(q[:, j - 1]), np.sin(q[:, j - 1])
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = c, -s_, s_, c
        T = T @ model.jointPlacements[j].homogeneous @ rz
    frame = model.frames[wam.frame_id("camera")]
    if frame.parentJoint != model.njoints - 1:
        raise ArmConfigError("the camera frame must hang on the last joint")
    return T @ frame.placement.homogeneous


def camera_positions_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera origins (N, 3) in the world for configurations (N, 7)."""
    return camera_poses_world(wam, q_path)[:, :3, 3]
