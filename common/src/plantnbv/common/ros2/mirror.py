"""The ROS 2 mirror: a node's plantnbv samples republished as ROS 2 topics (rmw_zenoh format).

A :class:`Ros2Mirror` subscribes, in the node's own Zenoh session, to the plantnbv keys the node
publishes (Zenoh delivers a session's own puts to its own subscribers), converts each sample
(:mod:`plantnbv.common.ros2.convert`) on one worker thread that always takes the newest sample of
each key, and publishes it through a :class:`~plantnbv.common.ros2.participant.Ros2Node`. The
node's own code is untouched: ``--ros2`` adds one mirror. Topics (namespace ``/plantnbv/<cell>``):

=========================================  ==========================  ===========  ============
topic                                      type                        QoS          source
=========================================  ==========================  ===========  ============
``/plantnbv/<cell>/camera/points``         sensor_msgs/PointCloud2     depth 10     Frame
``/plantnbv/<cell>/camera/depth/image``    sensor_msgs/Image (32FC1)   depth 10     Frame
``/plantnbv/<cell>/camera/amplitude``      sensor_msgs/Image (32FC1)   depth 10     Frame
``/plantnbv/<cell>/camera/depth/camera_info``  sensor_msgs/CameraInfo  latched      Frame
``/plantnbv/<cell>/planner/goal``          geometry_msgs/PoseStamped   latched      NBVGoal
``/plantnbv/<cell>/joint_states``          sensor_msgs/JointState      depth 10     ArmState
``/tf``                                    tf2_msgs/TFMessage          depth 100    ArmState
``/tf_static``                             tf2_msgs/TFMessage          latched      robot model
``/plantnbv/<cell>/arm/trajectory``        trajectory_msgs/JointTrajectory  depth 10  JointTrajectory
``/robot_description``                     std_msgs/String (URDF)      latched      robot model
=========================================  ==========================  ===========  ============
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.geometry import invert_pose
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, Frame, JointTrajectory, NBVGoal
from plantnbv.common.ros2 import convert as cv
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2 import wire
from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.ros2.participant import Ros2Node, Ros2Publisher
from plantnbv.common.timeutil import now_ns

log = logging.getLogger(__name__)

SOURCES = ("camera", "planner", "arm")
TF_QOS = wire.QoS(depth=100)
Transform = tuple[str, str, np.ndarray]  # (parent frame name, child frame name, T_parent_child)


@dataclass
class RobotDescription:
    """What the mirror needs to draw the arm: its URDF and its transform tree.

    Frame names are unprefixed (``base``, ``link_1``, ``flange``, ``camera``); the mirror adds
    the cell prefix.

    Attributes:
        urdf: URDF text whose link names are ``<cell>/<name>`` (published on /robot_description).
        T_world_base: 4×4 pose of the arm base in ``world``.
        static: fixed transforms (the camera mount ...), published latched on /tf_static.
        moving: joint positions (7,) → the transforms of the moving joints, on /tf.
    """

    urdf: str
    T_world_base: np.ndarray
    static: list[Transform] = field(default_factory=list)
    moving: Callable[[np.ndarray], list[Transform]] | None = None


def topic_names(cell: str) -> dict[str, str]:
    """The ROS 2 topics of a cell (see the module table)."""
    ns = f"/plantnbv/{cell}"
    return {
        "points": f"{ns}/camera/points",
        "depth": f"{ns}/camera/depth/image",
        "amplitude": f"{ns}/camera/amplitude",
        "camera_info": f"{ns}/camera/depth/camera_info",
        "goal": f"{ns}/planner/goal",
        "joint_states": f"{ns}/joint_states",
        "trajectory": f"{ns}/arm/trajectory",
        "tf": "/tf",
        "tf_static": "/tf_static",
        "robot_description": "/robot_description",
    }


#: topic name → ROS 2 type of every topic the mirror and the exporter write
TOPIC_TYPES = {
    "points": rt.POINT_CLOUD2,
    "depth": rt.IMAGE,
    "amplitude": rt.IMAGE,
    "camera_info": rt.CAMERA_INFO,
    "goal": rt.POSE_STAMPED,
    "joint_states": rt.JOINT_STATE,
    "trajectory": rt.JOINT_TRAJECTORY,
    "tf": rt.TF_MESSAGE,
    "tf_static": rt.TF_MESSAGE,
    "robot_description": rt.STRING,
}
LATCHED_TOPICS = ("camera_info", "goal", "tf_static", "robot_description")


class CellConverter:
    """plantnbv messages of one cell → (topic name, ROS 2 message, stamp) items, no I/O.

    Shared by the live mirror and ``plantnbv-record export-ros2``; topic names are the keys of
    :func:`topic_names`.
    """

    def __init__(self, cell: str, robot: RobotDescription | None = None) -> None:
        self.cell = cell
        self.robot = robot

    def fid(self, name: str) -> str:
        return cv.frame_id(self.cell, name)

    def robot_items(self, ns: int) -> list[tuple[str, object, int]]:
        """/tf_static (world → base, the fixed joints) and /robot_description, stamped ``ns``."""
        r = self.robot
        if r is None:
            return []
        tfs = [cv.transform_stamped(ns, "world", self.fid("base"), r.T_world_base)]
        tfs += [cv.transform_stamped(ns, self.fid(p), self.fid(c), T) for p, c, T in r.static]
        return [("tf_static", cv.tf_message(tfs), ns), ("robot_description", cv.string(r.urdf), ns)]

    def arm_transforms(self, msg: ArmState) -> list:
        """The /tf transforms of an arm state: the moving joints, else base → camera."""
        if self.robot is not None and self.robot.moving is not None:
            return [
                cv.transform_stamped(msg.stamp_ns, self.fid(p), self.fid(c), T)
                for p, c, T in self.robot.moving(np.asarray(msg.q_rad))
            ]
        B = np.eye(4) if self.robot is None else np.asarray(self.robot.T_world_base)
        T_base_camera = invert_pose(B) @ np.asarray(msg.T_world_camera)
        return [
            cv.transform_stamped(msg.stamp_ns, self.fid("base"), self.fid("camera"), T_base_camera)
        ]

    def convert(self, msg) -> list[tuple[str, object, int]]:
        """The ROS 2 items of one plantnbv message (none for types without a ROS 2 topic)."""
        ns = getattr(msg, "stamp_ns", 0)
        if isinstance(msg, Frame):
            cam = self.fid("camera")
            return [
                ("points", cv.point_cloud2(msg, self.cell), ns),
                ("depth", cv.image_32fc1(msg.depth_m, ns, cam), ns),
                ("amplitude", cv.image_32fc1(msg.amplitude, ns, cam), ns),
                ("camera_info", cv.camera_info(msg, self.cell), ns),
            ]
        if isinstance(msg, NBVGoal):
            return [("goal", cv.goal_pose(msg), ns)]
        if isinstance(msg, JointTrajectory):
            return [("trajectory", cv.joint_trajectory(msg, self.cell), ns)]
        if isinstance(msg, ArmState):
            return [
                ("joint_states", cv.joint_state(msg), ns),
                ("tf", cv.tf_message(self.arm_transforms(msg)), ns),
            ]
        return []


class Ros2Mirror:
    """Republish a node's plantnbv output as ROS 2 topics (see the module docstring).

    Args:
        session: the node's open ``zenoh.Session`` (not closed here).
        cell: the node's cell.
        node_name: ROS 2 node name (``ros2 node list`` shows ``/plantnbv/<cell>/<node_name>``).
        sources: which outputs to mirror: ``camera`` (Frame), ``planner`` (NBVGoal), ``arm``
            (ArmState, JointTrajectory).
        robot: the arm's description (``arm`` source): URDF, base pose and transform tree.
        arm_period_s: minimum spacing of /joint_states and /tf from the ≥ 100 Hz arm state.
        domain: ROS domain (None: ``$ROS_DOMAIN_ID``, else 0).
    """

    def __init__(
        self,
        session,
        cell: str,
        node_name: str,
        sources: Sequence[str],
        robot: RobotDescription | None = None,
        arm_period_s: float = 0.02,
        domain: int | None = None,
    ) -> None:
        unknown = sorted(set(sources) - set(SOURCES))
        if unknown:
            raise Ros2Error(f"unknown mirror sources {unknown}; known: {list(SOURCES)}")
        self.cell = cell
        self.keys = Keys(cell)
        self.topics = topic_names(cell)
        self.robot = robot
        self.converter = CellConverter(cell, robot)
        self.arm_period_ns = int(arm_period_s * 1e9)
        self.counters = {"published": 0, "errors": 0, "skipped": 0}
        self.ros = Ros2Node(session, node_name, f"/plantnbv/{cell}", domain)
        self._pubs: dict[str, Ros2Publisher] = {}
        self._cond = threading.Condition()
        self._pending: dict[str, bytes] = {}
        self._stop = False
        self._last_arm_ns = -1
        self._subs = []
        handlers: dict[str, Callable[[object], None]] = {}
        if "camera" in sources:
            self._declare("points", "depth", "amplitude", "camera_info")
            handlers[self.keys.frame] = self._on_item
        if "planner" in sources:
            self._declare("goal")
            handlers[self.keys.goal] = self._on_item
        if "arm" in sources:
            self._declare("joint_states", "tf", "trajectory")
            handlers[self.keys.arm_state] = self._on_arm_state
            handlers[self.keys.arm_trajectory] = self._on_item
            if robot is not None:
                self._declare("tf_static", "robot_description")
                for name, m, _ns in self.converter.robot_items(now_ns()):
                    self._publish(name, m)
        self._handlers = handlers
        self._thread = threading.Thread(target=self._loop, name="ros2-mirror", daemon=True)
        self._thread.start()
        for key in handlers:
            self._subs.append(session.declare_subscriber(key, self._on_sample))

    def _declare(self, *names: str) -> None:
        for name in names:
            qos = (
                wire.LATCHED_QOS
                if name in LATCHED_TOPICS
                else TF_QOS
                if name == "tf"
                else wire.DEFAULT_QOS
            )
            self._pubs[name] = self.ros.publisher(self.topics[name], TOPIC_TYPES[name], qos)

    def publisher(self, name: str) -> Ros2Publisher:
        """The :class:`~plantnbv.common.ros2.participant.Ros2Publisher` of a topic name."""
        return self._pubs[name]

    def _publish(self, name: str, msg) -> None:
        self._pubs[name].publish(msg)  # attachment stamp: publish time, as rmw_zenoh writes it
        self.counters["published"] += 1

    # --- intake: newest sample per key, converted on the worker thread -----------------------

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if key in self._pending:
                self.counters["skipped"] += 1
            self._pending[key] = sample.payload.to_bytes()
            self._cond.notify()

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending or self._stop)
                if self._stop:
                    return
                batch, self._pending = self._pending, {}
            for key, data in batch.items():
                try:
                    self._handlers[key](codec.decode(data))
                except (MessageError, Ros2Error, ValueError) as exc:
                    self.counters["errors"] += 1
                    log.warning("ROS 2 mirror of %s failed: %s", key, exc)
                except Exception:  # the mirror must never stop the node
                    self.counters["errors"] += 1
                    log.exception("ROS 2 mirror of %s failed", key)

    # --- converters per source ---------------------------------------------------------------

    def _on_item(self, msg) -> None:
        for name, m, _ns in self.converter.convert(msg):
            self._publish(name, m)

    def _on_arm_state(self, msg) -> None:
        if not isinstance(msg, ArmState):
            return
        if (
            0 <= msg.stamp_ns - self._last_arm_ns < self.arm_period_ns
            or msg.stamp_ns < self._last_arm_ns
        ):
            return  # thinned, or older than what /tf already carries (tf must be in time order)
        self._last_arm_ns = msg.stamp_ns
        self._on_item(msg)

    def close(self) -> None:
        """Stop the worker and undeclare the ROS 2 entities (the session stays open)."""
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        self._subs.clear()
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5)
        self.ros.close()


@contextlib.contextmanager
def mirrored(
    enabled: bool,
    session,
    cell: str,
    node_name: str,
    sources: Sequence[str],
    robot: RobotDescription | None = None,
) -> Iterator[Ros2Mirror | None]:
    """A :class:`Ros2Mirror` for the ``with`` block when ``enabled`` (the ``--ros2`` flag), else None."""
    if not enabled:
        yield None
        return
    mirror = Ros2Mirror(session, cell, node_name, sources, robot=robot)
    log.info("ROS 2 mirror on: node /plantnbv/%s/%s, domain %d", cell, node_name, mirror.ros.domain)
    try:
        yield mirror
    finally:
        mirror.close()


ROS2_HELP = (
    "also publish this node's output as ROS 2 topics in rmw_zenoh's wire format "
    "(ROS_DOMAIN_ID, default 0; see docs/ros2.md)"
)
