"""The rmw_zenoh format pieces, checked against the format's own examples, and the mirror's
latched topics reaching late joiners (fake ROS 2 subscribers written from the format)."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from fake_ros2 import HASHES, FakeNode, FakeSubscriber, wait_graph

from helpers import record_synthetic as synthetic
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import WAM_JOINT_NAMES
from plantnbv.common.ros2 import convert as cv
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2 import wire
from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.ros2.mirror import Ros2Mirror
from plantnbv.common.session import SessionConfig, open_session


def test_keys_tokens_qos_and_attachment_follow_the_format():
    # rmw_zenoh design.md's example key, and a plantnbv one
    assert wire.data_key(0, "/chatter", rt.STRING) == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_" + HASHES[rt.STRING]
    )
    assert wire.data_key(3, "/plantnbv/default/camera/points/", rt.POINT_CLOUD2).startswith(
        "3/plantnbv/default/camera/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198cabf"
    )
    for name, h in HASHES.items():
        assert rt.type_hash(name) == f"RIHS01_{h}"
    assert wire.DEFAULT_QOS.encode() == "::,10:,:,:,,"
    assert wire.LATCHED_QOS.encode() == ":1:,1:,:,:,,"
    assert wire.QoS(reliability=wire.BEST_EFFORT, depth=5).encode() == "2::,5:,:,:,,"
    assert wire.QoS(depth=42).encode() == "::,:,:,:,,"  # the default depth is left empty
    assert wire.node_token(0, "ab12", 0, "/", "talker") == "@ros2_lv/0/ab12/0/0/NN/%/%/talker"
    tok = wire.entity_token(
        "MP",
        0,
        "ab12",
        0,
        10,
        "/plantnbv",
        "edge",
        "/plantnbv/tof/points",
        rt.POINT_CLOUD2,
        wire.QoS(reliability=wire.BEST_EFFORT, depth=5),
    )
    assert tok == (
        "@ros2_lv/0/ab12/0/10/MP/%/%plantnbv/edge/%plantnbv%tof%points/"
        f"sensor_msgs::msg::dds_::PointCloud2_/RIHS01_{HASHES[rt.POINT_CLOUD2]}/2::,5:,:,:,,"
    )
    gid = wire.gid_of(tok)
    att = wire.pack_attachment(1, 1_700_000_000_123_456_789, gid)
    assert len(att) == 33 and att[16] == 0x10 and att[17:] == gid == wire.gid_of(tok)
    assert struct.unpack_from("<qq", att) == (1, 1_700_000_000_123_456_789)
    # the golden attachment of a real rmw_zenoh 0.10.6 publisher decodes
    golden = bytes.fromhex("01000000000000002868d05f137ede18104af90355a4c95ffeaa80509fcf0e4614")
    a = wire.unpack_attachment(golden)
    assert a.seq == 1 and a.gid.hex() == "4af90355a4c95ffeaa80509fcf0e4614"
    from zenoh.ext import Int64, z_serialize

    assert z_serialize((Int64(1), Int64(1_700_000_000_123_456_789), gid)).to_bytes() == att
    with pytest.raises(Ros2Error):
        wire.unpack_attachment(att[:32])
    with pytest.raises(Ros2Error):
        wire.data_key(0, "no/leading/slash", rt.STRING)
    with pytest.raises(Ros2Error):
        wire.domain_id("x")


def test_cdr_has_the_le_header_and_images_decode_both_depth_encodings():
    f = synthetic.frame(0, 1_700_000_000_000_000_000, np.random.default_rng(0), size=16)
    data = rt.serialize(cv.image_32fc1(f.depth_m, f.stamp_ns, "c/camera"))
    assert data[:4] == b"\x00\x01\x00\x00"
    img = rt.deserialize(data, rt.IMAGE)
    np.testing.assert_array_equal(cv.depth_image_m(img), np.where(f.depth_m > 0, f.depth_m, np.nan))
    mm = np.array([[0, 1000], [65535, 250]], dtype="<u2")
    img16 = rt.make(
        rt.IMAGE,
        header=cv.header(5, "x"),
        height=2,
        width=2,
        encoding="16UC1",
        is_bigendian=0,
        step=4,
        data=np.frombuffer(mm.tobytes(), np.uint8),
    )
    d = cv.depth_image_m(img16)
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(1.0) and d[1, 1] == pytest.approx(0.25)
    with pytest.raises(Ros2Error, match="encoding"):
        cv.depth_image_m(rt.make(rt.IMAGE, **{**img16.__dict__, "encoding": "rgb8"}))
    K, D = cv.intrinsics(cv.camera_info(f, "c"))
    np.testing.assert_allclose(K, f.K)
    np.testing.assert_allclose(D, f.distortion)
    pts = cv.cloud_points(cv.point_cloud2(f, "c"))
    assert pts.size == int(np.isfinite(f.depth_m).sum())
    np.testing.assert_allclose(pts["z"], f.depth_m[np.isfinite(f.depth_m)], rtol=1e-6)


@pytest.mark.slow
def test_arm_mirror_latched_topics_reach_late_joiners(free_port):
    from plantnbv.arm_bridge.kinematics import camera_pose_world
    from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
    from plantnbv.arm_bridge.urdf import robot_description

    wam = WamModel()
    node_s = open_session(SessionConfig.loopback(free_port, listen=True))
    other = open_session(SessionConfig.loopback(free_port))
    keys = Keys("late")
    robot = robot_description(wam.T_flange_camera, wam.T_world_base, "late")
    mirror = Ros2Mirror(node_s, "late", "arm", ["arm", "planner"], robot=robot)
    viewer = FakeNode(other, "viewer")
    try:
        js = FakeSubscriber(viewer, "/plantnbv/late/joint_states", "sensor_msgs/msg/JointState")
        tf = FakeSubscriber(viewer, "/tf", "tf2_msgs/msg/TFMessage")
        wait_graph(other, lambda g: any(e.get("topic") == "/tf" and e["kind"] == "MS" for e in g))
        state = synthetic.arm_state(0, time.time_ns())
        goal = synthetic.goal(0, time.time_ns())
        node_s.put(keys.goal, codec.encode(goal))
        for i in range(3):  # the node's own puts reach the mirror in the same session
            node_s.put(
                keys.arm_state, codec.encode(synthetic.arm_state(i, state.stamp_ns + i * 10**8))
            )
        msg = js.wait(1)[0]
        assert list(msg.name) == list(WAM_JOINT_NAMES) and len(msg.position) == 7
        frames = {t.child_frame_id: t.header.frame_id for t in tf.wait(1)[0].transforms}
        assert frames["late/link_1"] == "late/base" and frames["late/link_7"] == "late/link_6"
        # Late joiners (declared after everything was published) get the latched topics.
        late = FakeNode(other, "late_viewer")
        desc = FakeSubscriber(late, "/robot_description", "std_msgs/msg/String", latched=True)
        static = FakeSubscriber(late, "/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
        pose = FakeSubscriber(
            late, "/plantnbv/late/planner/goal", "geometry_msgs/msg/PoseStamped", latched=True
        )
        assert "<robot" in desc.wait(1)[0].data
        children = {t.child_frame_id for t in static.wait(1)[0].transforms}
        assert children == {"late/base", "late/flange", "late/camera"}
        p = pose.wait(1)[0]
        assert cv.stamp_ns(p.header.stamp) == goal.stamp_ns and p.header.frame_id == "world"
        np.testing.assert_allclose(cv.pose_matrix(p.pose), goal.T_world_camera_goal, atol=1e-9)
        # The URDF chain at q is the arm model's camera pose.
        q = np.array(DEFAULT_START_Q_RAD)
        T = robot.T_world_base.copy()
        for _p, _c, Tj in robot.moving(q) + robot.static:
            T = T @ Tj
        np.testing.assert_allclose(T, camera_pose_world(wam, q), atol=1e-9)
    finally:
        mirror.close()
        viewer.close()
        other.close()
        node_s.close()
