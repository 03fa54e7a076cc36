"""Viewing channels: plantnbv messages turned into Foxglove's well-known protobuf schemas.

Foxglove cannot render msgpack, so beside each raw channel the recorder writes what a 3-D and an
image panel understand (encoded by ``foxglove-sdk``, optional extra ``plantnbv-common[foxglove]``):

============================  =====================  ==============================================
topic                         schema                 from
============================  =====================  ==============================================
``/view/<cell>/points``       foxglove.PointCloud    Frame: every finite-depth pixel back-projected
                                                     in the camera frame; fields x y z amplitude
                                                     flags jump_edge (1 = JUMP_EDGE, colour by it)
``/view/<cell>/amplitude``    foxglove.RawImage      Frame amplitude, mono8 (99th percentile = 255)
``/view/<cell>/calibration``  foxglove.CameraCalibration  Frame K, distortion
``/tf``                       foxglove.FrameTransforms  world → base → flange → camera (ArmState, or
                                                     the Frame pose before any ArmState; the mount
                                                     from the arm's status config, identity until
                                                     known); world → goal_camera per goal
``/view/<cell>/leaves``       foxglove.SceneUpdate   Segmentation: a disc per leaf, a sphere per
                                                     jump-edge region, labels
``/view/<cell>/goal``         foxglove.SceneUpdate   NBVGoal: goal camera arrow, pivot, axis
``/view/<cell>/joints``       foxglove.JointStates   ArmState q, dq (JointState on ``joint_state``)
``/view/<cell>/arm``          foxglove.SceneUpdate   ArmState: the robot description's cylinders
                                                     (the WAM URDF of ``plantnbv.arm_bridge.urdf``)
                                                     placed by its joint chain at q, in ``world``
============================  =====================  ==============================================

Frame ids: ``world`` is shared by every cell; every other frame is ``<cell>/<name>`` (also for
the ``default`` cell), the same ids as the ROS 2 topics (docs/ros2.md). The camera's parent is
always ``<cell>/flange``. ``/tf`` is in time order: a transform older than the last one written
is dropped, and a goal's ``goal_camera`` (a pose fixed in the world) is stamped no earlier than the
last transform.

Everything here is a pure function of the decoded message (plus what :class:`ViewBuilder`
learnt from status configs and the last /tf stamp); the recorder calls it on a worker thread.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from plantnbv.common.geometry import backproject, invert_pose, pixel_rays
from plantnbv.common.messages import (
    WAM_JOINT_NAMES,
    ArmState,
    Frame,
    JointState,
    Message,
    NBVGoal,
    PixelFlag,
    Segmentation,
    Status,
)

try:  # optional extra
    import foxglove.messages as fm

    HAVE_FOXGLOVE = True
except ImportError:  # pragma: no cover - exercised by the "without foxglove" test in a subprocess
    fm = None
    HAVE_FOXGLOVE = False

FOXGLOVE_MISSING = (
    "foxglove-sdk is not installed: recording raw channels only "
    "(pip install 'plantnbv-common[foxglove]' for the Foxglove viewing channels)"
)

POINT_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("amplitude", "<f4"),
        ("flags", "u1"),
        ("jump_edge", "u1"),
    ]
)  # packed: 18 bytes per point


@dataclass(frozen=True)
class View:
    """One encoded viewing message."""

    topic: str
    schema: str  # foxglove message class name, e.g. "PointCloud"
    data: bytes
    stamp_ns: int


def foxglove_schema(name: str):
    """The ``foxglove.Schema`` (name, encoding "protobuf", FileDescriptorSet) of a class name."""
    return getattr(fm, name).get_schema()


def quat_xyzw_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix.

    Shepperd's method: pick the largest of the four squared-component expressions for numerical
    stability (S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and Control 1(3),
    1978).
    """
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = (
            0.25 * s,
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (
            (m[2, 1] - m[1, 2]) / s,
            0.25 * s,
            (m[0, 1] + m[1, 0]) / s,
            (m[0, 2] + m[2, 0]) / s,
        )
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (
            (m[0, 2] - m[2, 0]) / s,
            (m[0, 1] + m[1, 0]) / s,
            0.25 * s,
            (m[1, 2] + m[2, 1]) / s,
        )
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (
            (m[1, 0] - m[0, 1]) / s,
            (m[0, 2] + m[2, 0]) / s,
            (m[1, 2] + m[2, 1]) / s,
            0.25 * s,
        )
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def _ts(ns: int):
    return fm.Timestamp(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


def _vector3(p) -> object:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _quaternion(T: np.ndarray) -> object:
    x, y, z, w = quat_xyzw_from_matrix(T[:3, :3])
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _pose(T: np.ndarray):
    return fm.Pose(position=_vector3(T[:3, 3]), orientation=_quaternion(T))


def _tf(ns: int, parent: str, child: str, T: np.ndarray):
    return fm.FrameTransform(
        timestamp=_ts(ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_vector3(T[:3, 3]),
        rotation=_quaternion(T),
    )


def _label(T: np.ndarray, color, text: str):
    """A billboard text at the origin of pose ``T``."""
    return fm.TextPrimitive(
        pose=_pose(T), billboard=True, font_size=12.0, scale_invariant=True, color=color, text=text
    )


def _sphere(T: np.ndarray, diameter_m: float, color):
    return fm.SpherePrimitive(pose=_pose(T), size=_vector3([diameter_m] * 3), color=color)


def _arrow(T: np.ndarray, shaft_m: tuple[float, float], head_m: tuple[float, float], color):
    """An arrow along +x of ``T``: shaft (length, diameter) and head (length, diameter) [m]."""
    return fm.ArrowPrimitive(
        pose=_pose(T),
        shaft_length=shaft_m[0],
        shaft_diameter=shaft_m[1],
        head_length=head_m[0],
        head_diameter=head_m[1],
        color=color,
    )


def _cylinder(T: np.ndarray, size_m, color):
    """A cylinder along local z of ``T``; ``size_m`` = (x diameter, y diameter, length)."""
    return fm.CylinderPrimitive(
        pose=_pose(T), size=_vector3(size_m), bottom_scale=1.0, top_scale=1.0, color=color
    )


def _replace_scene(ts, entities) -> bytes:
    """A SceneUpdate that deletes every earlier entity, then adds ``entities``."""
    return fm.SceneUpdate(
        deletions=[fm.SceneEntityDeletion(timestamp=ts, type=fm.SceneEntityDeletionType.All)],
        entities=entities,
    ).encode()


def _frame_with_x_along(direction: np.ndarray, position: np.ndarray) -> np.ndarray:
    """A pose whose +x axis points along ``direction`` (Foxglove arrows point along +x)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / (np.linalg.norm(d) or 1.0)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, d)
    y /= np.linalg.norm(y)
    z = np.cross(d, y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = d, y, z, position
    return T


_PALETTE = [
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
]


def _color(i: int, a: float = 0.8):
    r, g, b = _PALETTE[i % len(_PALETTE)]
    return fm.Color(r=r, g=g, b=b, a=a)


VIEW_MANTISSA_BITS = 11  # float32 mantissa bits kept in viewing clouds (relative step 2^-11)


def _truncate_mantissa(a: np.ndarray, keep_bits: int = VIEW_MANTISSA_BITS) -> None:
    """Zero the low mantissa bits of a float32 array in place (so that zstd compresses it).

    Keeping 11 of 23 bits bounds the relative error by 2^-11 ≈ 4.9e-4: 0.1 mm at 20 cm. Viewing
    only; the raw channel keeps the exact bytes.
    """
    u = a.view("<u4")
    u &= np.uint32((0xFFFFFFFF << (23 - keep_bits)) & 0xFFFFFFFF)


def frame_points(frame: Frame, exact: bool = False) -> np.ndarray:
    """The structured point array (:data:`POINT_DTYPE`) of a frame's finite-depth pixels.

    Points are in the camera optical frame, back-projected through the same pixel rays as every
    other stage (:func:`plantnbv.common.geometry.pixel_rays`, distortion included). Unless
    ``exact``, coordinates and amplitude keep :data:`VIEW_MANTISSA_BITS` mantissa bits.
    """
    rays = pixel_rays(frame.K, frame.distortion, frame.height, frame.width)
    pts = backproject(frame.depth_m, rays)
    ok = np.isfinite(frame.depth_m)
    out = np.empty(int(ok.sum()), dtype=POINT_DTYPE)
    p = pts[ok]
    out["x"], out["y"], out["z"] = p[:, 0], p[:, 1], p[:, 2]
    out["amplitude"] = frame.amplitude[ok]
    fl = frame.flags[ok]
    out["flags"] = fl
    out["jump_edge"] = (fl & int(PixelFlag.JUMP_EDGE)) != 0
    if not exact:
        for name in ("x", "y", "z", "amplitude"):
            col = np.ascontiguousarray(out[name])
            _truncate_mantissa(col)
            out[name] = col
    return out


def point_cloud(frame: Frame, frame_id: str) -> bytes:
    """A foxglove.PointCloud of the frame (see :func:`frame_points`)."""
    pts = frame_points(frame)
    types = {
        "<f4": fm.PackedElementFieldNumericType.Float32,
        "|u1": fm.PackedElementFieldNumericType.Uint8,
    }
    fields = [
        fm.PackedElementField(
            name=n, offset=POINT_DTYPE.fields[n][1], type=types[POINT_DTYPE[n].str]
        )
        for n in POINT_DTYPE.names
    ]
    return fm.PointCloud(
        timestamp=_ts(frame.stamp_ns),
        frame_id=frame_id,
        pose=_pose(np.eye(4)),
        point_stride=POINT_DTYPE.itemsize,
        fields=fields,
        data=pts.tobytes(),
    ).encode()


def amplitude_mono8(amplitude: np.ndarray) -> np.ndarray:
    """Amplitude scaled to 0–255 by its 99th percentile (NaN → 0), for display."""
    a = np.asarray(amplitude, dtype=np.float32)
    finite = np.isfinite(a)
    hi = float(np.percentile(a[finite], 99)) if finite.any() else 1.0
    hi = hi if hi > 0 else 1.0
    out = np.zeros(a.shape, dtype=np.uint8)
    out[finite] = np.clip(a[finite] / hi * 255.0, 0, 255).astype(np.uint8)
    return out


def _image_header(frame: Frame, frame_id: str) -> dict:
    """The fields an image and its calibration share: stamp, frame id, size in pixels."""
    return {
        "timestamp": _ts(frame.stamp_ns),
        "frame_id": frame_id,
        "width": frame.width,
        "height": frame.height,
    }


def amplitude_image(frame: Frame, frame_id: str) -> bytes:
    """A foxglove.RawImage (mono8, scaled by :func:`amplitude_mono8`) of the frame's amplitude."""
    img = amplitude_mono8(frame.amplitude)
    return fm.RawImage(
        **_image_header(frame, frame_id),
        encoding="mono8",
        step=frame.width,
        data=img.tobytes(),
    ).encode()


def calibration(frame: Frame, frame_id: str) -> bytes:
    """A foxglove.CameraCalibration of the frame's intrinsics (plumb_bob k1 k2 p1 p2 k3)."""
    K = np.asarray(frame.K, dtype=np.float64)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return fm.CameraCalibration(
        **_image_header(frame, frame_id),
        distortion_model="plumb_bob",
        D=[float(v) for v in frame.distortion],
        K=[float(v) for v in K.ravel()],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(v) for v in P.ravel()],
    ).encode()


def joint_states(q, dq, stamp_ns: int) -> bytes:
    """A foxglove.JointStates of the WAM joints."""
    return fm.JointStates(
        timestamp=_ts(stamp_ns),
        joints=[
            fm.JointState(name=n, position=float(p), velocity=float(v))
            for n, p, v in zip(WAM_JOINT_NAMES, q, dq, strict=False)
        ],
    ).encode()


def leaves_scene(seg: Segmentation, frame_id: str) -> bytes:
    """A foxglove.SceneUpdate: one disc + label per leaf, one sphere + label per region."""
    ts = _ts(seg.stamp_ns)
    entities = []
    for leaf in seg.leaves:
        n = np.asarray(leaf.normal, dtype=np.float64)
        c = np.asarray(leaf.centroid_m, dtype=np.float64)
        T = _frame_with_x_along(n, c)
        # the cylinder's axis is its local z: turn x→normal into z→normal
        Tz = np.eye(4)
        Tz[:3, 0], Tz[:3, 1], Tz[:3, 2], Tz[:3, 3] = T[:3, 1], T[:3, 2], T[:3, 0], c
        d = 2.0 * math.sqrt(max(leaf.area_m2, 0.0) / math.pi)
        label = np.eye(4)
        label[:3, 3] = c + 0.01 * n
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=frame_id,
                id=f"leaf-{leaf.id}",
                metadata=[
                    fm.KeyValuePair(key="area_m2", value=f"{leaf.area_m2:.6f}"),
                    fm.KeyValuePair(key="n_pixels", value=str(leaf.n_pixels)),
                    fm.KeyValuePair(key="rms_m", value=f"{leaf.rms_m:.5f}"),
                ],
                cylinders=[_cylinder(Tz, (d, d, 0.001), _color(leaf.id, 0.5))],
                arrows=[_arrow(T, (0.02, 0.001), (0.005, 0.003), _color(leaf.id, 1.0))],
                texts=[
                    _label(
                        label,
                        fm.Color(r=1, g=1, b=1, a=1),
                        f"leaf {leaf.id}: {leaf.area_m2 * 1e4:.1f} cm²",
                    )
                ],
            )
        )
    for i, reg in enumerate(seg.regions):
        T = np.eye(4)
        T[:3, 3] = reg.median_point_m
        col = (
            fm.Color(r=1.0, g=0.1, b=0.1, a=0.9)
            if reg.kind == "occlusion"
            else fm.Color(r=1.0, g=0.6, b=0.0, a=0.9)
        )
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=frame_id,
                id=f"region-{i}",
                spheres=[_sphere(T, 0.006, col)],
                texts=[
                    _label(T, col, f"{reg.kind} ({reg.n_points} pts) leaves {list(reg.leaf_ids)}")
                ],
            )
        )
    return _replace_scene(ts, entities)


