"""Every message plantnbv sends, as frozen dataclasses (docs/wire.md; docs/design.md, "Messages").

Each message class carries ``SCHEMA`` (its wire name) and ``VERSION``; each field declares its wire
type through :func:`field` metadata, which the codec (:mod:`plantnbv.common.codec`) uses to encode
and to validate on decode. Array fields name their dtype and shape; symbolic dimensions ("H", "W",
"N") must agree across the fields of one message.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

WAM_JOINT_NAMES: tuple[str, ...] = tuple(f"wam_j{i}" for i in range(1, 8))


class PixelFlag(enum.IntFlag):
    """Per-pixel bitmask of a :class:`Frame` (``flags``, uint8)."""

    VALID = 1  # a finite depth was measured
    JUMP_EDGE = 2  # a mixed (flying) pixel on a depth discontinuity: kept, it is the NBV signal
    OUT_OF_BOX = 4  # outside the plant's bounding box (background)
    LOW_AMPLITUDE = 8  # amplitude below the camera's reliability threshold
    SATURATED = 16  # the pixel saturated during integration


class ArmStatus(enum.StrEnum):
    """Status of the arm in :class:`ArmState` / :class:`JointState`."""

    IDLE = "idle"
    MOVING = "moving"
    REACHED = "reached"
    FAULT = "fault"


#: ``NBVGoal.region_kind`` of a coverage view: rotated about the observed plant's middle, not
#: about a jump-edge region (the planner's ``ours`` strategy, docs/planner.md, "Coverage view").
COVERAGE_GOAL = "coverage"


class RegionKind(enum.StrEnum):
    """Kind of a jump-edge region of interest (paper Sec. 2.3)."""

    OCCLUSION = "occlusion"
    AMBIGUITY = "ambiguity"


class ReasonCode(enum.StrEnum):
    """Why a goal or a query was refused, or why an arm is not moving: the typed cause.

    Carried as ``reason_code`` next to the human text (``message`` / ``reason``). Receivers
    branch on the code, never on the text. ``NONE`` ("") means no refusal.
    """

    NONE = ""
    BAD_GOAL = "bad_goal"  # malformed or non-rigid pose, wrong shape, undecodable payload
    NON_FINITE = "non_finite"  # NaN or inf in a pose, pivot or joint value
    STALE = "stale"  # stamped older than the goal timeout
    FUTURE = "future"  # stamped later than now plus the allowed clock skew
    UNKNOWN_SENDER = "unknown_sender"  # planner_id not allowed
    DUPLICATE = "duplicate"  # this (planner_id, seq) goal was already accepted
    BUSY = "busy"  # another goal is executing and may not be preempted
    PREEMPTED = "preempted"  # replaced by a newer goal while executing
    FAULT = "fault"  # the arm is faulted: clear the fault first
    UNREACHABLE = "unreachable"  # no IK solution within the budget
    WORKSPACE = "workspace"  # the camera (or a path sample) leaves the workspace box
    PLANT_DISTANCE = "plant_distance"  # the camera comes closer to the plant than allowed
    PIVOT = "pivot"  # the pivot is not in front of the goal camera within the working range
    JOINT_LIMITS = "joint_limits"
    VELOCITY_LIMITS = "velocity_limits"
    ACCELERATION_LIMITS = "acceleration_limits"
    TIMEOUT = "timeout"  # the arm did not reach the goal in time
    ERROR = "error"  # an internal error of the bridge (see the text)


REASON_CODES: tuple[str, ...] = tuple(c.value for c in ReasonCode)


# --- field specifications --------------------------------------------------------------------


@dataclass(frozen=True)
class Spec:
    """Wire type of one field. ``kind`` is one of int, float, bool, str, array, pose, dict, list, msg."""

    kind: str
    dtype: str | None = None  # numpy dtype name for arrays ("float32", "uint8", ...)
    shape: tuple[int | str, ...] | None = None  # ints fixed, strings symbolic
    item: type | None = None  # element message type for kind == "msg" lists
    item_kind: str | None = None  # element scalar kind for plain lists ("int", "str", "float")
    finite: bool = False  # arrays: reject NaN/inf
    choices: tuple[str, ...] | None = None  # strings: allowed values
    unit: str = ""  # documentation only


def field(spec: Spec, default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    """A dataclass field carrying its wire :class:`Spec` (and a one-line doc for docs/wire.md)."""
    meta = {"spec": spec, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, np.ndarray)):
        return dataclasses.field(default_factory=lambda d=default: d.copy(), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


I = Spec("int")
F = Spec("float")
B = Spec("bool")
S = Spec("str")
POSE = Spec("pose", dtype="float64", shape=(4, 4), finite=True, unit="m")
VEC3 = Spec("array", dtype="float64", shape=(3,), finite=True, unit="m")
DIR3 = Spec("array", dtype="float64", shape=(3,), finite=True)
Q7 = Spec("array", dtype="float64", shape=(7,), finite=True, unit="rad")
DQ7 = Spec("array", dtype="float64", shape=(7,), finite=True, unit="rad/s")
ARM_STATUS = Spec("str", choices=tuple(s.value for s in ArmStatus))
REASON = Spec("str", choices=REASON_CODES)


def _arr(dtype: str, *shape: int | str, finite: bool = False, unit: str = "") -> Spec:
    return Spec("array", dtype=dtype, shape=tuple(shape), finite=finite, unit=unit)


class Message:
    """Mixin of every message: the schema name and version the codec writes and checks."""

    SCHEMA: str = ""
    VERSION: int = 1

    def check(self) -> str | None:
        """Cross-field validation; returns a description of the problem, or None when valid."""
        return None

    @classmethod
    def from_attributes(cls, obj: object, **overrides: object) -> Self:
        """The message whose fields are ``obj``'s attributes of the same names (core → wire).

        Args:
            obj: any object (a core dataclass) with attributes named as this message's fields.
            overrides: fields to set otherwise; a field neither names keeps its default.
        """
        kw = {f.name: getattr(obj, f.name) for f in dataclasses.fields(cls) if hasattr(obj, f.name)}
        return cls(**(kw | overrides))


# --- camera ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class Frame(Message):
    """One ToF frame after the edge's filters, on ``plantnbv/<cell>/camera/frame`` (30 Hz)."""

    SCHEMA = "plantnbv.Frame"
    VERSION = 1
    seq: int = field(I, doc="frame counter of this camera, from 0")
    stamp_ns: int = field(I, doc="acquisition time, ns since the Unix epoch")
    camera_id: str = field(S, doc="camera name")
    width: int = field(I, doc="image columns W")
    height: int = field(I, doc="image rows H")
    K: np.ndarray = field(_arr("float64", 3, 3, finite=True), doc="pinhole matrix [px]")
    distortion: np.ndarray = field(
        _arr("float64", 5, finite=True), doc="Brown–Conrady k1 k2 p1 p2 k3 (zeros: none)"
    )
    depth_m: np.ndarray = field(
        _arr("float32", "H", "W", unit="m"), doc="z-depth along the optical axis, NaN = invalid"
    )
    amplitude: np.ndarray = field(_arr("float32", "H", "W"), doc="modulation amplitude (arb.)")
    flags: np.ndarray = field(_arr("uint8", "H", "W"), doc="PixelFlag bitmask per pixel")
    T_world_camera: np.ndarray = field(POSE, doc="camera optical frame in the world at stamp_ns")
    arm_settled: bool = field(B, doc="the arm was at rest when the frame was taken")
    arm_state_seq: int = field(I, -1, doc="seq of the ArmState the pose came from (-1: none)")
    modulation_hz: float = field(F, 21e6, doc="modulation frequency [Hz]")
    filter_params: dict = field(Spec("dict"), {}, doc="the edge filter parameters in force")

    def check(self) -> str | None:
        if self.depth_m.shape != (self.height, self.width):
            return (
                f"depth_m has shape {list(self.depth_m.shape)}, expected [height, width] = "
                f"[{self.height}, {self.width}]"
            )
        return None


