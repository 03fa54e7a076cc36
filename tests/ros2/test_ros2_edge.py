"""``plantnbv-edge run --camera ros2 --ros2`` against fake ROS 2 nodes (written from the format).

A fake ToF driver publishes 16UC1 depth, amplitude and a latched camera_info *before* the edge
starts; the edge (a separate process) consumes them over rmw_zenoh, publishes plantnbv Frames,
and, with ``--ros2``, mirrors them as ROS 2 topics. A fake ROS 2 subscriber sees the edge's node
and publisher liveliness tokens, receives point clouds with valid attachments and decodes them
to the fake camera's geometry.
"""

from __future__ import annotations

import threading

import fake_ros2
import numpy as np
import pytest
from fake_ros2 import FakeDepthCamera, FakeNode, FakeSubscriber, wait_graph

from conftest import Proc, console_script
from plantnbv.common import codec
from plantnbv.common.keys import Keys
from plantnbv.common.messages import Frame

pytestmark = pytest.mark.slow
hub = fake_ros2.hub  # the fixture
CELL = "r2cell"


def test_edge_consumes_a_ros2_camera_and_mirrors_point_clouds(hub, tmp_path):
    session, port = hub
    cam = FakeDepthCamera(session, encoding="16UC1")  # camera_info latched before the edge runs
    frames: list[Frame] = []
    got_frame = threading.Event()

    def on_frame(sample):
        frames.append(codec.decode(sample.payload.to_bytes(), Frame))
        got_frame.set()

    sub_frames = session.declare_subscriber(Keys(CELL).frame, on_frame)
    viewer = FakeNode(session, "viewer", "/")
    points = FakeSubscriber(
        viewer, f"/plantnbv/{CELL}/camera/points", "sensor_msgs/msg/PointCloud2"
    )
    depth = FakeSubscriber(viewer, f"/plantnbv/{CELL}/camera/depth/image", "sensor_msgs/msg/Image")
    edge = Proc(
        [
            console_script("plantnbv-edge"),
            "run",
            "--camera",
            "ros2",
            "--depth-topic",
            "/tof/depth/image_raw",
            "--info-topic",
            "/tof/depth/camera_info",
            "--amplitude-topic",
            "/tof/amplitude/image_raw",
            "--ros2",
            "--cell",
            CELL,
            "--connect",
            f"tcp/127.0.0.1:{port}",
        ],
        tmp_path / "edge.log",
    )
    try:
        g = wait_graph(
            session,
            lambda g: (
                any(e["kind"] == "NN" and e["node"] == "edge" for e in g)
                and any(
                    e["kind"] == "MP" and e.get("topic") == f"/plantnbv/{CELL}/camera/points"
                    for e in g
                )
                and any(e["kind"] == "MS" and e.get("topic") == "/tof/depth/image_raw" for e in g)
            ),
        )
        node = next(e for e in g if e["kind"] == "NN" and e["node"] == "edge")
        mp = next(
            e
            for e in g
            if e["kind"] == "MP" and e.get("topic") == f"/plantnbv/{CELL}/camera/points"
        )
        assert node["namespace"] == f"/plantnbv/{CELL}" and mp["zid"] == node["zid"]
        assert mp["type"] == "sensor_msgs::msg::dds_::PointCloud2_" and mp["qos"] == "::,10:,:,:,,"
        info_mp = next(
            e for e in g if e.get("topic") == f"/plantnbv/{CELL}/camera/depth/camera_info"
        )
        assert info_mp["qos"] == ":1:,1:,:,:,,"  # latched
        cam.start()
        clouds = points.wait(2, timeout_s=90)
        assert got_frame.wait(30), edge.output()
    finally:
        code = edge.stop(timeout_s=20)
        cam.close()
        sub_frames.undeclare()
    log = (tmp_path / "edge.log").read_text(errors="replace")
    assert code == 0, log
    # The plantnbv Frame carries the fake camera's intrinsics and depth (16UC1 mm → m).
    f = frames[-1]
    np.testing.assert_allclose(f.K, cam.K)
    np.testing.assert_allclose(f.distortion, cam.D)
    assert np.all(np.isnan(f.depth_m[0]))
    np.testing.assert_allclose(f.depth_m[1:], cam.depth_m[1:], atol=0.0006)
    np.testing.assert_allclose(f.amplitude, cam.amplitude)  # matched by header stamp
    # Attachments: sequence numbers from 1, increasing, one gid per publisher.
    seqs = [a[0] for a in points.attachments]
    assert seqs[0] >= 1 and seqs == sorted(seqs) and len({a[2] for a in points.attachments}) == 1
    assert not points.rejected
    # The point cloud decodes to the camera's geometry: z = depth, x = (u - cx) z / fx.
    c = clouds[-1]
    assert c.header.frame_id == f"{CELL}/camera"
    assert [fl.name for fl in c.fields][:5] == ["x", "y", "z", "amplitude", "flags"]
    dtype = np.dtype(
        {
            "names": [fl.name for fl in c.fields],
            "formats": [{2: "u1", 7: "<f4"}[fl.datatype] for fl in c.fields],
            "offsets": [fl.offset for fl in c.fields],
            "itemsize": c.point_step,
        }
    )
    pts = np.frombuffer(bytes(c.data), dtype=dtype, count=c.width * c.height)
    assert pts.size == (cam.height - 1) * cam.width
    fx, cx = cam.K[0, 0], cam.K[0, 2]
    xn, yn = pts["x"] / pts["z"], pts["y"] / pts["z"]
    r2 = xn * xn + yn * yn
    radial = 1 + cam.D[0] * r2 + cam.D[1] * r2 * r2  # Brown–Conrady forward model (p = k3 = 0)
    u_est = xn * radial * fx + cx  # re-projecting the points gives back the pixel columns
    assert np.all(pts["z"] > 0.29) and np.all(pts["z"] < 0.37)
    assert np.abs(u_est - np.round(u_est)).max() < 0.05
    np.testing.assert_allclose(pts["z"], 0.30 + 0.001 * np.round(u_est), atol=0.0006)
    assert depth.wait(1)[-1].encoding == "32FC1"