def goal_scene(goal: NBVGoal, frame_id: str) -> bytes:
    """A foxglove.SceneUpdate of a goal: the goal camera's optical axis, the pivot, the axis."""
    ts = _ts(goal.stamp_ns)
    G = np.asarray(goal.T_world_camera_goal, dtype=np.float64)
    pivot = np.asarray(goal.pivot_m, dtype=np.float64)
    cam_arrow = _frame_with_x_along(G[:3, 2], G[:3, 3])
    axis_arrow = _frame_with_x_along(goal.axis, pivot)
    P = np.eye(4)
    P[:3, 3] = pivot
    green = fm.Color(r=0.1, g=0.9, b=0.2, a=1.0)
    ent = fm.SceneEntity(
        timestamp=ts,
        frame_id=frame_id,
        id="goal",
        metadata=[
            fm.KeyValuePair(key="seq", value=str(goal.seq)),
            fm.KeyValuePair(key="frame_seq", value=str(goal.frame_seq)),
            fm.KeyValuePair(key="angle_deg", value=f"{math.degrees(goal.angle_rad):.2f}"),
            fm.KeyValuePair(key="target_leaf", value=str(goal.target_leaf)),
        ],
        arrows=[
            _arrow(
                cam_arrow,
                (float(np.linalg.norm(pivot - G[:3, 3])) or 0.05, 0.002),
                (0.01, 0.006),
                green,
            ),
            _arrow(
                axis_arrow, (0.04, 0.0015), (0.008, 0.004), fm.Color(r=0.9, g=0.9, b=0.1, a=1.0)
            ),
        ],
        spheres=[_sphere(P, 0.008, green)],
        texts=[_label(G, green, f"goal {goal.seq}: {goal.reason}")],
    )
    return _replace_scene(ts, [ent])


