"""A simulated calibration session: the WAM shows the camera a ChArUco board from many views.

The ground truth is the simulator's: the camera model (K, Brown–Conrady distortion, 200×200)
renders the amplitude images, and the *true* camera mount ``T_flange_camera`` (the nominal
mount perturbed by a few mm and degrees, as a real bracket is) places the camera. The session
records what a real one holds: per view, the arm's state (joint angles, and the camera pose the
arm bridge computes with its *nominal* mount) and one settled Frame with the amplitude; the
board geometry and the truth go into the file's metadata (``plantnbv.calibration``,
``plantnbv.sim_truth``). ``plantnbv-edge calibrate-intrinsics`` and
``plantnbv-arm calibrate-hand-eye`` read it (docs/calibration.md).

Views: distance, tilt, azimuth, roll and the aim point on the board are drawn at random within
ranges that keep most of the board in the image and the camera inside the arm bridge's default
workspace box; each view's camera pose is solved by the arm's IK (the camera frame of a WAM model
with the true mount) from the previous configuration, and views the arm cannot reach are drawn
again.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plantnbv.arm_bridge.errors import IKError
from plantnbv.arm_bridge.ik import IKConfig, solve_ik_world
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, ArmModelConfig, WamModel
from plantnbv.arm_bridge.safety import SafetyConfig
from plantnbv.common import codec
from plantnbv.common.geometry import look_at, project, rotation_about_axis
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, Frame, Status
from plantnbv.common.record.reader import RAW_ENCODING
from plantnbv.common.record.schemas import message_jsonschema
from plantnbv.common.record.writer import ChannelDef, SessionWriter
from plantnbv.edge.calibration import BOARD_METADATA
from plantnbv.edge.filters import FilterParams, compute_flags
from plantnbv.edge.sim import CameraModel, Renderer
from plantnbv.edge.sim.board import BoardScene, make_board_scene
from plantnbv.system.errors import LoopError

#: Nominal mount of the arm model (its default: optical axis along flange z, 3 cm out).
NOMINAL_T_FLANGE_CAMERA = np.array(ArmModelConfig().T_flange_camera)
_BASE_STAMP_NS = 1_750_000_000_000_000_000


def perturbed_mount(
    T_nominal: np.ndarray, rpy_deg=(1.5, -2.0, 3.0), dxyz_m=(0.004, -0.003, 0.006)
) -> np.ndarray:
    """The nominal mount turned by ``rpy_deg`` (about the camera's x, y, z) and shifted."""
    R = rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.radians(rpy_deg[2]))
    R = R @ rotation_about_axis(np.array([0.0, 1.0, 0.0]), math.radians(rpy_deg[1]))
    R = R @ rotation_about_axis(np.array([1.0, 0.0, 0.0]), math.radians(rpy_deg[0]))
    T = np.array(T_nominal, dtype=np.float64)
    T[:3, :3] = T[:3, :3] @ R
    T[:3, 3] += np.asarray(dxyz_m, float)
    return T


@dataclass(frozen=True)
class SessionSpec:
    """What to record.

    Attributes:
        n_views: arm poses (15–30 for a calibration; fewer for quick tests).
        seed: seed of the view draws, the IK restarts and the image noise.
        distance_m: range of camera–board distances [m].
        max_tilt_deg: largest angle between the optical axis and the board normal [deg].
        max_roll_deg: largest turn about the optical axis [deg].
        aim_offset_m: the aim point lies up to this far from the board centre [m].
        min_corners_visible: share of the board's corners that must project into the image.
        joint_noise_rad: std of the noise on the recorded joint angles (encoder error) [rad].
        noise: shot noise and phase jitter in the images.
        T_flange_camera_true: the mount the simulator uses (default: nominal, perturbed).
        camera_overrides: CameraModel fields of the simulated camera unit that differ from the
            CamCube 3.0 data sheet (default none: the data sheet is the truth). The Frames
            always carry the data sheet's K and distortion, as an uncalibrated edge would.
        scene_params: parameters of the ``board`` scene.
    """

    n_views: int = 20
    seed: int = 0
    distance_m: tuple[float, float] = (0.2, 0.36)
    max_tilt_deg: float = 50.0
    max_roll_deg: float = 45.0
    aim_offset_m: float = 0.04
    min_corners_visible: float = 0.6
    joint_noise_rad: float = 1e-4
    noise: bool = True
    T_flange_camera_true: np.ndarray = field(
        default_factory=lambda: perturbed_mount(NOMINAL_T_FLANGE_CAMERA)
    )
    camera_overrides: dict = field(default_factory=dict)
    scene_params: dict = field(default_factory=dict)