# --- planner ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class Leaf(Message):
    """One leaf segmented as a plane (world frame)."""

    SCHEMA = "plantnbv.Leaf"
    id: int = field(I, doc="label in Segmentation.labels (1..)")
    normal: np.ndarray = field(DIR3, doc="unit plane normal, oriented towards the camera")
    offset_m: float = field(F, doc="plane offset d in n·x + d = 0 [m]")
    centroid_m: np.ndarray = field(VEC3, doc="centroid of the leaf's points [m]")
    area_m2: float = field(F, doc="observed area [m²]")
    n_pixels: int = field(I, doc="pixels in the segment")
    rms_m: float = field(F, doc="RMS point-to-plane residual [m]")
    track_id: int = field(I, -1, doc="id of the fused leaf this segment was matched to (-1: none)")


@dataclass(frozen=True, eq=False, kw_only=True)
class Region(Message):
    """A jump-edge region of interest (≥ 20 points) that triggers the NBV."""

    SCHEMA = "plantnbv.Region"
    kind: str = field(Spec("str", choices=("occlusion", "ambiguity")), doc="occlusion|ambiguity")
    n_points: int = field(I, doc="jump-edge points in the cluster")
    median_point_m: np.ndarray = field(VEC3, doc="median jump-edge point (world) [m]")
    leaf_ids: list = field(
        Spec("list", item_kind="int"), doc="occlusion: [occluding, occluded]; ambiguity: [leaf]"
    )
    normal: np.ndarray = field(DIR3, doc="normal of the occluding / containing plane (world)")


