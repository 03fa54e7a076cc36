"""Conformant fake ROS 2 nodes, written only from the rmw_zenoh wire format (docs/ros2.md).

Nothing here imports ``plantnbv.common.ros2``: keys, attachments and liveliness tokens are spelled
out from rmw_zenoh's format (``struct`` and f-strings), CDR comes from ``rosbags`` (as a ROS 2
program gets it from its typesupport), and the type hashes are the public RIHS01 values, checked
against ``rosbags`` once. The fakes are what a real ROS 2 system would look like on the wire:

* :class:`FakeSubscriber` — a subscription that enforces what ``rmw_zenoh_cpp`` enforces (the
  33-byte attachment, CDR with the ``00 01 00 00`` header) and decodes;
* :class:`FakePublisher` — a publisher (plain, or zenoh-ext advanced with a cache when latched);
* :class:`FakeDepthCamera` — a ToF camera driver publishing depth + camera_info (+ amplitude);
* :class:`FakeJointTrajectoryController` — a ros2_control JTC: ``~/joint_trajectory`` in,
  ``/joint_states`` out at 100 Hz, rate-limited motion towards the last point;
* :func:`graph` — the liveliness tokens as ``ros2 node list`` / ``topic list`` read them.
"""

from __future__ import annotations

import hashlib
import struct
import threading
import time

import numpy as np
import pytest
import zenoh.ext as zx
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)

#: Public RIHS01 hashes (rmw_zenoh docs, rcl tests, `ros2 topic info -v` outputs).
HASHES = {
    "sensor_msgs/msg/PointCloud2": "9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
    "sensor_msgs/msg/Image": "d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CameraInfo": "b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "sensor_msgs/msg/JointState": "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "tf2_msgs/msg/TFMessage": "e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/msg/PoseStamped": "10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "trajectory_msgs/msg/JointTrajectory": "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
    "std_msgs/msg/String": "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
}
for _name, _h in HASHES.items():  # the fakes and rosbags agree, or every test is void
    assert TS.hash_rihs01(_name) == f"RIHS01_{_h}", _name

LATCHED_QOS = ":1:,1:,:,:,,"
DEFAULT_QOS = "::,10:,:,:,,"


def dds_name(type_name: str) -> str:
    pkg, kind, name = type_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def key_of(topic: str, type_name: str, domain: int = 0) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_name(type_name)}/RIHS01_{HASHES[type_name]}"


def mangle(name: str) -> str:
    return name.replace("/", "%") or "%"


