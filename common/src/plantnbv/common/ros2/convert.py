"""Pure converters between plantnbv messages / arrays and ROS 2 messages (rosbags dataclasses).

Conventions (REP 103, REP 105, REP 118):

* point clouds and depth images are in the camera *optical* frame (x right, y down, z forward),
  frame id ``<cell>/camera``; depth images are ``32FC1`` in metres with NaN for no return;
* frame ids carry the cell prefix (``<cell>/base``, ``<cell>/flange``, ``<cell>/camera``,
  ``<cell>/goal_camera``); ``world`` is shared by every cell and not prefixed;
* header stamps are the plantnbv source stamps (acquisition / measurement / issue time).
"""

from __future__ import annotations

import math

import numpy as np

from plantnbv.common.messages import WAM_JOINT_NAMES, ArmState, Frame, JointTrajectory, NBVGoal
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2.errors import Ros2Error

WORLD_FRAME = "world"

# sensor_msgs/PointField datatypes
_PF_UINT8, _PF_UINT16, _PF_FLOAT32 = 2, 4, 7
_PF_FROM_NUMPY = {"|u1": _PF_UINT8, "<u2": _PF_UINT16, "<f4": _PF_FLOAT32}
_PF_TO_NUMPY = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def frame_id(cell: str, name: str) -> str:
    """The frame id of ``name`` in ``cell``: ``world`` unprefixed, the rest ``<cell>/<name>``."""
    return WORLD_FRAME if name == WORLD_FRAME else f"{cell}/{name}"