@dataclass(frozen=True)
class LinkCylinder:
    """One cylinder visual of a URDF link: pose in the link frame, size, colour."""

    link: str
    T_link_visual: np.ndarray
    radius_m: float
    length_m: float
    rgba: tuple[float, float, float, float]


def urdf_origin_matrix(el) -> np.ndarray:
    """4×4 of a URDF ``<origin xyz rpy>`` (``R = Rz(yaw)·Ry(pitch)·Rx(roll)``; None → identity)."""
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    r, p, y = (float(v) for v in el.get("rpy", "0 0 0").split())
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = xyz
    return T


def urdf_cylinders(urdf: str) -> list[LinkCylinder]:
    """The cylinder visuals of a URDF (other geometry is not drawn)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(urdf)
    colours = {}
    for m in root.iter("material"):
        c = m.find("color")
        if m.get("name") and c is not None:
            colours[m.get("name")] = tuple(float(v) for v in c.get("rgba", "0.7 0.7 0.7 1").split())
    out = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            cyl = vis.find("geometry/cylinder")
            if cyl is None:
                continue
            mat = vis.find("material")
            rgba = colours.get(mat.get("name") if mat is not None else "", (0.7, 0.7, 0.7, 1.0))
            out.append(
                LinkCylinder(
                    link.get("name"),
                    urdf_origin_matrix(vis.find("origin")),
                    float(cyl.get("radius")),
                    float(cyl.get("length")),
                    rgba,
                )
            )
    return out


def arm_scene(
    cylinders: list[LinkCylinder],
    T_world_link: dict[str, np.ndarray],
    stamp_ns: int,
    entity_id: str,
) -> bytes:
    """A foxglove.SceneUpdate drawing the arm's cylinders at the link poses (world frame)."""
    ts = _ts(stamp_ns)
    prims = [
        _cylinder(
            T_world_link[c.link] @ c.T_link_visual,
            (2 * c.radius_m, 2 * c.radius_m, c.length_m),
            fm.Color(r=c.rgba[0], g=c.rgba[1], b=c.rgba[2], a=c.rgba[3]),
        )
        for c in cylinders
        if c.link in T_world_link
    ]
    ent = fm.SceneEntity(timestamp=ts, frame_id="world", id=entity_id, cylinders=prims)
    return fm.SceneUpdate(entities=[ent]).encode()


