"""ROS 2 message types without ROS: definitions, CDR and REP-2011 type hashes from ``rosbags``.

Every ROS 2 type plantnbv speaks comes from ``rosbags``' Jazzy type store (the same definitions
and hashes as Kilted/Rolling for these types). Nothing is serialized by hand: CDR goes through
``Typestore.serialize_cdr`` / ``deserialize_cdr`` (XCDR1 little endian behind the 4-byte
encapsulation header ``00 01 00 00``), type hashes through ``Typestore.hash_rihs01`` and MCAP
schemas through ``Typestore.generate_msgdef``. See docs/ros2.md, "Wire format".
"""

from __future__ import annotations

import functools
from typing import Any

from plantnbv.common.ros2.errors import Ros2Error

POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
POINT_FIELD = "sensor_msgs/msg/PointField"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
REGION_OF_INTEREST = "sensor_msgs/msg/RegionOfInterest"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TRANSFORM = "geometry_msgs/msg/Transform"
VECTOR3 = "geometry_msgs/msg/Vector3"
QUATERNION = "geometry_msgs/msg/Quaternion"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE = "geometry_msgs/msg/Pose"
POINT = "geometry_msgs/msg/Point"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_TRAJECTORY_POINT = "trajectory_msgs/msg/JointTrajectoryPoint"
STRING = "std_msgs/msg/String"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"
DURATION = "builtin_interfaces/msg/Duration"

#: The top-level types plantnbv publishes or consumes.
TOPIC_TYPES = (
    POINT_CLOUD2,
    IMAGE,
    CAMERA_INFO,
    JOINT_STATE,
    TF_MESSAGE,
    POSE_STAMPED,
    JOINT_TRAJECTORY,
    STRING,
)

CDR_LE_HEADER = b"\x00\x01\x00\x00"


@functools.cache
def typestore():
    """The ``rosbags`` type store of ROS 2 Jazzy (imported on first use)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - rosbags is a dependency of plantnbv-common
        raise Ros2Error("rosbags is not installed: pip install rosbags") from None
    return get_typestore(Stores.ROS2_JAZZY)


def msg_class(type_name: str):
    """The rosbags dataclass of a ROS 2 type (``pkg/msg/Type``)."""
    try:
        return typestore().types[type_name]
    except KeyError:
        raise Ros2Error(f"unknown ROS 2 message type {type_name!r}") from None


def make(type_name: str, **fields: Any):
    """An instance of ``type_name`` with the given fields."""
    return msg_class(type_name)(**fields)


@functools.cache
def type_hash(type_name: str) -> str:
    """REP-2011 hash ``RIHS01_<64 hex>`` of a type (rosbags ``Typestore.hash_rihs01``)."""
    msg_class(type_name)
    return typestore().hash_rihs01(type_name)


def dds_type_name(type_name: str) -> str:
    """The DDS name rmw_zenoh puts in keys: ``sensor_msgs/msg/Image`` → ``sensor_msgs::msg::dds_::Image_``."""
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise Ros2Error(f"ROS 2 type {type_name!r} must look like pkg/msg/Type")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


@functools.cache
def msgdef(type_name: str) -> str:
    """The ``ros2msg`` schema text of a type and its nested types (for ROS 2 MCAP files)."""
    msg_class(type_name)
    return typestore().generate_msgdef(type_name, ros_version=2)[0]


def serialize(msg: Any) -> bytes:
    """CDR little-endian bytes (with the encapsulation header) of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, type_name: str):
    """A rosbags message from CDR bytes (either endianness, header included).

    Raises:
        Ros2Error: the bytes are not a valid ``type_name``.
    """
    try:
        return typestore().deserialize_cdr(bytes(data), type_name)
    except Exception as exc:
        raise Ros2Error(f"cannot decode {type_name} from {len(data)} bytes: {exc}") from None
