"""Forward kinematics and Jacobians of the WAM (pure functions over a :class:`WamModel`)."""

from __future__ import annotations

import numba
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


@numba.njit(cache=True, nogil=True)
def _serial_chain(
    q: np.ndarray, T_first: np.ndarray, placements: np.ndarray, T_last: np.ndarray
) -> np.ndarray:
    """``T_first · Π_j (placements[j] · Rz(q[:, j])) · T_last`` for every row of ``q`` (N, J).

    Written as scalar loops: at 4×4 size a matrix product is a dozen multiply-adds, and NumPy's
    per-call overhead, batched or not, is what dominated.
    """
    n, nj = q.shape
    out = np.zeros((n, 4, 4))
    R = np.empty((3, 3))
    R2 = np.empty((3, 3))
    p = np.empty(3)
    for i in range(n):
        for a in range(3):
            p[a] = T_first[a, 3]
            for b in range(3):
                R[a, b] = T_first[a, b]
        for j in range(nj + 1):
            M = placements[j] if j < nj else T_last
            for a in range(3):
                p[a] += R[a, 0] * M[0, 3] + R[a, 1] * M[1, 3] + R[a, 2] * M[2, 3]
            for a in range(3):
                for b in range(3):
                    R2[a, b] = R[a, 0] * M[0, b] + R[a, 1] * M[1, b] + R[a, 2] * M[2, b]
            if j < nj:  # · Rz(q): only the first two columns mix
                c, s = np.cos(q[i, j]), np.sin(q[i, j])
                for a in range(3):
                    R[a, 0] = c * R2[a, 0] + s * R2[a, 1]
                    R[a, 1] = c * R2[a, 1] - s * R2[a, 0]
                    R[a, 2] = R2[a, 2]
            else:
                R[:, :] = R2
        out[i, :3, :3] = R
        out[i, :3, 3] = p
        out[i, 3, 3] = 1.0
    return out


def camera_poses_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera poses (N, 4, 4) in the world for configurations (N, 7), batched.

    The same product pinocchio forms for the serial chain (per joint its placement in the
    parent, then the rotation about its z axis, then the camera frame's placement on joint 7),
    evaluated for all N configurations in one compiled loop: a path check needs the camera at
    every trajectory sample (hundreds per move), and one pinocchio call per sample costs ~6 µs of
    Python overhead (a NumPy batch of 4×4 products ~1.6 µs per sample; this kernel ~0.25 µs).
    Equal to :func:`frame_pose` to rounding (tested).
    """
    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q_path, dtype=np.float64)))
    model = wam.model
    frame = model.frames[wam.frame_id("camera")]
    if frame.parentJoint != model.njoints - 1:
        raise ArmConfigError("the camera frame must hang on the last joint")
    if q.shape[1] != model.njoints - 1:
        raise KinematicsError(f"configurations must be (N, {model.njoints - 1}), got {q.shape}")
    return _serial_chain(q, wam.T_world_base, wam.joint_placements, frame.placement.homogeneous)


def camera_positions_world(wam: WamModel, q_path: np.ndarray) -> np.ndarray:
    """Camera origins (N, 3) in the world for configurations (N, 7)."""
    return camera_poses_world(wam, q_path)[:, :3, 3]