def find_pose(obj, name: str, depth: int = 0) -> np.ndarray | None:
    """A finite 4×4 matrix stored under key ``name`` anywhere in a nested config dict, or None."""
    if depth > 4 or not isinstance(obj, dict):
        return None
    for k, v in obj.items():
        if k == name:
            try:
                T = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                return None
            if T.shape == (4, 4) and np.all(np.isfinite(T)):
                return T
        found = find_pose(v, name, depth + 1)
        if found is not None:
            return found
    return None


class ViewBuilder:
    """Turns decoded messages into :class:`View` items; remembers the arm's mounting transforms.

    Args:
        arm_tf_period_s: minimum spacing of transform / joint-state views from ArmState (≥ 100 Hz
            input is thinned to what a viewer needs).
        frame_period_s: minimum spacing of the frame views (0: every frame).
    """

    def __init__(self, arm_tf_period_s: float = 1.0 / 30.0, frame_period_s: float = 0.0) -> None:
        self.arm_tf_period_ns = int(arm_tf_period_s * 1e9)
        self.frame_period_ns = int(frame_period_s * 1e9)
        self.T_flange_camera: dict[str, np.ndarray] = {}
        self.T_world_base: dict[str, np.ndarray] = {}
        self._arm_seen: set[str] = set()
        self._last_arm_ns: dict[tuple[str, str], int] = {}
        self.last_tf_ns = -1  # stamp of the newest /tf message built (/tf stays in time order)
        self.tf_dropped = 0
        self.robots: dict[str, tuple] = {}  # key → (RobotDescription, cylinders)

    @staticmethod
    def frame_ids(cell: str) -> dict[str, str]:
        """Frame ids of a cell: ``world`` shared, every other frame ``<cell>/<name>``."""
        return {n: f"{cell}/{n}" for n in ("base", "flange", "camera", "goal_camera")} | {
            "world": "world"
        }

    def learn_status(self, status: Status) -> None:
        """Pick up ``T_flange_camera`` / ``T_world_base`` from an arm node's status config."""
        T = find_pose(status.config, "T_flange_camera")
        B = find_pose(status.config, "T_world_base")
        cell = status.config.get("cell", None) if isinstance(status.config, dict) else None
        key = cell if isinstance(cell, str) else "*"
        if T is not None:
            self.T_flange_camera[key] = T
            self._learn_robot(key, T, B)
        if B is not None:
            self.T_world_base[key] = B

    def _learn_robot(self, key: str, T_flange_camera: np.ndarray, T_world_base) -> None:
        """The arm's drawing, when ``plantnbv-arm`` (its URDF generator) is installed."""
        try:
            from plantnbv.arm_bridge.urdf import robot_description
        except ImportError:
            return
        B = np.eye(4) if T_world_base is None else T_world_base
        old = self.robots.get(key)
        if (
            old is not None
            and np.array_equal(old[0].static[-1][2], T_flange_camera)
            and np.array_equal(old[0].T_world_base, B)
        ):
            return  # unchanged (status configs repeat every second)
        robot = robot_description(T_flange_camera, B, None)
        self.robots[key] = (robot, urdf_cylinders(robot.urdf))

    def arm_links(self, robot, q) -> dict[str, np.ndarray]:
        """World pose of every link of a robot description at joint positions ``q``."""
        poses = {"base": np.asarray(robot.T_world_base, dtype=np.float64)}
        for parent, child, T in robot.moving(np.asarray(q)) + robot.static:
            poses[child] = poses[parent] @ T
        return poses

    def _mount(self, table: dict[str, np.ndarray], cell: str) -> np.ndarray | None:
        return table.get(cell, table.get("*"))

    def _camera_tfs(self, cell: str, stamp_ns: int, T_world_camera: np.ndarray) -> bytes:
        """world → base → flange → camera; the camera's parent is always the flange."""
        ids = self.frame_ids(cell)
        B = self._mount(self.T_world_base, cell)
        B = np.eye(4) if B is None else B
        H = self._mount(self.T_flange_camera, cell)
        H = np.eye(4) if H is None else H
        T_base_flange = invert_pose(B) @ T_world_camera @ invert_pose(H)
        tfs = [
            _tf(stamp_ns, ids["world"], ids["base"], B),
            _tf(stamp_ns, ids["base"], ids["flange"], T_base_flange),
            _tf(stamp_ns, ids["flange"], ids["camera"], H),
        ]
        return fm.FrameTransforms(transforms=tfs).encode()

    def _tf_in_order(self, stamp_ns: int) -> bool:
        """Whether a /tf message stamped ``stamp_ns`` keeps the channel in time order (records it)."""
        if stamp_ns < self.last_tf_ns:
            self.tf_dropped += 1
            return False
        self.last_tf_ns = stamp_ns
        return True

    def _due(self, cell: str, what: str, stamp_ns: int, period_ns: int | None = None) -> bool:
        period = self.arm_tf_period_ns if period_ns is None else period_ns
        last = self._last_arm_ns.get((cell, what))
        if last is not None and 0 <= stamp_ns - last < period:
            return False
        self._last_arm_ns[(cell, what)] = stamp_ns
        return True

    def build(self, cell: str, msg: Message) -> Iterator[View]:
        """The views of one message of ``cell`` (none for types without a view)."""
        ids = self.frame_ids(cell)
        base = f"/view/{cell}"
        if isinstance(msg, Frame):
            if self.frame_period_ns and not self._due(
                cell, "frame", msg.stamp_ns, self.frame_period_ns
            ):
                return
            yield View(
                f"{base}/points", "PointCloud", point_cloud(msg, ids["camera"]), msg.stamp_ns
            )
            yield View(
                f"{base}/amplitude", "RawImage", amplitude_image(msg, ids["camera"]), msg.stamp_ns
            )
            yield View(
                f"{base}/calibration",
                "CameraCalibration",
                calibration(msg, ids["camera"]),
                msg.stamp_ns,
            )
            # the arm's own pose stream is the better source
            if cell not in self._arm_seen and self._tf_in_order(msg.stamp_ns):
                yield View(
                    "/tf",
                    "FrameTransforms",
                    self._camera_tfs(cell, msg.stamp_ns, msg.T_world_camera),
                    msg.stamp_ns,
                )
        elif isinstance(msg, ArmState):
            self._arm_seen.add(cell)
            if self._due(cell, "tf", msg.stamp_ns) and self._tf_in_order(msg.stamp_ns):
                yield View(
                    "/tf",
                    "FrameTransforms",
                    self._camera_tfs(cell, msg.stamp_ns, msg.T_world_camera),
                    msg.stamp_ns,
                )
                yield View(
                    f"{base}/joints",
                    "JointStates",
                    joint_states(msg.q_rad, msg.dq_rad_s, msg.stamp_ns),
                    msg.stamp_ns,
                )
                robot = self.robots.get(cell, self.robots.get("*"))
                if robot is not None:
                    links = self.arm_links(robot[0], msg.q_rad)
                    scene = arm_scene(robot[1], links, msg.stamp_ns, f"{cell}/arm")
                    yield View(f"{base}/arm", "SceneUpdate", scene, msg.stamp_ns)
        elif isinstance(msg, JointState):
            if self._due(cell, "joint_state", msg.stamp_ns):
                yield View(
                    f"{base}/joint_state",
                    "JointStates",
                    joint_states(msg.q_rad, msg.dq_rad_s, msg.stamp_ns),
                    msg.stamp_ns,
                )
        elif isinstance(msg, Segmentation):
            yield View(
                f"{base}/leaves", "SceneUpdate", leaves_scene(msg, ids["world"]), msg.stamp_ns
            )
        elif isinstance(msg, NBVGoal):
            yield View(f"{base}/goal", "SceneUpdate", goal_scene(msg, ids["world"]), msg.stamp_ns)
            # the goal pose is fixed in the world: valid at the latest /tf time too
            ns = max(msg.stamp_ns, self.last_tf_ns)
            self._tf_in_order(ns)
            tf = fm.FrameTransforms(
                transforms=[_tf(ns, ids["world"], ids["goal_camera"], msg.T_world_camera_goal)]
            )
            yield View("/tf", "FrameTransforms", tf.encode(), ns)