@dataclass(frozen=True, eq=False, kw_only=True)
class Segmentation(Message):
    """Planner output for one frame, on ``plantnbv/<cell>/planner/segmentation``."""

    SCHEMA = "plantnbv.Segmentation"
    seq: int = field(I, doc="segmentation counter")
    stamp_ns: int = field(I, doc="time the result was computed [ns]")
    frame_seq: int = field(I, doc="seq of the Frame it was computed from")
    labels: np.ndarray = field(_arr("uint16", "H", "W"), doc="leaf id per pixel, 0 = none")
    leaves: list = field(Spec("list", item=Leaf), doc="segmented leaves")
    regions: list = field(Spec("list", item=Region), doc="jump-edge regions of interest")
    T_world_camera: np.ndarray = field(POSE, doc="pose of the frame")
    plan_time_s: float = field(F, 0.0, doc="segmentation + regions + NBV time [s]")
    reason: str = field(S, "", doc="why a goal was or was not produced")


@dataclass(frozen=True, eq=False, kw_only=True)
class NBVGoal(Message):
    """A next-best-view camera pose, on ``plantnbv/<cell>/planner/goal``."""

    SCHEMA = "plantnbv.NBVGoal"
    seq: int = field(I, doc="goal counter of this planner")
    stamp_ns: int = field(I, doc="time the goal was issued [ns]")
    frame_seq: int = field(I, doc="seq of the Frame it was computed from")
    planner_id: str = field(S, doc="identity of the sending planner")
    reason: str = field(S, doc="occlusion|ambiguity|... and a short explanation")
    target_leaf: int = field(
        I, doc="deprecated alias of target_track_id, kept for one version (-1: none)"
    )
    T_world_camera_goal: np.ndarray = field(POSE, doc="goal pose of the camera optical frame")
    axis: np.ndarray = field(DIR3, doc="unit rotation axis (world)")
    angle_rad: float = field(F, doc="signed rotation angle about axis [rad]")
    pivot_m: np.ndarray = field(
        VEC3, doc="median jump-edge point the rotation is about (world) [m]"
    )
    expected_gain: float = field(
        F, 0.0, doc="deprecated, kept for one version: equals region_points"
    )
    target_track_id: int = field(
        I, -1, doc="fused-leaf track id of the leaf to see better (-1: none)"
    )
    region_kind: str = field(
        Spec("str", choices=("", *(k.value for k in RegionKind), COVERAGE_GOAL)),
        "",
        doc="kind of the jump-edge region served: occlusion|ambiguity; coverage: a view about "
        "the plant's middle, no region ('' : none)",
    )
    region_points: int = field(I, 0, doc="jump-edge points in the served region")
    strategy: str = field(S, "", doc="NBV rule that chose the pose (ours, paper45, incr10, ...)")
    score: float = field(
        F,
        float("nan"),
        doc="predicted score of the chosen view (unitless, higher is better; NaN: not scored)",
    )
    score_terms: dict = field(
        Spec("dict"), {}, doc="named parts of the score (e.g. unknown_seen_m3, target_seen_m2)"
    )


# --- arm -------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class JointTrajectory(Message):
    """A planned joint-space trajectory, on ``plantnbv/<cell>/arm/trajectory``."""

    SCHEMA = "plantnbv.JointTrajectory"
    seq: int = field(I, doc="trajectory counter")
    stamp_ns: int = field(I, doc="time planned [ns]")
    goal_seq: int = field(I, doc="seq of the NBVGoal it executes")
    joint_names: list = field(Spec("list", item_kind="str"), list(WAM_JOINT_NAMES), doc="joints")
    positions_rad: np.ndarray = field(_arr("float64", "N", 7, finite=True, unit="rad"), doc="q")
    velocities_rad_s: np.ndarray = field(
        _arr("float64", "N", 7, finite=True, unit="rad/s"), doc="dq"
    )
    time_from_start_s: np.ndarray = field(_arr("float64", "N", finite=True, unit="s"), doc="t")


@dataclass(frozen=True, eq=False, kw_only=True)
class JointCommand(Message):
    """A streamed joint setpoint to the arm driver, on ``plantnbv/<cell>/arm/command`` (≥100 Hz).

    The stream is also the heartbeat: a driver stops the arm when setpoints stop for 0.3 s.
    """

    SCHEMA = "plantnbv.JointCommand"
    seq: int = field(I, doc="setpoint counter")
    stamp_ns: int = field(I, doc="time sent [ns]")
    goal_seq: int = field(I, doc="seq of the NBVGoal being executed (-1: hold)")
    q_rad: np.ndarray = field(Q7, doc="joint positions")
    dq_rad_s: np.ndarray = field(DQ7, doc="joint velocities")


