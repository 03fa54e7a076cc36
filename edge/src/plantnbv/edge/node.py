"""The edge node: camera → flags → Frame on ``plantnbv/<cell>/camera/frame``.

Keys in: ``plantnbv/<cell>/arm/state`` (ArmState, ≥ 100 Hz) — the camera pose and settledness.
Keys out: ``plantnbv/<cell>/camera/frame`` (Frame, the camera rate, 30 Hz by default), published
with congestion control DROP so that a slow subscriber never slows the camera;
``plantnbv/<cell>/edge/status`` (Status, 1 Hz: fps, frames, dropped, filter_ms, bad_input, ...);
liveliness ``plantnbv/<cell>/alive/edge``.

Pose of each frame (``pose_source = auto``): the camera pose of the latest arm states,
interpolated to the frame's acquisition time; before any arm state has arrived, the camera's own
pose (the simulator's start view of the plant, a recording's stamped pose) with
``arm_settled = True``. The simulator renders from that same pose.

A bad frame (wrong shape, singular K, ...) is counted in ``bad_input``, reported in the status
message, and skipped; the node keeps running.
"""

from __future__ import annotations

import logging
import time
from collections import deque

import numpy as np

from plantnbv.common import codec
from plantnbv.common.messages import ArmState, Frame
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig
from plantnbv.edge.camera import CameraFrame, TofCamera, build_camera
from plantnbv.edge.config import EdgeConfig, with_world_box
from plantnbv.edge.errors import (
    CameraError,
    CameraTimeoutError,
    EdgeError,
    EndOfStreamError,
    InputError,
)
from plantnbv.edge.filters import FilterParams, compute_flags
from plantnbv.edge.pose import FramePoser, PoseTracker

