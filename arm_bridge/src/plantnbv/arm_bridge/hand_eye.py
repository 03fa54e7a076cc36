"""Hand-eye calibration: the camera mount ``T_flange_camera`` from flange and board poses.

For views i, the flange pose ``T_base_flange_i`` (WAM forward kinematics of the recorded joint
angles) and the board pose ``T_camera_board_i`` (``cv2.solvePnP`` on the ChArUco corners with
the calibrated intrinsics) satisfy ``T_base_flange_i · X · T_camera_board_i = T_base_board``
(constant: the board does not move), with ``X = T_flange_camera``. Between two views this is
the classical ``A X = X B`` (Shiu & Ahmad 1989). ``cv2.calibrateHandEye`` solves it with:

* ``tsai`` — Tsai & Lenz, IEEE T-RA 5(3), 1989 (rotation first, then translation);
* ``park`` — Park & Martin, IEEE T-RA 10(5), 1994 (rotation on the Lie algebra);
* ``horaud`` — Horaud & Dornaika, IJRR 14(3), 1995 (quaternions);
* ``andreff`` — Andreff, Horaud & Espiau, 3DIM 1999 (linear, on-line);
* ``daniilidis`` — Daniilidis, IJRR 18(3), 1999 (dual quaternions, rotation and translation
  together).

Residuals (per method) tell how well a solution explains the data:

* board consistency — the board pose in the base ``T_base_flange_i · X · T_camera_board_i``
  computed from every view: its spread about the mean (position [mm], rotation [deg]);
* ``A X = X B`` — over all view pairs, the rotation angle and translation of
  ``(A X)⁻¹ (X B)``;

and the methods' disagreement is the largest pairwise distance between their solutions.

Needs ``opencv-python-headless`` (``pip install 'plantnbv-arm-bridge[calib]'``); the session
command also needs ``plantnbv-edge`` (board detection), which the extra pulls in.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.arm_bridge.errors import ArmBridgeError
from plantnbv.common.cli_util import add_log_level_arg, add_session_subparser

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
CV2_MISSING = (
    "hand-eye calibration needs OpenCV and the edge's board detection: "
    "pip install 'plantnbv-arm-bridge[calib]'"
)


class HandEyeError(ArmBridgeError):
    """Too few or too similar views, an unknown method, or OpenCV failing."""


def _cv2():
    try:
        import cv2
    except ImportError as exc:
        raise HandEyeError(CV2_MISSING) from exc
    return cv2


def rotation_angle_rad(R: np.ndarray) -> float:
    """Angle of a rotation matrix [rad]."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation distance [m], rotation angle [rad]) between two poses."""
    return (
        float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])),
        rotation_angle_rad(T_a[:3, :3].T @ T_b[:3, :3]),
    )


