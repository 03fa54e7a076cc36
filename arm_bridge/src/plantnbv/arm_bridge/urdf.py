"""A URDF of the WAM and its camera mount, generated from the project's DH model.

The kinematic tree is exactly :func:`plantnbv.arm_bridge.model.build_pinocchio_model`'s: joint
``wam_j1`` sits :data:`~plantnbv.arm_bridge.model.SHOULDER_HEIGHT_M` above ``base``; joint
``wam_j<i+1>`` is placed on ``link_<i>`` by DH row i (``Tz(d)·Tx(a)·Rx(α)``, θ = 0) and turns
about its local z; ``flange`` hangs on ``link_7`` by DH row 7, ``camera`` (the optical frame) on
``flange`` by ``T_flange_camera``. Geometry is plain cylinders (a housing about each joint axis
and a segment to the next joint), no meshes. Link names carry a prefix (``<cell>/``) so that
they match the cell's frame ids on ``/tf``.

URDF conventions (ROS ``urdf`` XML specification): ``origin rpy`` is roll, pitch, yaw about the
fixed x, y, z axes, i.e. ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np

from plantnbv.arm_bridge.model import (
    JOINT_NAMES,
    N_JOINTS,
    SHOULDER_HEIGHT_M,
    WAM7_DH,
    WAM7_LOWER_RAD,
    WAM7_UPPER_RAD,
    dh_transform,
)

LINK_NAMES = tuple(f"link_{i}" for i in range(1, N_JOINTS + 1))
HOUSING_RADIUS_M = 0.045
HOUSING_LENGTH_M = 0.09
SEGMENT_RADIUS_M = 0.035
BASE_RADIUS_M = 0.09
JOINT_VELOCITY_RAD_S = 1.5  # nominal, for the URDF <limit> element
JOINT_EFFORT_NM = 30.0


def joint_placements() -> list[np.ndarray]:
    """The 4×4 placement of each joint in its parent link (θ = 0), joints 1..7."""
    out = [np.eye(4)]
    out[0][2, 3] = SHOULDER_HEIGHT_M
    out += [dh_transform(a, alpha, d, 0.0) for a, alpha, d in WAM7_DH[:-1]]
    return out


def flange_placement() -> np.ndarray:
    """The flange in ``link_7`` (DH row 7, θ = 0)."""
    a, alpha, d = WAM7_DH[-1]
    return dh_transform(a, alpha, d, 0.0)


def _rz(theta_rad: float) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def moving_transforms(q_rad) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, T_parent_child) of the 7 revolute joints at ``q_rad`` (unprefixed names)."""
    q = np.asarray(q_rad, dtype=np.float64)
    parents = ("base", *LINK_NAMES[:-1])
    return [
        (parents[i], LINK_NAMES[i], P @ _rz(float(q[i]))) for i, P in enumerate(joint_placements())
    ]


