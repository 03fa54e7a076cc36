"""``plantnbv-record export-ros2`` and ``--ros2``, checked with ``mcap_ros2`` alone; a fresh
recording passes ``rerun mcap check`` (the /tf order, parents and frame ids of the viewing layer).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import zenoh

from conftest import REPO, console_script
from helpers import record_synthetic as synthetic
from plantnbv.common import codec
from plantnbv.common.messages import ArmState, Frame, NBVGoal
from plantnbv.common.record.reader import iter_raw_messages
from plantnbv.common.record.recorder import Recorder, RecorderConfig
from plantnbv.common.session import SessionConfig, open_session

SAMPLE = REPO / "recordings" / "occlusion.mcap"


def _decoded(path: Path):
    """(header, [(schema, channel, message, decoded)]) read with mcap_ros2's decoder only."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        header = r.get_header()
        return header, list(r.iter_decoded_messages())


def _T(tr) -> np.ndarray:
    from plantnbv.common.ros2.convert import pose_matrix

    return pose_matrix(tr)


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.slow
def test_export_ros2_decodes_with_mcap_ros2_alone(tmp_path):
    out = tmp_path / "occlusion.ros2.mcap"
    res = subprocess.run(
        [console_script("plantnbv-record"), "export-ros2", str(SAMPLE), "-o", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    src = {"frame": [], "arm": [], "goal": []}
    for topic, _lt, _pt, data in iter_raw_messages(SAMPLE):
        kind = topic.rsplit("/", 1)[-1]
        if kind in ("frame", "goal") or topic.endswith("/arm/state"):
            src["arm" if kind == "state" else kind].append(codec.decode(data))
    header, msgs = _decoded(out)
    assert header.profile == "ros2"
    assert {s.encoding for s, _c, _m, _d in msgs} == {"ros2msg"}
    assert {c.message_encoding for _s, c, _m, _d in msgs} == {"cdr"}
    by_topic: dict[str, list] = {}
    for s, c, m, d in msgs:
        by_topic.setdefault(c.topic, []).append((s.name, m, d))
    assert report["messages"] == len(msgs)
    ns = "/plantnbv/default"
    # One message per source frame, arm state and goal; header stamps = the source stamps.
    frames: list[Frame] = src["frame"]
    arms: list[ArmState] = src["arm"]
    assert len(by_topic[f"{ns}/camera/points"]) == len(frames) > 0
    assert [_ns(d.header.stamp) for _s, _m, d in by_topic[f"{ns}/camera/points"]] == [
        f.stamp_ns for f in frames
    ]
    assert len(by_topic[f"{ns}/joint_states"]) == len(by_topic["/tf"]) == len(arms) > 0
    assert [_ns(d.header.stamp) for _s, _m, d in by_topic[f"{ns}/joint_states"]] == [
        a.stamp_ns for a in arms
    ]
    goals: list[NBVGoal] = src["goal"]
    pose = by_topic[f"{ns}/planner/goal"][0][2]
    assert by_topic[f"{ns}/planner/goal"][0][0] == "geometry_msgs/msg/PoseStamped"
    np.testing.assert_allclose(
        [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z],
        goals[0].T_world_camera_goal[:3, 3],
    )
    # The depth image is the frame's depth, 32FC1 in metres (NaN = no return).
    img = by_topic[f"{ns}/camera/depth/image"][-1][2]
    assert img.encoding == "32FC1" and img.header.frame_id == "default/camera"
    depth = np.frombuffer(bytes(img.data), dtype="<f4").reshape(img.height, img.width)
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(frames[-1].depth_m))
    info = by_topic[f"{ns}/camera/depth/camera_info"][-1][2]
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), frames[-1].K)
    # The URDF and the transform tree reproduce the arm's camera pose: /tf_static (world → base,
    # link_7 → flange → camera) composed with the joints on /tf gives ArmState.T_world_camera.
    urdf = ET.fromstring(by_topic["/robot_description"][0][2].data)
    joints = urdf.findall("joint")
    assert [j.get("name") for j in joints if j.get("type") == "revolute"] == [
        f"wam_j{i}" for i in range(1, 8)
    ]
    links = {link.get("name") for link in urdf.findall("link")}
    static = {
        (t.header.frame_id, t.child_frame_id): _T(t.transform)
        for t in by_topic["/tf_static"][0][2].transforms
    }
    k = len(arms) // 2
    tf = by_topic["/tf"][k][2]
    chain = dict(static)
    chain.update({(t.header.frame_id, t.child_frame_id): _T(t.transform) for t in tf.transforms})
    for parent, child in chain:
        assert child in links and (parent in links or parent == "world")
    T = chain[("world", "default/base")]
    frame = "default/base"
    for child in [f"default/link_{i}" for i in range(1, 8)] + ["default/flange", "default/camera"]:
        T = T @ chain[(frame, child)]
        frame = child
    np.testing.assert_allclose(T, arms[k].T_world_camera, atol=1e-6)