def mean_rotation(Rs: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotations (SVD projection of their sum onto SO(3))."""
    U, _s, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


@dataclass(frozen=True)
class Residuals:
    """How well one mount explains the views (all RMS / max over views or view pairs)."""

    board_position_rms_m: float
    board_position_max_m: float
    board_rotation_rms_rad: float
    board_rotation_max_rad: float
    axxb_translation_rms_m: float
    axxb_rotation_rms_rad: float

    def to_dict(self) -> dict[str, float]:
        return {
            "board_position_rms_mm": self.board_position_rms_m * 1e3,
            "board_position_max_mm": self.board_position_max_m * 1e3,
            "board_rotation_rms_deg": math.degrees(self.board_rotation_rms_rad),
            "board_rotation_max_deg": math.degrees(self.board_rotation_max_rad),
            "axxb_translation_rms_mm": self.axxb_translation_rms_m * 1e3,
            "axxb_rotation_rms_deg": math.degrees(self.axxb_rotation_rms_rad),
        }


def residuals(
    T_flange_camera: np.ndarray, T_base_flange: np.ndarray, T_camera_board: np.ndarray
) -> Residuals:
    """:class:`Residuals` of a mount over views ``(V, 4, 4)`` of flange and board poses."""
    X = np.asarray(T_flange_camera, dtype=np.float64)
    Tb = T_base_flange @ X @ T_camera_board  # (V, 4, 4) board in the base, per view
    Rm = mean_rotation(Tb[:, :3, :3])
    tm = Tb[:, :3, 3].mean(axis=0)
    dp = np.linalg.norm(Tb[:, :3, 3] - tm, axis=1)
    dr = np.array([rotation_angle_rad(Rm.T @ R) for R in Tb[:, :3, :3]])
    et, er = [], []
    for i, j in itertools.combinations(range(len(T_base_flange)), 2):
        A = np.linalg.inv(T_base_flange[i]) @ T_base_flange[j]
        B = T_camera_board[i] @ np.linalg.inv(T_camera_board[j])
        E = np.linalg.inv(A @ X) @ (X @ B)
        et.append(np.linalg.norm(E[:3, 3]))
        er.append(rotation_angle_rad(E[:3, :3]))
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else 0.0  # noqa: E731
    return Residuals(
        board_position_rms_m=rms(dp),
        board_position_max_m=float(dp.max()),
        board_rotation_rms_rad=rms(dr),
        board_rotation_max_rad=float(dr.max()),
        axxb_translation_rms_m=rms(et),
        axxb_rotation_rms_rad=rms(er),
    )


@dataclass(frozen=True)
class HandEyeResult:
    """Output of :func:`calibrate_hand_eye`.

    Attributes:
        T_flange_camera: method → 4×4 mount.
        residuals: method → :class:`Residuals`.
        best: the method with the smallest board position spread.
        disagreement_m / disagreement_rad: largest pairwise distance between the methods.
        n_views: views used.
        T_base_board: the board pose in the base from the best method (mean over views).
    """

    T_flange_camera: dict[str, np.ndarray]
    residuals: dict[str, Residuals]
    best: str
    disagreement_m: float
    disagreement_rad: float
    n_views: int
    T_base_board: np.ndarray
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "best": self.best,
            "T_flange_camera": self.T_flange_camera[self.best].tolist(),
            "methods": {
                m: {"T_flange_camera": T.tolist(), "residuals": self.residuals[m].to_dict()}
                for m, T in self.T_flange_camera.items()
            },
            "disagreement_mm": self.disagreement_m * 1e3,
            "disagreement_deg": math.degrees(self.disagreement_rad),
            "views": self.n_views,
            "T_base_board": self.T_base_board.tolist(),
            "notes": list(self.notes),
        }


def calibrate_hand_eye(
    T_base_flange: np.ndarray,
    T_camera_board: np.ndarray,
    methods: tuple[str, ...] = METHODS,
    min_views: int = 4,
) -> HandEyeResult:
    """Solve ``T_flange_camera`` with each of ``methods`` and compare them.

    Args:
        T_base_flange: (V, 4, 4) flange poses in the arm base.
        T_camera_board: (V, 4, 4) board poses in the camera optical frame.
        methods: names from :data:`METHODS`.
        min_views: fewer views raise :class:`HandEyeError`.

    Raises:
        HandEyeError: too few views, an unknown method, the views' rotations too alike (the
            problem needs at least two distinct rotation axes), or OpenCV failing.
    """
    cv2 = _cv2()
    Tg = np.asarray(T_base_flange, dtype=np.float64)
    Tc = np.asarray(T_camera_board, dtype=np.float64)
    if Tg.ndim != 3 or Tg.shape[1:] != (4, 4) or Tc.shape != Tg.shape:
        raise HandEyeError(
            f"need (V, 4, 4) flange and board poses of the same V, got {Tg.shape}, {Tc.shape}"
        )
    if len(Tg) < min_views:
        raise HandEyeError(f"{len(Tg)} views; hand-eye calibration needs >= {min_views}")
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise HandEyeError(f"unknown hand-eye method(s) {bad}; expected some of {list(METHODS)}")
    spread = max(rotation_angle_rad(Tg[0, :3, :3].T @ T[:3, :3]) for T in Tg)
    if spread < math.radians(5.0):
        raise HandEyeError(
            f"the flange turns by at most {math.degrees(spread):.1f}° between views; vary the "
            "orientation (tilts of 20–40° about different axes)"
        )
    codes = {
        "tsai": cv2.CALIB_HAND_EYE_TSAI,
        "park": cv2.CALIB_HAND_EYE_PARK,
        "horaud": cv2.CALIB_HAND_EYE_HORAUD,
        "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
        "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }
    Rg = [T[:3, :3] for T in Tg]
    tg = [T[:3, 3].reshape(3, 1) for T in Tg]
    Rc = [T[:3, :3] for T in Tc]
    tc = [T[:3, 3].reshape(3, 1) for T in Tc]
    sols: dict[str, np.ndarray] = {}
    res: dict[str, Residuals] = {}
    notes: list[str] = []
    for m in methods:
        try:
            R, t = cv2.calibrateHandEye(Rg, tg, Rc, tc, method=codes[m])
        except cv2.error as exc:
            notes.append(f"{m}: OpenCV failed: {str(exc).strip().splitlines()[-1]}")
            continue
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = np.asarray(R, float), np.asarray(t, float).ravel()
        if not np.all(np.isfinite(X)):
            notes.append(f"{m}: non-finite solution, dropped")
            continue
        sols[m] = X
        res[m] = residuals(X, Tg, Tc)
    if not sols:
        raise HandEyeError("no hand-eye method gave a solution: " + "; ".join(notes))
    best = min(sols, key=lambda k: res[k].board_position_rms_m)
    dm = dr = 0.0
    for a, b in itertools.combinations(sols, 2):
        p, r = pose_distance(sols[a], sols[b])
        dm, dr = max(dm, p), max(dr, r)
    Tb = Tg @ sols[best] @ Tc
    T_base_board = np.eye(4)
    T_base_board[:3, :3] = mean_rotation(Tb[:, :3, :3])
    T_base_board[:3, 3] = Tb[:, :3, 3].mean(axis=0)
    return HandEyeResult(sols, res, best, dm, dr, len(Tg), T_base_board, notes)


def pointing_errors_px(
    T_base_flange: np.ndarray,
    points_base: np.ndarray,
    model_a: tuple[np.ndarray, np.ndarray, np.ndarray],
    model_b: tuple[np.ndarray, np.ndarray, np.ndarray],
    image_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """Where two (mount, K, distortion) chains image the same base-frame points, per view.

    The end-to-end check of a calibration: a principal point error and a mount rotation error
    that cancel leave the pixels where they belong, so this is what the system gets wrong.

    Args:
        T_base_flange: (V, 4, 4) flange poses.
        points_base: (N, 3) points in the arm base frame [m].
        model_a, model_b: ``(T_flange_camera, K, distortion)`` each.
        image_size: (width, height): points that model b images outside it (or behind the
            camera) are NaN, so that the lens models are not compared where they extrapolate.

    Returns:
        (V, N) image distance [px] between the two projections.
    """
    from plantnbv.common.geometry import project

    out = np.empty((len(T_base_flange), len(points_base)))
    P = np.asarray(points_base, dtype=np.float64)
    for i, Tg in enumerate(T_base_flange):
        uv, z = [], None
        for X, K, d in (model_a, model_b):
            T = Tg @ np.asarray(X, dtype=np.float64)
            pc = (P - T[:3, 3]) @ T[:3, :3]
            z = pc[:, 2]
            uv.append(project(np.where(z[:, None] > 1e-6, pc, [0.0, 0.0, 1.0]), K, d))
        e = np.linalg.norm(uv[0] - uv[1], axis=1)
        if image_size is not None:
            u, v = uv[1][:, 0], uv[1][:, 1]
            ok = (z > 1e-6) & (u >= -0.5) & (v >= -0.5)
            ok &= (u < image_size[0] - 0.5) & (v < image_size[1] - 0.5)
            e = np.where(ok, e, np.nan)
        out[i] = e
    return out


@dataclass(frozen=True)
class SessionViews:
    """The views of a calibration session ready for :func:`calibrate_hand_eye`."""

    T_base_flange: np.ndarray  # (V, 4, 4)
    T_camera_board: np.ndarray  # (V, 4, 4)
    pnp_rms_px: np.ndarray  # (V,) reprojection RMS of each board pose
    frame_seqs: list[int]
    skipped: list[str]


def session_views(
    session,
    wam,
    K: np.ndarray,
    distortion: np.ndarray,
    board,
    upsample: int = 2,
    max_pnp_rms_px: float = 1.0,
) -> SessionViews:
    """Pair each settled frame's board pose with its arm state's flange pose.

    Args:
        session: :class:`plantnbv.edge.calibration.SessionFrames`.
        wam: the :class:`~plantnbv.arm_bridge.model.WamModel` (its FK gives the flange poses).
        K, distortion: the calibrated intrinsics.
        board: the :class:`plantnbv.edge.calibration.BoardSpec`.
        upsample: detection upsampling factor.
        max_pnp_rms_px: views whose board pose reprojects worse than this are skipped.
    """
    from plantnbv.arm_bridge.kinematics import frame_pose
    from plantnbv.edge import calibration as cal

    Tg, Tc, rms, seqs, skipped = [], [], [], [], []
    det = None
    for f in session.frames:
        st = session.arm_states.get(f.arm_state_seq)
        if st is None:
            skipped.append(f"frame {f.seq}: no arm state seq {f.arm_state_seq} in the session")
            continue
        if det is None:
            det = cal.charuco_detector(board)
        d = cal.detect_board(f.amplitude, board, upsample, detector=det)
        if d is None:
            skipped.append(f"frame {f.seq}: board not found")
            continue
        T_cb, e = cal.board_pose(d, K, distortion)
        if e > max_pnp_rms_px:
            skipped.append(f"frame {f.seq}: board pose reprojects at {e:.2f} px")
            continue
        Tg.append(frame_pose(wam, st.q_rad, "flange"))
        Tc.append(T_cb)
        rms.append(e)
        seqs.append(int(f.seq))
    return SessionViews(
        np.asarray(Tg).reshape(-1, 4, 4), np.asarray(Tc).reshape(-1, 4, 4), np.asarray(rms),
        seqs, skipped,
    )  # fmt: skip


def add_hand_eye_parser(sub) -> None:
    """The ``calibrate-hand-eye`` subcommand of ``plantnbv-arm``."""
    p = add_session_subparser(
        sub,
        "calibrate-hand-eye",
        "camera mount T_flange_camera from a ChArUco session (MCAP); needs [calib]",
        "Board poses (cv2.solvePnP on the ChArUco corners of each settled frame, "
        "with the calibrated intrinsics) and flange poses (WAM FK of the joint angles of the "
        "frame's arm state) into cv2.calibrateHandEye with each method; prints T_flange_camera "
        "per method, the residuals and the methods' disagreement. See docs/calibration.md.",
    )
    p.add_argument(
        "--camera",
        metavar="CAMERA.toml",
        help="calibrated camera file (plantnbv-edge calibrate-intrinsics); default: calibrate "
        "the intrinsics from this session first",
    )
    p.add_argument("--config", help="arm bridge config file (model section: limits, base)")
    p.add_argument("--board", metavar="FILE", help="board TOML/JSON (default: the session's)")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help=f"comma-separated methods (default: {','.join(METHODS)})",
    )
    p.add_argument("--upsample", type=int, default=2, help="detection upsampling factor (2)")
    p.add_argument(
        "-o", "--output", metavar="ARM.toml", help="write [model] T_flange_camera (best method)"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_log_level_arg(p, default="warning")


def cmd_calibrate_hand_eye(ns) -> int:
    """``plantnbv-arm calibrate-hand-eye``: see :func:`add_hand_eye_parser`."""
    import json
    from pathlib import Path

    try:
        from plantnbv.edge import calibration as cal
    except ImportError as exc:
        raise HandEyeError(CV2_MISSING) from exc
    from plantnbv.arm_bridge.config import load_bridge_config
    from plantnbv.arm_bridge.model import WamModel

    session = cal.read_session(ns.session)
    board = cal.load_board(ns.board, session)
    intr_note = ""
    if ns.camera:
        K, dist = cal.read_camera_intrinsics(ns.camera)
        intr_note = f"intrinsics from {ns.camera}"
    else:
        f0 = session.frames[0]
        dets = cal.detect_frames(session.frames, board, ns.upsample)
        r = cal.calibrate_intrinsics(dets, (f0.width, f0.height))
        K, dist = r.K, r.distortion
        intr_note = f"intrinsics calibrated from the session (RMS {r.rms_px:.3f} px)"
    wam = WamModel(load_bridge_config(ns.config).model)
    views = session_views(session, wam, K, dist, board, ns.upsample)
    methods = tuple(m.strip() for m in ns.methods.split(",") if m.strip())
    res = calibrate_hand_eye(views.T_base_flange, views.T_camera_board, methods)
    report = res.to_dict()
    report.update(
        intrinsics=intr_note,
        views_total=len(session.frames),
        skipped=views.skipped,
        pnp_rms_px_max=float(views.pnp_rms_px.max()),
    )
    truth = cal.sim_truth(session)
    if truth is not None and "T_flange_camera" in truth:
        report["truth_errors"] = {}
        for m, X in res.T_flange_camera.items():
            dp, dr = pose_distance(X, truth["T_flange_camera"])
            report["truth_errors"][m] = {"position_mm": dp * 1e3, "rotation_deg": math.degrees(dr)}
        if "T_world_board" in truth:
            corners = board.corner_points_board()
            Tb = wam.T_base_world @ truth["T_world_board"]
            pts = corners @ Tb[:3, :3].T + Tb[:3, 3]
            true_chain = (truth["T_flange_camera"], truth["K"], truth["distortion"])
            f0 = session.frames[0]
            size = (f0.width, f0.height)
            cal_chain = (res.T_flange_camera[res.best], K, dist)
            e = pointing_errors_px(views.T_base_flange, pts, cal_chain, true_chain, size)
            nominal = (wam.T_flange_camera, f0.K, f0.distortion)
            e0 = pointing_errors_px(views.T_base_flange, pts, nominal, true_chain, size)
            report["pointing_px"] = {
                "calibrated_rms": float(np.sqrt(np.nanmean(e**2))),
                "calibrated_max": float(np.nanmax(e)),
                "uncalibrated_rms": float(np.sqrt(np.nanmean(e0**2))),
                "uncalibrated_max": float(np.nanmax(e0)),
                "points": int(np.isfinite(e).sum()),
            }
    if ns.output:
        X = res.T_flange_camera[res.best]
        rows = ",\n".join("  [" + ", ".join(repr(float(v)) for v in row) + "]" for row in X)
        Path(ns.output).parent.mkdir(parents=True, exist_ok=True)
        Path(ns.output).write_text(
            f"# plantnbv-arm calibrate-hand-eye {ns.session}: method {res.best}, board spread "
            f"{res.residuals[res.best].board_position_rms_m * 1e3:.3f} mm RMS\n"
            f"[model]\nT_flange_camera = [\n{rows},\n]\n"
        )
        report["output"] = str(ns.output)
    if ns.json:
        print(json.dumps(report))
        return 0
    print(f"{res.n_views}/{len(session.frames)} views; {intr_note}")
    for s in views.skipped:
        print(f"  skipped {s}")
    for m, X in res.T_flange_camera.items():
        r = res.residuals[m].to_dict()
        line = (
            f"{m:>10}: t = [{X[0, 3] * 1e3:+8.3f} {X[1, 3] * 1e3:+8.3f} {X[2, 3] * 1e3:+8.3f}] mm"
            f"  board spread {r['board_position_rms_mm']:.3f} mm / "
            f"{r['board_rotation_rms_deg']:.3f}°  AX=XB {r['axxb_translation_rms_mm']:.3f} mm / "
            f"{r['axxb_rotation_rms_deg']:.3f}°"
        )
        if "truth_errors" in report:
            e = report["truth_errors"][m]
            line += f"  vs truth {e['position_mm']:.3f} mm / {e['rotation_deg']:.3f}°"
        print(line)
    print(
        f"methods disagree by up to {res.disagreement_m * 1e3:.3f} mm / "
        f"{math.degrees(res.disagreement_rad):.3f}°; best: {res.best}"
    )
    if "pointing_px" in report:
        pp = report["pointing_px"]
        print(
            f"vs simulator truth, board corners imaged through FK · mount · camera: "
            f"{pp['calibrated_rms']:.3f} px RMS ({pp['calibrated_max']:.3f} max) calibrated, "
            f"{pp['uncalibrated_rms']:.2f} px RMS ({pp['uncalibrated_max']:.2f} max) with the "
            "configured mount and the frames' intrinsics"
        )
    print("T_flange_camera =")
    print(np.array2string(res.T_flange_camera[res.best], precision=6, suppress_small=True))
    for n in res.notes:
        print(f"note: {n}")
    if ns.output:
        print(f"wrote {ns.output}")
    return 0


__all__ = [
    "add_hand_eye_parser",
    "cmd_calibrate_hand_eye",
    "SessionViews",
    "session_views",
    "METHODS",
    "HandEyeError",
    "HandEyeResult",
    "Residuals",
    "calibrate_hand_eye",
    "mean_rotation",
    "pose_distance",
    "residuals",
    "rotation_angle_rad",
]
