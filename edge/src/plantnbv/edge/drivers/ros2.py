"""ROS 2 camera source (``--camera ros2``): any ROS 2 ToF driver's depth image over rmw_zenoh.

Subscribes, as a ROS 2 node ``plantnbv_edge_camera`` (no ROS installation needed), to

* ``--depth-topic``: ``sensor_msgs/Image``, ``32FC1`` in metres or ``16UC1`` in millimetres
  (REP 118; 0, NaN and inf are "no return");
* ``--info-topic``: its ``sensor_msgs/CameraInfo`` (K, plumb_bob distortion), subscribed as a
  latched topic so that a cached message of a transient-local publisher also arrives;
* ``--amplitude-topic`` (optional): the amplitude / IR / grey image of the same frames, matched to
  a depth image by header stamp (without it the amplitude is 1 everywhere).

``read`` returns the newest depth image not yet read (a slow edge skips, never queues), stamped
with the image's header stamp. The session joins the same Zenoh network as the node (the edge's
session flags), or, without them, rmw_zenoh's default: peer, connect ``tcp/localhost:7447``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from plantnbv.common.ros2 import convert as cv
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2 import wire
from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.session import SessionConfig, open_session
from plantnbv.edge.camera import CAMERAS, CameraFrame, TofCamera
from plantnbv.edge.errors import CameraError, CameraTimeoutError

#: rmw_zenoh's default session: a peer connected to the local ``rmw_zenohd`` router.
RMW_ZENOH_DEFAULT_SESSION = SessionConfig(mode="peer", connect=("tcp/localhost:7447",))
DEFAULT_CAMERA_ID = "ros2"
AMPLITUDE_MATCH_NS = 5_000_000  # an amplitude image within 5 ms of a depth image belongs to it
AMPLITUDE_WAIT_S = 0.1  # how long a depth image waits for its amplitude image (separate topics)


@CAMERAS.register("ros2")
class Ros2Camera(TofCamera):
    """Depth + CameraInfo (+ amplitude) of a ROS 2 camera driver.

    Args:
        depth_topic: absolute topic of the depth ``sensor_msgs/Image``.
        info_topic: absolute topic of its ``sensor_msgs/CameraInfo``.
        amplitude_topic: absolute topic of an amplitude / IR image, or None.
        rate_hz: the driver's nominal frame rate [Hz] (reporting only; frames come as published).
        camera_id: name in the frames.
        session_config: how to join Zenoh (None: :data:`RMW_ZENOH_DEFAULT_SESSION`).
        domain: ROS domain (None: ``$ROS_DOMAIN_ID``, else 0).
        session: an already open ``zenoh.Session`` to use instead (kept open on close).
    """

    config_fields = ("depth_topic", "info_topic", "amplitude_topic", "rate_hz")
    context_args = ("session_config",)
    described = ("depth_topic", "info_topic", "amplitude_topic", "domain")

    def __init__(
        self,
        depth_topic: str | None = None,
        info_topic: str | None = None,
        amplitude_topic: str | None = None,
        rate_hz: float = 30.0,
        camera_id: str = DEFAULT_CAMERA_ID,
        session_config: SessionConfig | None = None,
        domain: int | None = None,
        session: Any = None,
    ) -> None:
        super().__init__()
        if not depth_topic or not info_topic:
            raise CameraError("camera 'ros2' needs a depth topic and a camera-info topic")
        try:
            self.depth_topic = wire.check_topic(depth_topic)
            self.info_topic = wire.check_topic(info_topic)
            self.amplitude_topic = wire.check_topic(amplitude_topic) if amplitude_topic else None
            self.domain = wire.domain_id(domain)
        except Ros2Error as exc:
            raise CameraError(str(exc)) from None
        self._rate_hz = float(rate_hz)
        self.camera_id = camera_id
        self.session_config = session_config or RMW_ZENOH_DEFAULT_SESSION
        self._session = session
        self._own_session = session is None
        self._node = None
        self._cond = threading.Condition()
        self._depth = None  # newest depth Image not yet read
        self._info = None
        self._amplitude: OrderedDict[int, Any] = OrderedDict()
        self.counters = {"depth_images": 0, "skipped": 0, "bad_images": 0}

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    # --- ROS 2 callbacks (zenoh's thread) -----------------------------------------------------

    def _on_depth(self, msg, _att) -> None:
        with self._cond:
            if self._depth is not None:
                self.counters["skipped"] += 1
            self._depth = msg
            self.counters["depth_images"] += 1
            self._cond.notify_all()

    def _on_info(self, msg, _att) -> None:
        with self._cond:
            self._info = msg
            self._cond.notify_all()

    def _on_amplitude(self, msg, _att) -> None:
        with self._cond:
            self._amplitude[cv.stamp_ns(msg.header.stamp)] = msg
            while len(self._amplitude) > 8:
                self._amplitude.popitem(last=False)
            self._cond.notify_all()

    # --- TofCamera ------------------------------------------------------------------------------

    def _connect(self) -> None:
        from plantnbv.common.ros2.participant import Ros2Node

        if self._session is None:
            self._session = open_session(self.session_config)
        self._node = Ros2Node(self._session, "plantnbv_edge_camera", "/", self.domain)
        self._node.subscribe(self.info_topic, rt.CAMERA_INFO, self._on_info, wire.LATCHED_QOS)
        self._node.subscribe(self.depth_topic, rt.IMAGE, self._on_depth)
        if self.amplitude_topic:
            self._node.subscribe(self.amplitude_topic, rt.IMAGE, self._on_amplitude)

    def _matching_amplitude(self, ns: int):
        best = None
        for t, msg in self._amplitude.items():
            if abs(t - ns) <= AMPLITUDE_MATCH_NS and (best is None or abs(t - ns) < best[0]):
                best = (abs(t - ns), msg)
        return None if best is None else best[1]

    def _amplitude_for(self, ns: int, shape: tuple[int, int]) -> np.ndarray:
        """The amplitude image stamped with the depth image (waited for briefly), else ones."""
        msg = None
        if self.amplitude_topic:
            with self._cond:
                self._cond.wait_for(
                    lambda: self._matching_amplitude(ns) is not None, AMPLITUDE_WAIT_S
                )
                msg = self._matching_amplitude(ns)
        if msg is not None:
            a = cv.image_array(msg, "amplitude image")
            if a.shape == shape:
                return a
            self.counters["bad_images"] += 1
        return np.ones(shape, dtype=np.float32)

    def _read(self, timeout_s: float) -> CameraFrame:
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self._depth is not None and self._info is not None, timeout_s
            )
            if not ok:
                what = self.depth_topic if self._info is not None else self.info_topic
                raise CameraTimeoutError(f"no ROS 2 message on {what} within {timeout_s:.1f} s")
            depth_msg, info = self._depth, self._info
            self._depth = None
        try:
            depth_m = cv.depth_image_m(depth_msg)
            K, dist = cv.intrinsics(info)
        except Ros2Error as exc:
            self.counters["bad_images"] += 1
            raise CameraError(f"{self.depth_topic}: {exc}") from None
        if (info.height, info.width) != depth_m.shape and info.width:
            raise CameraError(
                f"camera_info is {info.width}x{info.height}, the depth image "
                f"{depth_m.shape[1]}x{depth_m.shape[0]}"
            )
        ns = cv.stamp_ns(depth_msg.header.stamp)
        return CameraFrame(
            depth_m=depth_m,
            amplitude=self._amplitude_for(ns, depth_m.shape),
            saturated=None,
            K=K,
            distortion=dist,
            stamp_ns=ns,
            camera_id=self.camera_id,
            source_seq=self.counters["depth_images"] - 1,
        )

    def _close(self) -> None:
        if self._node is not None:
            self._node.close()
            self._node = None
        if self._own_session and self._session is not None:
            self._session.close()
            self._session = None