@dataclass(frozen=True, eq=False, kw_only=True)
class JointState(Message):
    """Raw joint state from an arm driver, on ``plantnbv/<cell>/arm/joint_state`` (≥100 Hz)."""

    SCHEMA = "plantnbv.JointState"
    seq: int = field(I, doc="state counter")
    stamp_ns: int = field(I, doc="time measured [ns]")
    q_rad: np.ndarray = field(Q7, doc="joint positions")
    dq_rad_s: np.ndarray = field(DQ7, doc="joint velocities")
    status: str = field(ARM_STATUS, doc="arm status")
    message: str = field(S, "", doc="fault reason or note")


@dataclass(frozen=True, eq=False, kw_only=True)
class ArmState(Message):
    """Arm state with the camera pose, on ``plantnbv/<cell>/arm/state`` (≥100 Hz)."""

    SCHEMA = "plantnbv.ArmState"
    seq: int = field(I, doc="state counter")
    stamp_ns: int = field(I, doc="time measured [ns]")
    q_rad: np.ndarray = field(Q7, doc="joint positions")
    dq_rad_s: np.ndarray = field(DQ7, doc="joint velocities")
    T_world_camera: np.ndarray = field(POSE, doc="camera optical frame in the world")
    status: str = field(ARM_STATUS, doc="arm status")
    goal_seq: int = field(I, -1, doc="seq of the goal being executed or last reached (-1: none)")
    message: str = field(S, "", doc="refusal / fault reason")
    refused_goal_seq: int = field(I, -1, doc="seq of the goal last refused (-1: none)")
    refused_planner_id: str = field(S, "", doc="planner_id of the goal last refused")
    reason_code: str = field(REASON, "", doc="typed cause of the last refusal or fault")


@dataclass(frozen=True, eq=False, kw_only=True)
class ReachabilityQuery(Message):
    """Query payload on the queryable ``plantnbv/<cell>/arm/reachable``."""

    SCHEMA = "plantnbv.ReachabilityQuery"
    T_world_camera: np.ndarray = field(POSE, doc="candidate camera pose")
    pivot_m: np.ndarray = field(
        _arr("float64", 3, unit="m"),
        np.full(3, np.nan),
        doc="the goal's pivot (world): when finite, the whole move is planned and its path "
        "checked against the plant clearance, as for a goal; NaN: the pose only",
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class ReachabilityReply(Message):
    """Reply of ``plantnbv/<cell>/arm/reachable``."""

    SCHEMA = "plantnbv.ReachabilityReply"
    reachable: bool = field(B, doc="IK found a safe solution (and a safe path, given a pivot)")
    q_rad: np.ndarray = field(
        _arr("float64", 7, unit="rad"), doc="the solution (NaN when unreachable)"
    )
    joint_distance_rad: float = field(F, doc="max |Δq| from the current configuration [rad]")
    position_error_m: float = field(F, doc="IK residual, position [m]")
    rotation_error_rad: float = field(F, doc="IK residual, rotation [rad]")
    reason: str = field(S, "", doc="why unreachable")
    reason_code: str = field(REASON, "", doc="typed cause when unreachable")


# --- status ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class Status(Message):
    """A node's health, on ``plantnbv/<cell>/<node>/status`` (1 Hz and on change)."""

    SCHEMA = "plantnbv.Status"
    seq: int = field(I, doc="status counter")
    stamp_ns: int = field(I, doc="time [ns]")
    node: str = field(S, doc="node name (edge, planner, arm, record, ...)")
    state: str = field(
        Spec("str", choices=("starting", "ok", "degraded", "error", "stopping")), doc="health"
    )
    message: str = field(S, "", doc="last notable event")
    counters: dict = field(Spec("dict"), {}, doc="numbers: fps, dropped, bad_messages, ...")
    config: dict = field(Spec("dict"), {}, doc="the node's configuration in force")


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Frame,
    Leaf,
    Region,
    Segmentation,
    NBVGoal,
    JointTrajectory,
    JointCommand,
    JointState,
    ArmState,
    ReachabilityQuery,
    ReachabilityReply,
    Status,
)
BY_SCHEMA: dict[str, type[Message]] = {t.SCHEMA: t for t in MESSAGE_TYPES}


def field_specs(cls: type[Message]) -> list[tuple[str, Spec, str]]:
    """(name, spec, doc) of every wire field of a message class, in declaration order."""
    return [
        (f.name, f.metadata["spec"], f.metadata.get("doc", "")) for f in dataclasses.fields(cls)
    ]