def static_transforms(T_flange_camera) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, T) of the fixed joints: ``link_7 → flange → camera``."""
    return [
        ("link_7", "flange", flange_placement()),
        ("flange", "camera", np.asarray(T_flange_camera, dtype=np.float64)),
    ]


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix (``R = Rz(y)·Ry(p)·Rx(r)``)."""
    R = np.asarray(R, dtype=np.float64)
    pitch = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: put the whole rotation into yaw
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +z onto ``direction`` (Rodrigues' formula)."""
    d = direction / np.linalg.norm(direction)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s, c = np.linalg.norm(axis), float(np.dot(z, d))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def _origin(T: np.ndarray) -> str:
    r, p, y = rpy_from_matrix(T[:3, :3])
    t = T[:3, 3]
    return f'<origin xyz="{t[0]:.6g} {t[1]:.6g} {t[2]:.6g}" rpy="{r:.6g} {p:.6g} {y:.6g}"/>'


def _cylinder(T: np.ndarray, radius_m: float, length_m: float, material: str) -> str:
    return (
        f'    <visual>{_origin(T)}<geometry><cylinder radius="{radius_m:.4g}" '
        f'length="{length_m:.4g}"/></geometry><material name="{material}"/></visual>'
    )


def _segment(to_m: np.ndarray) -> str:
    """A cylinder from the link origin to a point (the next joint)."""
    length = float(np.linalg.norm(to_m))
    T = np.eye(4)
    T[:3, :3] = _z_to(to_m)
    T[:3, 3] = to_m / 2
    return _cylinder(T, SEGMENT_RADIUS_M, length, "link")


def wam_urdf(
    T_flange_camera, prefix: str = "", lower_rad=WAM7_LOWER_RAD, upper_rad=WAM7_UPPER_RAD
) -> str:
    """The URDF text of the WAM with its camera.

    Args:
        T_flange_camera: 4×4 flange → camera optical frame (the mount).
        prefix: prepended to every link name (``"<cell>/"`` to match the cell's frame ids).
        lower_rad, upper_rad: joint limits [rad].

    Returns:
        URDF XML (robot ``wam7``), links ``base``, ``link_1`` … ``link_7``, ``flange``, ``camera``.
    """
    placements = joint_placements()
    links: dict[str, list[str]] = {"base": [], **{n: [] for n in LINK_NAMES}}
    Tb = np.eye(4)
    Tb[2, 3] = SHOULDER_HEIGHT_M / 2
    links["base"].append(_cylinder(Tb, BASE_RADIUS_M, SHOULDER_HEIGHT_M, "base"))
    nxt = [*placements[1:], flange_placement()]
    for i, name in enumerate(LINK_NAMES):
        links[name].append(_cylinder(np.eye(4), HOUSING_RADIUS_M, HOUSING_LENGTH_M, "joint"))
        if np.linalg.norm(nxt[i][:3, 3]) > 0.01:
            links[name].append(_segment(nxt[i][:3, 3]))
    links["flange"] = [_cylinder(np.eye(4), 0.04, 0.01, "joint")]
    Tc = np.eye(4)
    Tc[2, 3] = -0.02
    links["camera"] = [_cylinder(Tc, 0.03, 0.04, "camera")]
    out = [
        '<?xml version="1.0"?>',
        '<robot name="wam7">',
        '  <material name="base"><color rgba="0.3 0.3 0.3 1"/></material>',
        '  <material name="link"><color rgba="0.75 0.75 0.78 1"/></material>',
        '  <material name="joint"><color rgba="0.2 0.35 0.6 1"/></material>',
        '  <material name="camera"><color rgba="0.9 0.4 0.1 1"/></material>',
    ]
    for name, visuals in links.items():
        out.append(f"  <link name={quoteattr(prefix + name)}>")
        out += visuals
        out.append("  </link>")
    parents = ("base", *LINK_NAMES[:-1])
    for i, P in enumerate(placements):
        out += [
            f'  <joint name="{JOINT_NAMES[i]}" type="revolute">',
            f"    <parent link={quoteattr(prefix + parents[i])}/>",
            f"    <child link={quoteattr(prefix + LINK_NAMES[i])}/>",
            f"    {_origin(P)}",
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{lower_rad[i]:.6g}" upper="{upper_rad[i]:.6g}" '
            f'effort="{JOINT_EFFORT_NM:g}" velocity="{JOINT_VELOCITY_RAD_S:g}"/>',
            "  </joint>",
        ]
    for parent, child, T in static_transforms(T_flange_camera):
        out += [
            f'  <joint name="{child}_joint" type="fixed">',
            f"    <parent link={quoteattr(prefix + parent)}/>",
            f"    <child link={quoteattr(prefix + child)}/>",
            f"    {_origin(T)}",
            "  </joint>",
        ]
    out.append("</robot>")
    return "\n".join(out) + "\n"


def robot_description(T_flange_camera, T_world_base, cell: str | None):
    """The :class:`~plantnbv.common.ros2.mirror.RobotDescription` of the WAM in ``cell``.

    The URDF's link names are ``<cell>/<name>`` (bare names when ``cell`` is None or empty).
    """
    from plantnbv.common.ros2.mirror import RobotDescription

    return RobotDescription(
        urdf=wam_urdf(T_flange_camera, prefix=f"{cell}/" if cell else ""),
        T_world_base=np.asarray(T_world_base, dtype=np.float64),
        static=static_transforms(T_flange_camera),
        moving=moving_transforms,
    )