def _schedule_with_late_goal():
    """Synthetic traffic whose goals arrive 0.3 s after later arm states (as a planner's do)."""
    items = synthetic.schedule(3.0, seed=1, frame_hz=5.0)
    out = []
    for t, key, data in items:
        if key.endswith("/planner/goal"):
            g = codec.decode(data)
            import dataclasses

            data = codec.encode(dataclasses.replace(g, stamp_ns=g.stamp_ns - 300_000_000))
        out.append((t, key, data))
    return out


@pytest.mark.slow
def test_fresh_recording_passes_rerun_mcap_check(free_port, tmp_path):
    pytest.importorskip("foxglove")
    rerun = shutil.which("rerun") or str(Path(console_script("python")).parent / "rerun")
    out = tmp_path / "fresh.mcap"
    rec = Recorder(RecorderConfig(output=str(out)), SessionConfig.loopback(free_port, listen=True))
    pub_session = open_session(SessionConfig.loopback(free_port))
    try:
        rec.start()
        items = _schedule_with_late_goal()
        pubs = {}
        for _t, key, _d in items:
            if key not in pubs:
                pubs[key] = pub_session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,  # no loss in a burst
                )
        for p in pubs.values():
            deadline = time.monotonic() + 30
            while not p.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
        for _t, key, data in items:
            pubs[key].put(data)
        deadline = time.monotonic() + 120
        while rec.counters.get("messages", 0) < len(items) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rec.counters.get("messages", 0) == len(items)
    finally:
        rec.finish()
        rec.close()
        pub_session.close()
    res = subprocess.run(
        [rerun, "mcap", "check", str(out)], capture_output=True, text=True, timeout=600
    )
    report = res.stdout + res.stderr
    assert "/tf" in report and "PROBLEM" not in report, report
    # And the ROS 2 export of the same file.
    from plantnbv.common.record.export_ros2 import companion_path, export_ros2

    rep = export_ros2(out, companion_path(out))
    assert rep.output.name == "fresh.ros2.mcap" and rep.robot_description
    res = subprocess.run(
        [rerun, "mcap", "check", str(rep.output)], capture_output=True, text=True, timeout=600
    )
    assert "PROBLEM" not in res.stdout + res.stderr, res.stdout


def test_viewing_tf_is_time_ordered_with_one_camera_parent():
    """The bug the sample recording had: an older goal stamp, base→camera then flange→camera."""
    from plantnbv.common.record import viewing

    pytest.importorskip("foxglove")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    s = viewing.foxglove_schema("FrameTransforms")
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(s.data).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(s.name))
    b = viewing.ViewBuilder()
    t0 = 1_700_000_000_000_000_000
    views = list(b.build("cellA", synthetic.frame(0, t0, np.random.default_rng(0), size=32)))
    b.learn_status(synthetic.status("arm", 0, t0, {"T_flange_camera": np.eye(4).tolist()}))
    for i in range(1, 5):
        views += b.build("cellA", synthetic.arm_state(i, t0 + i * 50_000_000))
    views += b.build("cellA", synthetic.goal(0, t0 + 10_000_000))  # older than the arm states
    views += b.build("cellA", synthetic.arm_state(9, t0 + 20_000_000))  # late: dropped
    tfs = [v for v in views if v.topic == "/tf"]
    stamps = [v.stamp_ns for v in tfs]
    assert stamps == sorted(stamps) and len(tfs) == 6 and b.tf_dropped == 1
    parents = {}
    for v in tfs:
        for t in cls.FromString(v.data).transforms:
            parents.setdefault(t.child_frame_id, set()).add(t.parent_frame_id)
            assert t.timestamp.seconds * 10**9 + t.timestamp.nanos == v.stamp_ns
    assert parents == {
        "cellA/base": {"world"},
        "cellA/flange": {"cellA/base"},
        "cellA/camera": {"cellA/flange"},
        "cellA/goal_camera": {"world"},
    }


@pytest.mark.slow
def test_record_ros2_flag_writes_a_ros2_companion(free_port, tmp_path):
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [
            console_script("plantnbv-record"),
            "-o",
            str(out),
            "--duration",
            "4",
            "--ros2",
            "--no-viewing",
            "--listen",
            f"tcp/127.0.0.1:{free_port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    s = open_session(SessionConfig.loopback(free_port))
    try:
        pub = s.declare_publisher("plantnbv/default/arm/state")
        i = 0
        while proc.poll() is None and i < 100_000:  # until the recorder ends by itself
            pub.put(codec.encode(synthetic.arm_state(i, time.time_ns())))
            i += 1
            time.sleep(0.02)
        log = proc.communicate(timeout=300)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
        s.close()
    assert proc.returncode == 0, log
    companion = tmp_path / "live.ros2.mcap"
    assert "ROS 2 messages" in log and companion.is_file(), log
    header, msgs = _decoded(companion)
    assert header.profile == "ros2"
    names = [c.topic for _s, c, _m, _d in msgs]
    assert names.count("/plantnbv/default/joint_states") == names.count("/tf") > 0