def _view(rng: np.random.Generator, center: np.ndarray, spec: SessionSpec) -> np.ndarray:
    d = rng.uniform(*spec.distance_m)
    tilt = math.radians(rng.uniform(0.0, spec.max_tilt_deg))
    az = rng.uniform(-math.pi, math.pi)
    aim = center + np.array([*rng.uniform(-spec.aim_offset_m, spec.aim_offset_m, 2), 0.0])
    eye = aim + d * np.array(
        [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
    )
    T = look_at(eye, aim, up_world=(1.0, 0.0, 0.0))  # image "up" towards +x: away from the arm
    roll = math.radians(rng.uniform(-spec.max_roll_deg, spec.max_roll_deg))
    T[:3, :3] = T[:3, :3] @ rotation_about_axis(np.array([0.0, 0.0, 1.0]), roll)
    return T


def plan_views(
    scene: BoardScene, camera: CameraModel, wam_true: WamModel, spec: SessionSpec
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(q, T_world_camera)`` of ``spec.n_views`` reachable views that see the board.

    Raises:
        LoopError: not enough reachable views after many draws.
    """
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 71]))
    ik_rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 72]))  # restarts only
    center = np.asarray(scene.plants[0].roi_world)
    corners = scene.board_corners_world()
    # bounded by the restart count, not the clock (5 s is never reached): reproducible views
    ik = IKConfig(time_budget_s=5.0, max_restarts=30)
    safety = SafetyConfig()
    lo, hi = np.asarray(safety.workspace_min_m), np.asarray(safety.workspace_max_m)
    q = np.array(DEFAULT_START_Q_RAD)
    views: list[tuple[np.ndarray, np.ndarray]] = []
    tries = 0
    while len(views) < spec.n_views:
        tries += 1
        if tries > 40 * spec.n_views:
            raise LoopError(f"only {len(views)} reachable board views after {tries - 1} draws")
        T = _view(rng, center, spec)
        pc = (corners - T[:3, 3]) @ T[:3, :3]
        uv = project(pc, camera.K, camera.distortion_coeffs)
        inside = (
            (pc[:, 2] > 0.15)
            & (uv[:, 0] > 3)
            & (uv[:, 0] < camera.width - 4)
            & (uv[:, 1] > 3)
            & (uv[:, 1] < camera.height - 4)
        )
        if inside.mean() < spec.min_corners_visible:
            continue
        if not (np.all(T[:3, 3] > lo) and np.all(T[:3, 3] < hi)):
            continue  # the arm bridge would refuse a goal outside its workspace box
        try:
            r = solve_ik_world(wam_true, T, q, ik, "camera", ik_rng)
        except IKError:
            continue
        if r.q[1] < 0.0:  # keep the elbow-up family: the arm reaches over, not under, the table
            continue
        q = r.q
        views.append((q.copy(), camera_pose_world(wam_true, q)))
    return views


def _channel(key: str, cls) -> ChannelDef:
    meta = {
        "key": key,
        "encoding": RAW_ENCODING,
        "schema_name": cls.SCHEMA,
        "schema_version": str(cls.VERSION),
        "zenoh_encoding": "application/msgpack",
    }
    return ChannelDef(
        key, RAW_ENCODING, cls.SCHEMA, "jsonschema", message_jsonschema(cls.SCHEMA), meta
    )


def record_session(out: str | Path, spec: SessionSpec | None = None, cell: str = "default") -> dict:
    """Render and write a calibration session to ``out`` (MCAP, the recorder's raw channels).

    Returns:
        A summary: views, file size, the truth (K, distortion, T_flange_camera).
    """
    spec = spec or SessionSpec()
    scene = make_board_scene(0, **spec.scene_params)
    camera = CameraModel.camcube3(**spec.camera_overrides)
    sheet = CameraModel.camcube3()  # what the edge believes before calibration
    wam_true = WamModel(ArmModelConfig(T_flange_camera=spec.T_flange_camera_true))
    wam_nominal = WamModel(ArmModelConfig())
    views = plan_views(scene, camera, wam_true, spec)
    renderer = Renderer(scene, camera)
    noise_rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 73]))
    keys = Keys(cell)
    w = SessionWriter(out, library="plantnbv calib_session")
    h_frame = w.add_channel(_channel(keys.frame, Frame))
    h_arm = w.add_channel(_channel(keys.arm_state, ArmState))
    h_status = w.add_channel(_channel(keys.status("arm"), Status))
    truth = {
        "K": camera.K.tolist(),
        "distortion": camera.distortion_coeffs.tolist(),
        "T_flange_camera": np.asarray(spec.T_flange_camera_true).tolist(),
        "T_world_board": scene.T_world_board.tolist(),
    }
    w.add_metadata(BOARD_METADATA, {"board": json.dumps(scene.board.to_dict())})
    w.add_metadata("plantnbv.sim_truth", {k: json.dumps(v) for k, v in truth.items()})
    w.add_metadata(
        "plantnbv.scene",
        {"scene": "board", "seed": "0", "source": "plantnbv.system.calib_session"},
    )
    cfg = {"T_flange_camera": NOMINAL_T_FLANGE_CAMERA.tolist(), "T_world_base": np.eye(4).tolist()}
    t0 = _BASE_STAMP_NS
    st = Status(
        seq=0, stamp_ns=t0, node="arm", state="ok", message="calibration session", config=cfg
    )
    w.write(h_status, t0, t0, codec.encode(st))
    params = FilterParams()
    for i, (q, T_true) in enumerate(views):
        stamp = t0 + (i + 1) * 2_000_000_000
        q_meas = q + noise_rng.normal(0.0, spec.joint_noise_rad, 7) if spec.joint_noise_rad else q
        arm = ArmState(
            seq=i, stamp_ns=stamp, q_rad=q_meas, dq_rad_s=np.zeros(7),
            T_world_camera=camera_pose_world(wam_nominal, q_meas), status="reached", goal_seq=i,
        )  # fmt: skip
        w.write(h_arm, stamp, stamp, codec.encode(arm))
        res = renderer.render(
            T_true,
            seed=int(noise_rng.integers(2**31)),
            noise=spec.noise,
            stamp_ns=stamp + 50_000_000,
        )
        flags = compute_flags(
            res.depth_m, res.amplitude, sheet.K, sheet.distortion_coeffs, arm.T_world_camera,
            params, saturated=res.saturated,
        )  # fmt: skip
        fr = Frame(
            seq=i, stamp_ns=res.stamp_ns, camera_id="sim-camcube3", width=camera.width,
            height=camera.height, K=sheet.K, distortion=sheet.distortion_coeffs,
            depth_m=res.depth_m, amplitude=res.amplitude, flags=flags,
            T_world_camera=arm.T_world_camera, arm_settled=True, arm_state_seq=i,
            modulation_hz=camera.modulation_hz, filter_params=params.to_dict(),
        )  # fmt: skip
        w.write(h_frame, res.stamp_ns, res.stamp_ns, codec.encode(fr))
    w.close()
    return {
        "output": str(out),
        "views": len(views),
        "bytes": Path(out).stat().st_size,
        "truth": truth,
    }
