"""Barrett WAM 7-DoF kinematic model (pinocchio), built from the published DH table.

Standard Denavit–Hartenberg convention (Denavit & Hartenberg 1955; Spong, Hutchinson & Vidyasagar,
*Robot Modeling and Control*, 2006, §3.2): the transform from DH frame i−1 to frame i is
``T = Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``. Parameters and joint limits from the Barrett WAM
User's Manual (Table 5) and libbarrett ``config/wam7w.conf``:

====  ========  ======  =======
 i     a [m]     α       d [m]
====  ========  ======  =======
 1     0         −π/2    0
 2     0          π/2    0
 3     0.045     −π/2    0.55
 4    −0.045      π/2    0
 5     0         −π/2    0.30
 6     0          π/2    0
 7     0          0      0.060
====  ========  ======  =======

Frames:

* ``base`` — the arm's mounting base; DH frame 0 (the shoulder) lies 0.346 m above it along z.
  The pinocchio universe frame is ``base``.
* ``flange`` — DH frame 7 (the tool plate).
* ``camera`` — the camera optical frame (x right, y down, z forward), ``T_flange_camera`` from
  configuration (hand-eye calibration).
* ``world`` — ``T_world_base`` from configuration (identity by default: world = base).

In pinocchio a revolute joint is "placement, then rotation about the joint z": joint i gets the
placement ``Tz(d)·Tx(a)·Rx(α)`` of DH row i−1 (``Tz(0.346)`` for joint 1), and the flange frame
hangs on joint 7 with DH row 7's placement, which reproduces the DH product exactly.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pinocchio as pin

from plantnbv.arm_bridge.errors import ArmConfigError, KinematicsError

N_JOINTS = 7

#: Height of DH frame 0 (the shoulder) above the mounting base [m].
SHOULDER_HEIGHT_M = 0.346

#: DH rows (a [m], alpha [rad], d [m]) for joints 1..7.
WAM7_DH = (
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0.0),
    (0.0, -math.pi / 2, 0.30),
    (0.0, math.pi / 2, 0.0),
    (0.0, 0.0, 0.060),
)

#: Published joint limits [rad].
WAM7_LOWER_RAD = (-2.6, -1.985, -2.8, -0.9, -4.55, -1.5707, -3.0)
WAM7_UPPER_RAD = (2.6, 1.985, 2.8, 3.1, 1.24, 1.5707, 3.0)

#: Joint names used in messages.
JOINT_NAMES = tuple(f"wam_j{i}" for i in range(1, N_JOINTS + 1))

#: Barrett's home/park pose; it lies just outside J2's limit (−2 < −1.985), so it is not a valid
#: planning target — :func:`clamp_to_limits` maps it inside when a start pose must be derived from it.
WAM7_HOME_RAD = (0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0)

#: A comfortable start configuration inside the limits: camera ~0.45 m above the table in front
#: of the arm, looking down.
DEFAULT_START_Q_RAD = (0.0, 0.75, 0.0, 2.0, 0.0, 0.4, 0.0)


def _default_T_flange_camera() -> tuple[tuple[float, ...], ...]:
    # Camera optical z along flange z, 3 cm out from the tool plate; optical x along flange x.
    return ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.03), (0.0, 0.0, 0.0, 1.0))


def _identity4() -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.eye(4))


def dh_transform(a_m: float, alpha_rad: float, d_m: float, theta_rad: float) -> np.ndarray:
    """Standard DH link transform ``Rz(θ)·Tz(d)·Tx(a)·Rx(α)`` (Spong et al. 2006, eq. 3.10).

    Returns:
        4×4 float64 transform from frame i−1 to frame i (``T_{i-1}_{i}``).
    """
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    return np.array(
        [
            [ct, -st * ca, st * sa, a_m * ct],
            [st, ct * ca, -ct * sa, a_m * st],
            [0.0, sa, ca, d_m],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _as_pose(value, name: str) -> np.ndarray:
    T = np.asarray(value, dtype=np.float64)
    if T.shape == (16,):
        T = T.reshape(4, 4)
    if T.shape != (4, 4):
        raise ArmConfigError(f"{name} must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ArmConfigError(f"{name} has non-finite entries: {T.tolist()}")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise ArmConfigError(f"{name} bottom row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise ArmConfigError(f"{name} rotation is not a proper rotation matrix: {R.tolist()}")
    return T


@dataclasses.dataclass(frozen=True)
class ArmModelConfig:
    """Kinematic configuration of the WAM and its camera.

    Attributes:
        T_flange_camera: 4×4 flange → camera optical frame (hand-eye) [m]; default: optical axis
            along flange z, 0.03 m out from the tool plate.
        T_world_base: 4×4 pose of the mounting base in the world [m]; default identity.
        lower_rad: lower joint limits [rad] (published WAM limits by default).
        upper_rad: upper joint limits [rad].
    """

    T_flange_camera: tuple = dataclasses.field(default_factory=_default_T_flange_camera)
    T_world_base: tuple = dataclasses.field(default_factory=_identity4)
    lower_rad: tuple = WAM7_LOWER_RAD
    upper_rad: tuple = WAM7_UPPER_RAD

    def __post_init__(self) -> None:
        for name in ("T_flange_camera", "T_world_base"):
            T = _as_pose(getattr(self, name), name)
            object.__setattr__(self, name, tuple(tuple(float(v) for v in row) for row in T))
        lo = np.asarray(self.lower_rad, dtype=np.float64)
        hi = np.asarray(self.upper_rad, dtype=np.float64)
        if lo.shape != (N_JOINTS,) or hi.shape != (N_JOINTS,):
            raise ArmConfigError(
                f"lower_rad/upper_rad need {N_JOINTS} values, got {lo.shape} and {hi.shape}"
            )
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ArmConfigError(
                f"joint limits must be finite with lower < upper, got {lo.tolist()} / {hi.tolist()}"
            )
        object.__setattr__(self, "lower_rad", tuple(lo.tolist()))
        object.__setattr__(self, "upper_rad", tuple(hi.tolist()))


class WamModel:
    """The WAM's pinocchio model plus the camera and world transforms.

    Pinocchio ``Data`` is not thread-safe; each thread gets its own (``self.data``), so one model
    can serve the state publisher, the planner and the reachability queryable at once.

    Attributes:
        model: the ``pinocchio.Model`` (universe = mounting base).
        flange_id: frame id of ``flange``.
        camera_id: frame id of ``camera``.
        lower_rad, upper_rad: joint limits (7,) [rad].
        T_flange_camera, T_world_base: 4×4 transforms.
        joint_placements: (7, 4, 4) each joint's placement in its parent (the batched FK's
            chain, :func:`~plantnbv.arm_bridge.kinematics.camera_poses_world`).
    """

    def __init__(self, config: ArmModelConfig | None = None) -> None:
        self.config = config or ArmModelConfig()
        self.lower_rad = np.array(self.config.lower_rad)
        self.upper_rad = np.array(self.config.upper_rad)
        self.T_flange_camera = np.array(self.config.T_flange_camera)
        self.T_world_base = np.array(self.config.T_world_base)
        self.T_base_world = np.linalg.inv(self.T_world_base)
        self.model = build_pinocchio_model(self.lower_rad, self.upper_rad, self.T_flange_camera)
        self.flange_id = self.model.getFrameId("flange")
        self.camera_id = self.model.getFrameId("camera")
        self.joint_placements = np.ascontiguousarray(
            [self.model.jointPlacements[j].homogeneous for j in range(1, self.model.njoints)]
        )
        self._local = threading.local()

    @property
    def data(self) -> pin.Data:
        """This thread's pinocchio ``Data``."""
        d = getattr(self._local, "data", None)
        if d is None:
            d = self.model.createData()
            self._local.data = d
        return d

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame id of ``"flange"`` or ``"camera"``."""
        if frame == "flange":
            return self.flange_id
        if frame == "camera":
            return self.camera_id
        raise KinematicsError(f"frame must be 'flange' or 'camera', got {frame!r}")

    def check_q(self, q, name: str = "q") -> np.ndarray:
        """Validate a joint vector: shape (7,), finite. Returns it as float64."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (N_JOINTS,):
            raise KinematicsError(f"{name} must have {N_JOINTS} joint values, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise KinematicsError(f"{name} has non-finite values: {q.tolist()}")
        return q

    def within_limits(self, q, tol_rad: float = 1e-9) -> bool:
        """True when every joint is inside ``[lower - tol, upper + tol]``."""
        q = np.asarray(q, dtype=np.float64)
        return bool(np.all(q >= self.lower_rad - tol_rad) and np.all(q <= self.upper_rad + tol_rad))

    def limit_violations(self, q, tol_rad: float = 1e-9) -> list[str]:
        """Human-readable list of joints outside their limits (empty when within)."""
        q = np.asarray(q, dtype=np.float64)
        out = []
        for i in range(N_JOINTS):
            if q[i] < self.lower_rad[i] - tol_rad or q[i] > self.upper_rad[i] + tol_rad:
                out.append(
                    f"J{i + 1}={q[i]:.4f} rad outside [{self.lower_rad[i]}, {self.upper_rad[i]}]"
                )
        return out

    def clamp_to_limits(self, q) -> np.ndarray:
        """Clip a joint vector into the limits."""
        return np.clip(np.asarray(q, dtype=np.float64), self.lower_rad, self.upper_rad)

    def random_q(self, rng: np.random.Generator, margin_rad: float = 0.0) -> np.ndarray:
        """A uniformly random configuration inside the limits shrunk by ``margin_rad``."""
        return rng.uniform(self.lower_rad + margin_rad, self.upper_rad - margin_rad)


def build_pinocchio_model(lower_rad, upper_rad, T_flange_camera) -> pin.Model:
    """Build the WAM as a pinocchio model with frames ``flange`` and ``camera``.

    Args:
        lower_rad: (7,) lower joint limits [rad].
        upper_rad: (7,) upper joint limits [rad].
        T_flange_camera: 4×4 flange → camera optical frame.

    Returns:
        A kinematics-only ``pinocchio.Model`` (unit effort/velocity bounds, no inertias).
    """
    m = pin.Model()
    m.name = "wam7"
    parent = 0
    placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, SHOULDER_HEIGHT_M]))
    for i, (a, alpha, d) in enumerate(WAM7_DH):
        jid = m.addJoint(
            parent,
            pin.JointModelRZ(),
            placement,
            JOINT_NAMES[i],
            np.array([1.0]),
            np.array([1.0]),
            np.array([lower_rad[i]]),
            np.array([upper_rad[i]]),
        )
        placement = pin.SE3(dh_transform(a, alpha, d, 0.0))
        parent = jid
    flange = m.addFrame(pin.Frame("flange", parent, 0, placement, pin.FrameType.OP_FRAME))
    cam_placement = placement * pin.SE3(np.asarray(T_flange_camera, dtype=np.float64))
    m.addFrame(pin.Frame("camera", parent, flange, cam_placement, pin.FrameType.OP_FRAME))
    return m