def stamp(ns: int):
    return TS.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int, frame_id: str = ""):
    return TS.types["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame_id)


class FakeNode:
    """A node's liveliness token plus helpers to declare its entities' tokens."""

    _ids = iter(range(100, 10_000))

    def __init__(self, session, name: str, namespace: str = "/", domain: int = 0) -> None:
        self.session, self.name, self.namespace, self.domain = session, name, namespace, domain
        self.zid = str(session.zid())
        self.nid = next(self._ids)
        self.tokens = [
            session.liveliness().declare_token(
                f"@ros2_lv/{domain}/{self.zid}/{self.nid}/{self.nid}/NN/%/{mangle(namespace)}/{name}"
            )
        ]

    def entity_token(self, kind: str, topic: str, type_name: str, qos: str) -> str:
        key = (
            f"@ros2_lv/{self.domain}/{self.zid}/{self.nid}/{next(self._ids)}/{kind}/%/"
            f"{mangle(self.namespace)}/{self.name}/{mangle(topic)}/{dds_name(type_name)}/"
            f"RIHS01_{HASHES[type_name]}/{qos}"
        )
        self.tokens.append(self.session.liveliness().declare_token(key))
        return key

    def close(self) -> None:
        for t in self.tokens:
            t.undeclare()


class FakeSubscriber:
    """A subscription that accepts only what rmw_zenoh accepts, and decodes with rosbags.

    Attributes:
        messages: decoded messages, in arrival order.
        attachments: (seq, source_timestamp_ns, gid) per message.
        rejected: reasons of samples a real subscription would drop.
    """

    def __init__(self, node: FakeNode, topic: str, type_name: str, latched: bool = False) -> None:
        self.type_name = type_name
        self.key = key_of(topic, type_name, node.domain)
        self.messages: list = []
        self.attachments: list[tuple[int, int, bytes]] = []
        self.rejected: list[str] = []
        self.cond = threading.Condition()
        node.entity_token("MS", topic, type_name, LATCHED_QOS if latched else DEFAULT_QOS)
        if latched:
            self._sub = zx.declare_advanced_subscriber(
                node.session,
                self.key,
                self._on,
                history=zx.HistoryConfig(detect_late_publishers=True, max_samples=1),
            )
        else:
            self._sub = node.session.declare_subscriber(self.key, self._on)

    def _on(self, sample) -> None:
        att = sample.attachment
        raw = att.to_bytes() if att is not None else b""
        data = sample.payload.to_bytes()
        with self.cond:
            if len(raw) != 33 or raw[16] != 0x10:
                self.rejected.append(f"attachment of {len(raw)} bytes")
                return
            if data[:4] != b"\x00\x01\x00\x00":
                self.rejected.append(f"CDR header {data[:4].hex()}")
                return
            seq, ts = struct.unpack_from("<qq", raw)
            self.messages.append(TS.deserialize_cdr(data, self.type_name))
            self.attachments.append((seq, ts, raw[17:]))
            self.cond.notify_all()

    def wait(self, n: int = 1, timeout_s: float = 60.0, pred=None) -> list:
        """The messages once ``n`` (satisfying ``pred``) have arrived; fails after the timeout."""

        def ready():
            ms = [m for m in self.messages if pred is None or pred(m)]
            return ms if len(ms) >= n else None

        with self.cond:
            got = self.cond.wait_for(ready, timeout_s)
        assert got, f"{self.key}: {len(self.messages)} messages, rejected {self.rejected[:3]}"
        return got

    def close(self) -> None:
        self._sub.undeclare()


class FakePublisher:
    """A ROS 2 publisher: plain put (or advanced with a cache when latched) with the attachment."""

    def __init__(self, node: FakeNode, topic: str, type_name: str, latched: bool = False) -> None:
        self.type_name = type_name
        self.key = key_of(topic, type_name, node.domain)
        token = node.entity_token("MP", topic, type_name, LATCHED_QOS if latched else DEFAULT_QOS)
        self.gid = hashlib.md5(token.encode()).digest()  # any stable 16 bytes
        self.seq = 0
        if latched:
            self._pub = zx.declare_advanced_publisher(
                node.session,
                self.key,
                cache=zx.CacheConfig(max_samples=1),
                sample_miss_detection=zx.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=None
                ),
                publisher_detection=True,
            )
        else:
            self._pub = node.session.declare_publisher(self.key)

    def publish(self, msg) -> None:
        self.seq += 1
        att = struct.pack("<qq", self.seq, time.time_ns()) + b"\x10" + self.gid
        self._pub.put(bytes(TS.serialize_cdr(msg, self.type_name)), attachment=att)

    def close(self) -> None:
        self._pub.undeclare()


def graph(session, domain: int = 0) -> list[dict]:
    """Every ROS 2 liveliness token of a domain, parsed as rmw_zenoh's graph cache parses it."""
    out = []
    for reply in session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=5.0):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        entry = {
            "key": str(reply.ok.key_expr),
            "zid": parts[2],
            "nid": parts[3],
            "id": parts[4],
            "kind": parts[5],
            "enclave": parts[6],
            "namespace": parts[7].replace("%", "/"),
            "node": parts[8],
        }
        if len(parts) > 9:
            entry.update(
                topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12]
            )
        out.append(entry)
    return out


def wait_graph(session, pred, timeout_s: float = 60.0) -> list[dict]:
    """Poll the liveliness graph until ``pred(graph)`` holds (a discovery wait, not a timing)."""
    deadline = time.monotonic() + timeout_s
    g: list[dict] = []
    while time.monotonic() < deadline:
        g = graph(session)
        if pred(g):
            return g
        time.sleep(0.1)
    raise AssertionError(f"ROS 2 graph never matched; last: {[e['key'] for e in g]}")