def stamp(ns: int):
    """A ``builtin_interfaces/Time`` from ns since the Unix epoch."""
    ns = int(ns)
    return rt.make(rt.TIME, sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(t) -> int:
    """Nanoseconds since the epoch of a ``builtin_interfaces/Time``."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(ns: int, frame: str):
    return rt.make(rt.HEADER, stamp=stamp(ns), frame_id=frame)


def duration(seconds: float):
    ns = int(round(float(seconds) * 1e9))
    return rt.make(rt.DURATION, sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def quat_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (the viewing layer's Shepperd method)."""
    from plantnbv.common.record.viewing import quat_xyzw_from_matrix

    return quat_xyzw_from_matrix(R)


def transform_stamped(ns: int, parent: str, child: str, T_parent_child: np.ndarray):
    """A ``geometry_msgs/TransformStamped`` of a 4×4 pose of ``child`` in ``parent``."""
    T = np.asarray(T_parent_child, dtype=np.float64)
    x, y, z, w = quat_xyzw(T[:3, :3])
    p = T[:3, 3]
    tr = rt.make(
        rt.TRANSFORM,
        translation=rt.make(rt.VECTOR3, x=float(p[0]), y=float(p[1]), z=float(p[2])),
        rotation=rt.make(rt.QUATERNION, x=x, y=y, z=z, w=w),
    )
    return rt.make(
        rt.TRANSFORM_STAMPED, header=header(ns, parent), child_frame_id=child, transform=tr
    )


def tf_message(transforms: list):
    """A ``tf2_msgs/TFMessage`` of TransformStamped messages."""
    return rt.make(rt.TF_MESSAGE, transforms=list(transforms))


def pose_matrix(pose) -> np.ndarray:
    """4×4 matrix of a ``geometry_msgs/Pose`` (or a Transform's translation/rotation)."""
    p = getattr(pose, "position", None) or pose.translation
    q = getattr(pose, "orientation", None) or pose.rotation
    x, y, z, w = q.x, q.y, q.z, q.w
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [p.x, p.y, p.z]
    return T


# --- camera ------------------------------------------------------------------------------------


def point_cloud2(frame: Frame, cell: str):
    """``sensor_msgs/PointCloud2`` of a frame's finite-depth pixels.

    Fields x, y, z (float32, optical frame, m), amplitude (float32), flags (uint8,
    :class:`~plantnbv.common.messages.PixelFlag`), jump_edge (uint8, 1 = JUMP_EDGE); an
    unorganised cloud (height 1), exact coordinates.
    """
    from plantnbv.common.record.viewing import POINT_DTYPE, frame_points

    pts = frame_points(frame, exact=True)
    assert POINT_DTYPE.fields is not None and POINT_DTYPE.names is not None  # a structured dtype
    fields = [
        rt.make(
            rt.POINT_FIELD,
            name=n,
            offset=POINT_DTYPE.fields[n][1],
            datatype=_PF_FROM_NUMPY[POINT_DTYPE[n].str],
            count=1,
        )
        for n in POINT_DTYPE.names
    ]
    return rt.make(
        rt.POINT_CLOUD2,
        header=header(frame.stamp_ns, frame_id(cell, "camera")),
        height=1,
        width=int(pts.size),
        fields=fields,
        is_bigendian=False,
        point_step=POINT_DTYPE.itemsize,
        row_step=POINT_DTYPE.itemsize * int(pts.size),
        data=np.frombuffer(pts.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def cloud_points(msg) -> np.ndarray:
    """A structured array of a PointCloud2's points (little-endian fields only)."""
    if msg.is_bigendian:
        raise Ros2Error("big-endian point clouds are not supported")
    dtype = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [_PF_TO_NUMPY[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    return np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)


def image_32fc1(array: np.ndarray, ns: int, frame: str):
    """A ``sensor_msgs/Image`` 32FC1 of a float32 (H, W) array (depth in m: NaN = no return)."""
    a = np.ascontiguousarray(array, dtype="<f4")
    h, w = a.shape
    return rt.make(
        rt.IMAGE,
        header=header(ns, frame),
        height=h,
        width=w,
        encoding="32FC1",
        is_bigendian=0,
        step=4 * w,
        data=np.frombuffer(a.tobytes(), dtype=np.uint8),
    )


def camera_info(frame: Frame, cell: str):
    """``sensor_msgs/CameraInfo`` (plumb_bob k1 k2 p1 p2 k3) of a frame's intrinsics."""
    K = np.asarray(frame.K, dtype=np.float64)
    P = np.zeros((3, 4))
    P[:, :3] = K
    roi = rt.make(
        rt.REGION_OF_INTEREST, x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return rt.make(
        rt.CAMERA_INFO,
        header=header(frame.stamp_ns, frame_id(cell, "camera")),
        height=frame.height,
        width=frame.width,
        distortion_model="plumb_bob",
        d=np.asarray(frame.distortion, dtype=np.float64),
        k=K.ravel().copy(),
        r=np.eye(3).ravel(),
        p=P.ravel(),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def image_array(msg, what: str = "image") -> np.ndarray:
    """A float32 (H, W) array of a mono ``sensor_msgs/Image``.

    ``32FC1`` is taken as is; ``16UC1`` / ``mono16`` is depth in millimetres (REP 118) and is
    scaled to metres with 0 → NaN; ``mono8`` / ``8UC1`` is returned as float values.

    Raises:
        Ros2Error: an unsupported encoding or a size that does not match ``step``.
    """
    enc = msg.encoding.upper()
    big = bool(msg.is_bigendian)
    kinds = {"32FC1": "f4", "16UC1": "u2", "MONO16": "u2", "8UC1": "u1", "MONO8": "u1"}
    kind = kinds.get(enc)
    if kind is None:
        raise Ros2Error(f"{what}: encoding {msg.encoding!r} is not one of {sorted(kinds)}")
    dt = np.dtype(kind).newbyteorder(">" if big else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.asarray(msg.data, dtype=np.uint8)
    if step < w * dt.itemsize or raw.size < h * step:
        raise Ros2Error(
            f"{what}: {raw.size} bytes do not hold {h}x{w} {msg.encoding} (step {step})"
        )
    rows = raw[: h * step].reshape(h, step)[:, : w * dt.itemsize]
    a = np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.float32)
    if kind == "u2":
        a[a == 0] = np.nan
        a *= 1e-3
    return a


def depth_image_m(msg) -> np.ndarray:
    """Depth [m] (NaN = invalid) of a 32FC1 (m) or 16UC1 (mm) ``sensor_msgs/Image``."""
    if msg.encoding.upper() not in ("32FC1", "16UC1", "MONO16"):
        raise Ros2Error(
            f"depth image encoding {msg.encoding!r} is neither 32FC1 (m) nor 16UC1 (mm)"
        )
    d = image_array(msg, "depth image")
    d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d


def intrinsics(info) -> tuple[np.ndarray, np.ndarray]:
    """K (3×3) and the 5 plumb_bob coefficients of a ``sensor_msgs/CameraInfo``.

    Raises:
        Ros2Error: an unsupported distortion model or a zero K.
    """
    K = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise Ros2Error("camera_info has no intrinsics (k is zero): is the camera calibrated?")
    d = np.asarray(info.d, dtype=np.float64).ravel()
    model = info.distortion_model
    if d.size and np.any(d != 0) and model not in ("plumb_bob", "rational_polynomial"):
        raise Ros2Error(f"distortion model {model!r} is not plumb_bob")
    out = np.zeros(5)
    out[: min(5, d.size)] = d[:5]
    return K, out


# --- arm and planner ----------------------------------------------------------------------------


def joint_state(msg: ArmState) -> object:
    """``sensor_msgs/JointState`` of the 7 WAM joints (positions rad, velocities rad/s)."""
    return rt.make(
        rt.JOINT_STATE,
        header=header(msg.stamp_ns, ""),
        name=list(WAM_JOINT_NAMES),
        position=np.asarray(msg.q_rad, dtype=np.float64),
        velocity=np.asarray(msg.dq_rad_s, dtype=np.float64),
        effort=np.zeros(0),
    )


def goal_pose(goal: NBVGoal) -> object:
    """``geometry_msgs/PoseStamped`` of the goal camera optical frame in ``world``."""
    T = np.asarray(goal.T_world_camera_goal, dtype=np.float64)
    x, y, z, w = quat_xyzw(T[:3, :3])
    pose = rt.make(
        rt.POSE,
        position=rt.make(rt.POINT, x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=rt.make(rt.QUATERNION, x=x, y=y, z=z, w=w),
    )
    return rt.make(rt.POSE_STAMPED, header=header(goal.stamp_ns, WORLD_FRAME), pose=pose)


def trajectory_point(q, dq, t_s: float) -> object:
    return rt.make(
        rt.JOINT_TRAJECTORY_POINT,
        positions=np.asarray(q, dtype=np.float64),
        velocities=np.asarray(dq, dtype=np.float64),
        accelerations=np.zeros(0),
        effort=np.zeros(0),
        time_from_start=duration(t_s),
    )


def joint_trajectory(traj: JointTrajectory, cell: str) -> object:
    """``trajectory_msgs/JointTrajectory`` of a planned trajectory (header stamp = planning time)."""
    pts = [
        trajectory_point(q, dq, t)
        for q, dq, t in zip(
            traj.positions_rad, traj.velocities_rad_s, traj.time_from_start_s, strict=True
        )
    ]
    return rt.make(
        rt.JOINT_TRAJECTORY,
        header=header(traj.stamp_ns, frame_id(cell, "base")),
        joint_names=list(traj.joint_names),
        points=pts,
    )


def string(text: str) -> object:
    return rt.make(rt.STRING, data=text)
