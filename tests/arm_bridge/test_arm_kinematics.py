"""FK against hand-computed DH products, Jacobian against finite differences, limits, config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plantnbv.arm_bridge.errors import ArmConfigError, KinematicsError
from plantnbv.arm_bridge.kinematics import camera_pose_world, fk, frame_pose, jacobian
from plantnbv.arm_bridge.model import (
    WAM7_HOME_RAD,
    ArmModelConfig,
    WamModel,
)


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def _tx(a):
    T = np.eye(4)
    T[0, 3] = a
    return T


# The DH table typed in again from the Barrett WAM manual (not imported), so a typo in model.py shows.
_DH = [
    (0, -math.pi / 2, 0),
    (0, math.pi / 2, 0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0),
    (0, -math.pi / 2, 0.30),
    (0, math.pi / 2, 0),
    (0, 0, 0.060),
]


def _hand_fk(q):
    T = _tz(0.346)
    for (a, alpha, d), th in zip(_DH, q, strict=True):
        T = T @ _rz(th) @ _tz(d) @ _tx(a) @ _rx(alpha)
    return T


@pytest.fixture(scope="module")
def wam():
    return WamModel()


def test_fk_zero_configuration_is_straight_up(wam):
    T_f, _ = fk(wam, np.zeros(7))
    # All links stacked: 0.346 + 0.55 + 0.30 + 0.06 m above the base, x offsets cancel.
    np.testing.assert_allclose(T_f[:3, 3], [0.0, 0.0, 0.346 + 0.55 + 0.30 + 0.06], atol=1e-12)
    np.testing.assert_allclose(T_f[:3, :3], np.eye(3), atol=1e-12)


def test_fk_matches_hand_dh_products(wam):
    rng = np.random.default_rng(1)
    configs = [np.zeros(7), np.array([0.3, -0.5, 1.0, 1.5, -2.0, 0.7, 2.5])]
    configs += [wam.random_q(rng) for _ in range(8)]
    for q in configs:
        T_f, T_c = fk(wam, q)
        np.testing.assert_allclose(T_f, _hand_fk(q), atol=1e-12)
        np.testing.assert_allclose(T_c, _hand_fk(q) @ wam.T_flange_camera, atol=1e-12)


def test_camera_mount_and_world_transform_are_applied():
    T_fc = np.eye(4)
    T_fc[:3, :3] = _rx(0.3)[:3, :3]
    T_fc[:3, 3] = [0.01, -0.02, 0.07]
    T_wb = _rz(0.5) @ _tx(1.0)
    wam = WamModel(ArmModelConfig(T_flange_camera=T_fc.tolist(), T_world_base=T_wb.tolist()))
    q = np.array([0.1, 0.2, -0.3, 1.2, 0.4, -0.5, 0.6])
    np.testing.assert_allclose(frame_pose(wam, q, "camera"), _hand_fk(q) @ T_fc, atol=1e-12)
    np.testing.assert_allclose(camera_pose_world(wam, q), T_wb @ _hand_fk(q) @ T_fc, atol=1e-12)


def test_batched_camera_poses_equal_the_hand_written_dh_product():
    from plantnbv.arm_bridge.kinematics import camera_poses_world, camera_positions_world

    T_fc = np.eye(4)
    T_fc[:3, :3] = _rx(-0.2)[:3, :3]
    T_fc[:3, 3] = [0.02, 0.01, 0.05]
    T_wb = _rz(-0.4) @ _tx(0.3)
    wam = WamModel(ArmModelConfig(T_flange_camera=T_fc.tolist(), T_world_base=T_wb.tolist()))
    rng = np.random.default_rng(9)
    q = np.stack([wam.random_q(rng) for _ in range(50)])
    batched = camera_poses_world(wam, q)
    assert batched.shape == (50, 4, 4)
    for qi, Ti in zip(q, batched, strict=True):
        np.testing.assert_allclose(Ti, T_wb @ _hand_fk(qi) @ T_fc, atol=1e-12)
    np.testing.assert_allclose(camera_positions_world(wam, q), batched[:, :3, 3])
    np.testing.assert_allclose(camera_poses_world(wam, q[0])[0], batched[0])  # one configuration


@pytest.mark.parametrize("frame", ["flange", "camera"])
def test_jacobian_matches_finite_differences(wam, frame):
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(5):
        q = wam.random_q(rng, margin_rad=0.01)
        J = jacobian(wam, q, frame, "world")
        T0 = frame_pose(wam, q, frame)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            Tp = frame_pose(wam, q + dq, frame)
            Tm = frame_pose(wam, q - dq, frame)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T0[:3, :3].T  # = [ω]×
            w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
            np.testing.assert_allclose(J[:3, i], v, atol=1e-6)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-6)


def test_limits_are_the_published_ones_and_checked(wam):
    np.testing.assert_allclose(wam.lower_rad, [-2.6, -1.985, -2.8, -0.9, -4.55, -1.5707, -3.0])
    np.testing.assert_allclose(wam.upper_rad, [2.6, 1.985, 2.8, 3.1, 1.24, 1.5707, 3.0])
    np.testing.assert_allclose(wam.model.lowerPositionLimit, wam.lower_rad)
    home = np.array(WAM7_HOME_RAD)
    assert not wam.within_limits(home)  # J2 = -2 < -1.985
    assert "J2" in wam.limit_violations(home)[0]
    assert wam.within_limits(wam.clamp_to_limits(home))
    rng = np.random.default_rng(3)
    for _ in range(100):
        assert wam.within_limits(wam.random_q(rng))


def test_bad_inputs_raise_package_errors(wam):
    with pytest.raises(KinematicsError, match="7 joint values"):
        fk(wam, np.zeros(6))
    with pytest.raises(KinematicsError, match="non-finite"):
        fk(wam, np.array([0, 0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(KinematicsError, match="frame"):
        frame_pose(wam, np.zeros(7), "elbow")
    with pytest.raises(ArmConfigError, match="T_flange_camera"):
        ArmModelConfig(T_flange_camera=np.ones((4, 4)).tolist())
    with pytest.raises(ArmConfigError, match="lower < upper"):
        ArmModelConfig(lower_rad=(1.0,) * 7, upper_rad=(0.0,) * 7)