log = logging.getLogger("plantnbv.edge")


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: deque = deque()

    def tick(self, t: float | None = None) -> None:
        t = time.monotonic() if t is None else t
        self._times.append(t)
        while self._times and self._times[0] < t - self.window_s:
            self._times.popleft()

    def rate(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class EdgeNode:
    """The running edge process (camera loop + Zenoh node).

    Args:
        cfg: the edge configuration.
        session: how to join Zenoh.
        cell: key prefix cell.
        camera: a camera to use instead of the one ``cfg`` describes (tests, embedding).
    """

    def __init__(
        self,
        cfg: EdgeConfig,
        session: SessionConfig,
        cell: str = "default",
        camera: TofCamera | None = None,
    ) -> None:
        self.cfg = cfg
        self.tracker = PoseTracker(
            cfg.settle_time_s, cfg.settle_dq_rad_s, max_future_s=cfg.arm_state_max_future_s
        )
        self.poser = FramePoser(self.tracker, cfg.pose_source, cfg.default_pose)
        self.camera = (
            camera if camera is not None else build_camera(cfg, self.poser.for_render, session)
        )
        self.params: FilterParams = cfg.filter
        self.node = Node("edge", session, cell, config=cfg.to_dict())
        self.keys = self.node.keys
        self.seq = 0
        self.meter = RateMeter()
        self._filter_ms: deque = deque(maxlen=30)
        self._publish_fail = 0
        self.node.subscribe(self.keys.arm_state, ArmState, self._on_arm_state)
        self.pub = self.node.publisher(self.keys.frame, drop=True)
        for name in (
            "frames",
            "fps",
            "dropped",
            "bad_input",
            "camera_timeouts",
            "arm_states",
            "arm_states_future",
        ):
            self.node.set_counter(name, 0)

    # --- pose --------------------------------------------------------------------------------

    def _on_arm_state(self, msg: ArmState, _sample) -> None:
        self.tracker.update(msg)
        self.node.set_counter("arm_states", self.tracker.received)
        self.node.set_counter("arm_states_future", self.tracker.future)

    def frame_pose(self, cf: CameraFrame) -> tuple[np.ndarray, bool, int]:
        """(T_world_camera, arm_settled, arm_state_seq) for a camera frame (:class:`FramePoser`)."""
        return self.poser.for_frame(
            cf.stamp_ns, cf.T_world_camera, cf.arm_settled, cf.pose_from_provider
        )

    # --- frames ------------------------------------------------------------------------------

    def process(self, cf: CameraFrame) -> Frame:
        """Filter one camera frame into a Frame message (raises InputError on bad input)."""
        T, settled, arm_seq = self.frame_pose(cf)
        t0 = time.perf_counter()
        flags = compute_flags(
            cf.depth_m, cf.amplitude, cf.K, cf.distortion, T, self.params, cf.saturated
        )
        self._filter_ms.append((time.perf_counter() - t0) * 1e3)
        return Frame(
            seq=self.seq,
            stamp_ns=int(cf.stamp_ns),
            camera_id=cf.camera_id,
            width=cf.width,
            height=cf.height,
            K=np.asarray(cf.K, dtype=np.float64),
            distortion=np.asarray(cf.distortion, dtype=np.float64),
            depth_m=np.ascontiguousarray(cf.depth_m, dtype=np.float32),
            amplitude=np.ascontiguousarray(cf.amplitude, dtype=np.float32),
            flags=flags,
            T_world_camera=np.asarray(T, dtype=np.float64),
            arm_settled=bool(settled),
            arm_state_seq=int(arm_seq),
            modulation_hz=float(cf.modulation_hz),
            filter_params=self.params.to_dict(),
        )

    def _bad_input(self, exc: Exception) -> None:
        self.node.count("bad_input")
        self.node.set_state("degraded", f"bad camera frame skipped: {exc}")
        log.warning("bad camera frame skipped: %s", exc)

    def step(self) -> None:
        """Read, filter and publish one frame (called repeatedly by the node's spin loop)."""
        try:
            cf = self.camera.read(self.cfg.read_timeout_s)
        except CameraTimeoutError as exc:
            self.node.count("camera_timeouts")
            self.node.message = str(exc)
            return
        except EndOfStreamError as exc:
            log.info("%s; stopping", exc)
            self.node.message = str(exc)
            self.node.stop_event.set()
            return
        except InputError as exc:
            self._bad_input(exc)
            return
        except CameraError as exc:
            self.node.count("camera_errors")
            self.node.set_state("degraded", f"camera error: {exc}")
            log.warning("camera error: %s", exc)
            self.node.stop_event.wait(0.2)
            return
        try:
            msg = self.process(cf)
            data = codec.encode(msg)
        except (InputError, EdgeError) as exc:
            self._bad_input(exc)
            return
        except Exception as exc:  # codec MessageError etc.: a bad frame, not a dead node
            self._bad_input(exc)
            return
        try:
            self.pub.put(data)
        except Exception as exc:
            self._publish_fail += 1
            log.warning("publish failed: %s", exc)
        self.seq += 1
        self.meter.tick()
        if self.node.state != "ok":
            self.node.set_state("ok", "streaming")
        self._update_counters()

    def _update_counters(self) -> None:
        n = self.node
        n.set_counter("frames", self.seq)
        n.set_counter("fps", round(self.meter.rate(), 2))
        source = self.camera.counters()
        for name, value in source.items():
            if name != "missed_frames":
                n.set_counter(name, value)
        n.set_counter("dropped", int(source.get("missed_frames", 0)) + self._publish_fail)
        if self._filter_ms:
            n.set_counter("filter_ms", round(float(np.mean(self._filter_ms)), 3))

    # --- lifecycle ---------------------------------------------------------------------------

    def connect(self) -> None:
        """Connect the camera and settle the filter box (a scene's plant box when the source has one)."""
        self.camera.connect()
        if self.cfg.box_from_scene and not self.params.has_box:
            box = self.camera.plant_box_world()
            if box is not None:
                self.params = with_world_box(self.params, box)
        cfg = dict(self.node.config)
        cfg["filter"] = self.params.to_dict()
        cfg["camera_source"] = self.camera.describe()
        self.node.config = cfg

    def run(self) -> int:
        """Connect, stream until SIGINT/SIGTERM (or the end of a recording), close. Exit code."""
        try:
            try:
                self.connect()
            except EdgeError as exc:
                self.node.set_state("error", f"camera could not start: {exc}")
                log.error("camera could not start: %s", exc)
                return 2
            log.info(
                "edge streaming %s on %s at %.1f Hz",
                self.camera.kind,
                self.keys.frame,
                self.camera.rate_hz,
            )
            self.node.set_state("ok", "streaming")
            self.node.spin(self.step, period_s=0.01)
            return 0
        finally:
            try:
                self.camera.close()
            finally:
                self.node.close()