class FakeDepthCamera:
    """A ToF camera driver: depth (32FC1 m or 16UC1 mm) + latched camera_info (+ amplitude).

    The scene is a tilted plane: ``depth(u, v) = base_m + slope·u`` (NaN/0 in the first row).
    """

    def __init__(
        self,
        session,
        encoding: str = "16UC1",
        width: int = 64,
        height: int = 48,
        rate_hz: float = 30.0,
        namespace: str = "/tof",
    ) -> None:
        self.node = FakeNode(session, "tof_camera", namespace)
        self.encoding = encoding
        self.width, self.height = width, height
        self.K = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
        self.D = np.array([0.01, -0.002, 0.0, 0.0, 0.0])
        u = np.arange(width, dtype=np.float64)
        depth = np.tile(0.30 + 0.001 * u, (height, 1))
        depth[0] = np.nan
        self.depth_m = depth.astype(np.float32)
        self.amplitude = np.tile(np.arange(height, dtype=np.float32)[:, None] * 10, (1, width))
        self.depth_pub = FakePublisher(
            self.node, f"{namespace}/depth/image_raw", "sensor_msgs/msg/Image"
        )
        self.amp_pub = FakePublisher(
            self.node, f"{namespace}/amplitude/image_raw", "sensor_msgs/msg/Image"
        )
        self.info_pub = FakePublisher(
            self.node, f"{namespace}/depth/camera_info", "sensor_msgs/msg/CameraInfo", latched=True
        )
        self.period_s = 1.0 / rate_hz
        self.published = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.publish_info()

    def publish_info(self) -> None:
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        roi = TS.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        info = TS.types["sensor_msgs/msg/CameraInfo"](
            header=header(time.time_ns(), "tof_optical"),
            height=self.height,
            width=self.width,
            distortion_model="plumb_bob",
            d=self.D.copy(),
            k=self.K.ravel().copy(),
            r=np.eye(3).ravel(),
            p=P.ravel(),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self.info_pub.publish(info)

    def _image(self, ns: int, array: np.ndarray, encoding: str):
        if encoding == "16UC1":
            mm = np.nan_to_num(array * 1000.0, nan=0.0).round().astype("<u2")
            data, step = mm.tobytes(), 2 * self.width
        else:
            data, step = array.astype("<f4").tobytes(), 4 * self.width
        return TS.types["sensor_msgs/msg/Image"](
            header=header(ns, "tof_optical"),
            height=self.height,
            width=self.width,
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=np.frombuffer(data, dtype=np.uint8),
        )

    def publish_once(self) -> int:
        ns = time.time_ns()
        self.amp_pub.publish(self._image(ns, self.amplitude, "32FC1"))
        self.depth_pub.publish(self._image(ns, self.depth_m, self.encoding))
        self.published += 1
        return ns

    def start(self) -> FakeDepthCamera:
        def run() -> None:
            while not self._stop.wait(self.period_s):
                self.publish_once()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        for p in (self.depth_pub, self.amp_pub, self.info_pub):
            p.close()
        self.node.close()


class FakeJointTrajectoryController:
    """A ros2_control joint_trajectory_controller seen from the wire.

    ``/<name>/joint_trajectory`` in: each message replaces the current one (topic interface);
    the arm moves towards the last point's positions at most ``max_velocity_rad_s``, reaching it
    at the point's ``time_from_start`` if the limit allows. ``/joint_states`` out at ``rate_hz``.
    """

    def __init__(
        self,
        session,
        joint_names: list[str],
        q0,
        name: str = "joint_trajectory_controller",
        rate_hz: float = 100.0,
        max_velocity_rad_s: float = 2.0,
    ) -> None:
        self.node = FakeNode(session, name, "/")
        self.joint_names = list(joint_names)
        self.q = np.asarray(q0, dtype=np.float64).copy()
        self.dq = np.zeros_like(self.q)
        self.vmax = max_velocity_rad_s
        self.lock = threading.Lock()
        self.target: np.ndarray | None = None
        self.target_deadline = 0.0
        self.trajectories: list = []
        self.states = FakePublisher(self.node, "/joint_states", "sensor_msgs/msg/JointState")
        self.sub = FakeSubscriber(
            self.node, f"/{name}/joint_trajectory", "trajectory_msgs/msg/JointTrajectory"
        )
        self.sub_cb_thread = None
        self.period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _take_commands(self, seen: int) -> int:
        msgs = self.sub.messages[seen:]
        for msg in msgs:
            self.trajectories.append(msg)
            if not msg.points:
                continue
            order = [list(msg.joint_names).index(n) for n in self.joint_names]
            pt = msg.points[-1]
            t = pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9
            with self.lock:
                self.target = np.asarray(pt.positions)[order]
                self.target_deadline = time.monotonic() + max(t, self.period_s)
        return seen + len(msgs)

    def _run(self) -> None:
        seen = 0
        last = time.monotonic()
        while not self._stop.wait(self.period_s):
            seen = self._take_commands(seen)
            now = time.monotonic()
            dt = now - last
            last = now
            with self.lock:
                if self.target is not None:
                    e = self.target - self.q
                    remaining = max(self.target_deadline - now, dt)
                    v = np.clip(e / remaining, -self.vmax, self.vmax)
                    step = np.clip(v * dt, -np.abs(e), np.abs(e))
                    self.q = self.q + step
                    self.dq = step / dt if dt > 0 else np.zeros_like(self.q)
                q, dq = self.q.copy(), self.dq.copy()
            self.states.publish(
                TS.types["sensor_msgs/msg/JointState"](
                    header=header(time.time_ns()),
                    name=self.joint_names,
                    position=q,
                    velocity=dq,
                    effort=np.zeros(0),
                )
            )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sub.close()
        self.states.close()
        self.node.close()


@pytest.fixture
def hub(free_port):
    """A listening Zenoh session on loopback (the fake ROS 2 side) and its port."""
    from plantnbv.common.session import SessionConfig, open_session

    s = open_session(SessionConfig.loopback(free_port, listen=True))
    yield s, free_port
    s.close()
