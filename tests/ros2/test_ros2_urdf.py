"""The WAM URDF generated from the DH model, and the arm drawn in the Foxglove view from it."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from helpers import record_synthetic as synthetic
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import ArmModelConfig, WamModel
from plantnbv.arm_bridge.urdf import rpy_from_matrix, wam_urdf
from plantnbv.common.geometry import rotation_about_axis
from plantnbv.common.record import viewing


def _mount() -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = rotation_about_axis(
        np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0]), 0.4
    )
    H[:3, 3] = [0.01, -0.02, 0.05]
    return H


def test_urdf_joint_chain_is_the_dh_model():
    """Multiplying the URDF's joint origins and z rotations out gives pinocchio's camera pose."""
    H = _mount()
    wam = WamModel(ArmModelConfig(T_flange_camera=H.tolist()))
    root = ET.fromstring(wam_urdf(H, prefix="c1/"))
    assert root.get("name") == "wam7"
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    rev = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in rev] == [f"wam_j{i}" for i in range(1, 8)]
    for j, lo, hi in zip(rev, wam.lower_rad, wam.upper_rad, strict=True):
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(lo, abs=1e-5)
        assert float(lim.get("upper")) == pytest.approx(hi, abs=1e-5)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = wam.random_q(rng)
        T = np.eye(4)
        link = "c1/camera"
        chain = []
        while link in joints:  # walk up from the camera to the base
            chain.append(joints[link])
            link = joints[link].find("parent").get("link")
        assert link == "c1/base"
        for j in reversed(chain):
            O = viewing.urdf_origin_matrix(j.find("origin"))
            if j.get("type") == "revolute":
                i = int(j.get("name")[-1]) - 1
                c, s = np.cos(q[i]), np.sin(q[i])
                Rz = np.eye(4)
                Rz[:2, :2] = [[c, -s], [s, c]]
                O = O @ Rz
            T = T @ O
        np.testing.assert_allclose(
            T, camera_pose_world(wam, q), atol=2e-5
        )  # rpy printed at 6 digits


def test_rpy_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis = rng.normal(size=3)
        R = rotation_about_axis(axis / np.linalg.norm(axis), rng.uniform(-3, 3))
        r, p, y = rpy_from_matrix(R)
        el = ET.fromstring(f'<origin xyz="0 0 0" rpy="{r!r} {p!r} {y!r}"/>')
        np.testing.assert_allclose(viewing.urdf_origin_matrix(el)[:3, :3], R, atol=1e-12)


def test_foxglove_view_draws_the_arm_at_its_joint_positions():
    pytest.importorskip("foxglove")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    H = _mount()
    wam = WamModel(ArmModelConfig(T_flange_camera=H.tolist()))
    b = viewing.ViewBuilder()
    b.learn_status(synthetic.status("arm", 0, 1, {"model": {"T_flange_camera": H.tolist()}}))
    arm = synthetic.arm_state(0, 1_700_000_000_000_000_000)
    views = [v for v in b.build("default", arm) if v.topic == "/view/default/arm"]
    assert len(views) == 1 and views[0].schema == "SceneUpdate"
    s = viewing.foxglove_schema("SceneUpdate")
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(s.data).file:
        pool.Add(fd)
    msg = message_factory.GetMessageClass(pool.FindMessageTypeByName(s.name)).FromString(
        views[0].data
    )
    (ent,) = msg.entities
    assert ent.frame_id == "world" and len(ent.cylinders) >= 9
    cam = ent.cylinders[-1]  # the camera's cylinder, 2 cm behind the optical centre
    T_cam = camera_pose_world(wam, arm.q_rad)
    expected = T_cam[:3, 3] - 0.02 * T_cam[:3, 2]
    p = cam.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], expected, atol=1e-9)
