"""Camera intrinsics calibration from a ChArUco board seen in the ToF amplitude images.

Pure core (arrays in, arrays out) around OpenCV's ``cv2.aruco`` (``CharucoBoard``,
``CharucoDetector``, OpenCV ≥ 4.7 API) and ``cv2.calibrateCamera`` (Zhang, "A flexible new
technique for camera calibration", IEEE TPAMI 22(11), 2000; Brown–Conrady distortion
``k1 k2 p1 p2 k3``), plus the session reader and the camera-file writer used by
``plantnbv-edge calibrate-intrinsics`` (procedure and tolerances: docs/calibration.md).

The amplitude image of a 200×200 ToF camera is small: the detector runs on a copy upsampled by
``upsample`` (bicubic) and the corners are mapped back to the original pixel grid with
``u = (u_up + 0.5) / s − 0.5`` (pixel centres at integer coordinates, OpenCV's convention), so
no bias enters the principal point.

Needs ``opencv-python-headless`` (the ``calib`` extra: ``pip install plantnbv-edge[calib]``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.cli_util import add_log_level_arg, add_session_subparser
from plantnbv.common.errors import ConfigError
from plantnbv.edge.errors import InputError, MissingDependencyError

CV2_MISSING = (
    "calibration needs OpenCV: pip install 'plantnbv-edge[calib]' (opencv-python-headless)"
)

#: Metadata record of a calibration session that holds the board (JSON of :class:`BoardSpec`).
BOARD_METADATA = "plantnbv.calibration"


def import_cv2():
    """``cv2``, or :class:`MissingDependencyError` naming the extra to install."""
    try:
        import cv2
    except ImportError as exc:
        raise MissingDependencyError(CV2_MISSING) from exc
    return cv2


class CalibrationError(InputError):
    """Too few usable views, a board that is never found, a degenerate solution."""


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: a chessboard with an ArUco marker in every white square.

    The defaults suit a 200×200 ToF camera (f ≈ 273 px) at 0.2–0.4 m: 5×5 squares of 32 mm
    (a 16 cm board, 16 inner corners), 4×4-bit markers of 24 mm, i.e. 4 mm modules, 2.7–5.5 px
    in the image before upsampling.

    Board frame (OpenCV's): origin at the outer corner of square (0, 0), x along the columns,
    y along the rows, z into the board (the board's front faces −z).

    Attributes:
        squares_x: squares along x (columns).
        squares_y: squares along y (rows).
        square_m: side of a square [m].
        marker_m: side of a marker, its black border included [m].
        dictionary: an OpenCV predefined dictionary name (``DICT_4X4_50``, ``DICT_5X5_100``, …).
        legacy_pattern: the pre-4.6 layout for even row counts (boards printed by older tools).
    """

    squares_x: int = 5
    squares_y: int = 5
    square_m: float = 0.032
    marker_m: float = 0.024
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 2 <= v <= 50):
                raise ConfigError(f"board {name}={v!r}: expected an int in 2..50")
        if not (math.isfinite(self.square_m) and 0.0 < self.square_m < 1.0):
            raise ConfigError(f"board square_m={self.square_m!r}: expected 0 < value < 1 m")
        if not (math.isfinite(self.marker_m) and 0.0 < self.marker_m < self.square_m):
            raise ConfigError(
                f"board marker_m={self.marker_m!r}: expected 0 < marker_m < square_m "
                f"({self.square_m} m)"
            )
        if not (isinstance(self.dictionary, str) and self.dictionary.startswith("DICT_")):
            raise ConfigError(f"board dictionary={self.dictionary!r}: expected e.g. DICT_4X4_50")

    @property
    def size_m(self) -> tuple[float, float]:
        """Board width (x) and height (y) [m]."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners (the ChArUco corners)."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    def to_dict(self) -> dict[str, Any]:
        """Field names → values (JSON friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BoardSpec:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"board: unknown keys {unknown}; known: {sorted(names)}")
        return cls(**data)

    def make_board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        cv2 = import_cv2()
        code = getattr(cv2.aruco, self.dictionary, None)
        if not isinstance(code, int):
            raise ConfigError(f"board dictionary {self.dictionary!r} is not an OpenCV dictionary")
        d = cv2.aruco.getPredefinedDictionary(code)
        b = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, d
        )
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def corner_points_board(self) -> np.ndarray:
        """(n_corners, 3) ChArUco corner positions in the board frame [m], by corner id."""
        return np.asarray(self.make_board().getChessboardCorners(), dtype=np.float64)

    def albedo_grid(self, px_per_square: int = 48) -> np.ndarray:
        """The printed pattern as a (squares_y·n, squares_x·n) uint8 image, 0 black, 255 white.

        Row r, column c covers board-frame ``x ∈ [c, c+1)·square/n``, ``y ∈ [r, r+1)·square/n``.
        OpenCV draws it (``CharucoBoard.generateImage``), so the layout is the detector's own.
        """
        n = int(px_per_square)
        if n < 8:
            raise ConfigError(f"px_per_square={n}: expected >= 8")
        w, h = self.squares_x * n, self.squares_y * n
        img = self.make_board().generateImage((w, h), marginSize=0, borderBits=1)
        return np.asarray(img, dtype=np.uint8)


@dataclass(frozen=True)
class Detection:
    """The ChArUco corners found in one image.

    Attributes:
        ids: (N,) corner ids.
        image_points: (N, 2) corner positions [px] in the original image (pixel centres at
            integer coordinates).
        board_points: (N, 3) the same corners in the board frame [m].
        n_markers: ArUco markers decoded.
    """

    ids: np.ndarray
    image_points: np.ndarray
    board_points: np.ndarray
    n_markers: int

    @property
    def n_corners(self) -> int:
        return len(self.ids)


def amplitude_to_u8(amplitude: np.ndarray, percentile: float = 99.0) -> np.ndarray:
    """Scale an amplitude image to uint8 (its ``percentile`` maps to 255; NaN/≤0 to 0)."""
    a = np.asarray(amplitude, dtype=np.float64)
    a = np.where(np.isfinite(a) & (a > 0), a, 0.0)
    top = float(np.percentile(a, percentile)) if a.size else 0.0
    if top <= 0:
        return np.zeros(a.shape, dtype=np.uint8)
    return np.clip(a * (255.0 / top), 0, 255).astype(np.uint8)


def charuco_detector(spec: BoardSpec):
    """A ``cv2.aruco.CharucoDetector`` for ``spec``, set up for small images (sub-pixel marker
    corners, small markers allowed, a corner interpolated from one adjacent marker)."""
    cv2 = import_cv2()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.minMarkerPerimeterRate = 0.01  # small markers in a small image
    cp = cv2.aruco.CharucoParameters()
    cp.minMarkers = 1  # interpolate a corner from one adjacent marker
    return cv2.aruco.CharucoDetector(spec.make_board(), cp, params)


def detect_board(
    amplitude: np.ndarray,
    spec: BoardSpec,
    upsample: int = 2,
    min_corners: int = 6,
    detector=None,
) -> Detection | None:
    """Find the ChArUco corners of ``spec`` in an amplitude image.

    Args:
        amplitude: (H, W) amplitude (any scale; NaN allowed).
        spec: the board.
        upsample: integer factor of the bicubic upsampling before detection (1: none).
        min_corners: fewer corners than this count as not found.
        detector: a reusable ``cv2.aruco.CharucoDetector`` for ``spec`` (built when None).

    Returns:
        The detection, or None when fewer than ``min_corners`` corners are found.
    """
    cv2 = import_cv2()
    if int(upsample) < 1:
        raise InputError(f"upsample={upsample!r}: expected an int >= 1")
    s = int(upsample)
    img = amplitude_to_u8(amplitude)
    if s > 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
    det = detector if detector is not None else charuco_detector(spec)
    corners, ids, _mc, mids = det.detectBoard(img)
    if ids is None or corners is None or len(ids) < min_corners:
        return None
    ids = np.asarray(ids, dtype=np.int64).ravel()
    uv = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    uv = (uv + 0.5) / s - 0.5
    obj = spec.corner_points_board()[ids]
    return Detection(ids, uv, obj, 0 if mids is None else len(mids))


@dataclass(frozen=True)
class IntrinsicsResult:
    """Output of :func:`calibrate_intrinsics`.

    Attributes:
        K: 3×3 camera matrix [px].
        distortion: (5,) ``k1 k2 p1 p2 k3``.
        rms_px: overall RMS reprojection error [px] (OpenCV's return value).
        per_view_rms_px: (V,) RMS per view [px].
        T_camera_board: (V, 4, 4) board pose in each view (camera optical frame).
        view_indices: (V,) index of each used view in the input list.
        image_size: (width, height).
        n_corners: corners used in total.
        std_intrinsics: (fx, fy, cx, cy) standard deviations OpenCV estimates [px].
    """

    K: np.ndarray
    distortion: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    T_camera_board: np.ndarray
    view_indices: np.ndarray
    image_size: tuple[int, int]
    n_corners: int
    std_intrinsics: tuple[float, float, float, float]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-view poses)."""
        return {
            "K": self.K.tolist(),
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "distortion": self.distortion.tolist(),
            "rms_px": self.rms_px,
            "per_view_rms_px": self.per_view_rms_px.tolist(),
            "views_used": len(self.view_indices),
            "corners_used": self.n_corners,
            "image_size": list(self.image_size),
            "std_fx_fy_cx_cy_px": list(self.std_intrinsics),
        }


def rt_to_pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """4×4 pose from an OpenCV rotation vector and translation."""
    cv2 = import_cv2()
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def calibrate_intrinsics(
    detections: list[Detection | None],
    image_size: tuple[int, int],
    K_guess: np.ndarray | None = None,
    fix_k3: bool = True,
    min_views: int = 5,
) -> IntrinsicsResult:
    """``cv2.calibrateCamera`` on the ChArUco corners of several views.

    Args:
        detections: one per view; None entries (board not found) are skipped.
        image_size: (width, height) [px].
        K_guess: a start for K (e.g. the data sheet's); None lets OpenCV initialise from the
            board homographies.
        fix_k3: keep k3 = 0 (the 6th-order term is poorly determined by a small board; fitting
            it trades k2 against k3 without a better image model).
        min_views: fewer usable views raise :class:`CalibrationError`.

    Raises:
        CalibrationError: too few views, or OpenCV fails.
    """
    cv2 = import_cv2()
    used = [i for i, d in enumerate(detections) if d is not None and d.n_corners >= 6]
    if len(used) < min_views:
        raise CalibrationError(
            f"only {len(used)} views with the board found (>= 6 corners); need {min_views}"
        )
    obj = [detections[i].board_points.astype(np.float32).reshape(-1, 1, 3) for i in used]
    img = [detections[i].image_points.astype(np.float32).reshape(-1, 1, 2) for i in used]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    K0 = None
    if K_guess is not None:
        K0 = np.asarray(K_guess, dtype=np.float64).copy()
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        out = cv2.calibrateCameraExtended(
            obj, img, tuple(int(v) for v in image_size), K0, None, flags=flags, criteria=crit
        )
    except cv2.error as exc:
        raise CalibrationError(f"cv2.calibrateCamera failed: {exc}") from None
    rms, K, dist, rvecs, tvecs, std_int, _std_ext, per_view = out
    poses = np.stack([rt_to_pose(r, t) for r, t in zip(rvecs, tvecs, strict=True)])
    std = np.asarray(std_int, dtype=np.float64).ravel()
    return IntrinsicsResult(
        K=np.asarray(K, dtype=np.float64),
        distortion=np.asarray(dist, dtype=np.float64).ravel()[:5],
        rms_px=float(rms),
        per_view_rms_px=np.asarray(per_view, dtype=np.float64).ravel(),
        T_camera_board=poses,
        view_indices=np.asarray(used),
        image_size=(int(image_size[0]), int(image_size[1])),
        n_corners=int(sum(len(o) for o in obj)),
        std_intrinsics=tuple(float(v) for v in std[:4]),
    )


def board_pose(
    detection: Detection, K: np.ndarray, distortion: np.ndarray
) -> tuple[np.ndarray, float]:
    """``T_camera_board`` of one detection (``cv2.solvePnP``: IPPE, then Levenberg–Marquardt).

    IPPE (Collins & Bartoli, "Infinitesimal plane-based pose estimation", IJCV 2014) is OpenCV's
    solver for planar targets; the LM refinement minimises the reprojection error.

    Returns:
        (4×4 pose, RMS reprojection error [px]).
    """
    cv2 = import_cv2()
    obj = detection.board_points.astype(np.float64)
    img = detection.image_points.astype(np.float64)
    K = np.asarray(K, dtype=np.float64)
    d = np.asarray(distortion, dtype=np.float64).ravel()
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("cv2.solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, d)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return rt_to_pose(rvec, tvec), rms


def distortion_displacement_px(
    K_a: np.ndarray,
    dist_a: np.ndarray,
    K_b: np.ndarray,
    dist_b: np.ndarray,
    size: tuple[int, int],
    align_rotation: bool = False,
) -> np.ndarray:
    """Image distance [px] between where two camera models put the same rays, per pixel.

    For every pixel centre the ray of model b is projected with model a; the result is the
    (H, W) displacement, a comparison of two calibrations that does not depend on how the
    distortion coefficients trade off against each other.

    Args:
        align_rotation: first turn model b's rays by the rotation that best aligns them with
            model a's (Kabsch, least squares over all pixels). What remains is the difference
            no camera rotation can absorb; a principal point offset, which is to first order a
            small rotation of the camera (taken up by the mount in the hand-eye step), drops out.
    """
    from plantnbv.common.geometry import project, undistort_points

    w, h = int(size[0]), int(size[1])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uv = np.stack([u.ravel(), v.ravel()], -1)

    def rays(K, d):
        xy = undistort_points(uv, np.asarray(K, dtype=np.float64), d)
        r = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    rb = rays(K_b, dist_b)
    if align_rotation:
        ra = rays(K_a, dist_a)
        U, _s, Vt = np.linalg.svd(ra.T @ rb)  # Kabsch: R = argmin Σ‖ra − R rb‖²
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        rb = rb @ R.T
    proj = project(rb, np.asarray(K_a, dtype=np.float64), dist_a)
    return np.linalg.norm(proj - uv, axis=1).reshape(h, w)


# ------------------------------------------------------------------------ sessions and files
@dataclass(frozen=True)
class SessionFrames:
    """The frames and arm states of a calibration session, with its recorded metadata."""

    frames: list  # plantnbv.common.messages.Frame, settled only
    arm_states: dict  # ArmState seq → ArmState
    metadata: dict[str, dict[str, str]]
    board: BoardSpec | None  # from the session's metadata, if recorded


def _same_view(a, b, move_m: float, turn_rad: float) -> bool:
    Ta, Tb = np.asarray(a.T_world_camera), np.asarray(b.T_world_camera)
    R = Ta[:3, :3].T @ Tb[:3, :3]
    turn = math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    return float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) < move_m and turn < turn_rad


def read_session(
    path: str | Path,
    settled_only: bool = True,
    one_per_view: bool = True,
    view_move_m: float = 0.005,
    view_turn_deg: float = 1.0,
) -> SessionFrames:
    """Decode the Frames and ArmStates of a recording (any cell).

    Args:
        path: the MCAP session.
        settled_only: keep only frames taken with the arm at rest (a moving camera blurs the
            board and its pose would not match the arm state's).
        one_per_view: of consecutive kept frames whose camera pose (``Frame.T_world_camera``)
            moved less than ``view_move_m`` and turned less than ``view_turn_deg``, keep the
            last only: a real camera sends tens of frames per stop, which add no information
            and would weigh the views unequally. Memory stays bounded by the number of views.

    Raises:
        InputError: missing file, or no frame in it.
    """
    from plantnbv.common import codec
    from plantnbv.common.messages import ArmState, Frame
    from plantnbv.common.record.reader import SessionEvents, iter_channel_messages

    p = Path(path)
    if not p.is_file():
        raise InputError(f"session {str(p)!r} does not exist")
    frames, states = [], {}
    turn = math.radians(view_turn_deg)
    ev = SessionEvents()
    for ch, msg in iter_channel_messages(p, ev, warn=lambda _m: None):
        if ch.message_encoding != "msgpack":
            continue
        if ch.topic.endswith("/camera/frame"):
            f = codec.decode(msg.data, Frame)
            if not (f.arm_settled or not settled_only):
                continue
            if one_per_view and frames and _same_view(frames[-1], f, view_move_m, turn):
                frames[-1] = f
            else:
                frames.append(f)
        elif ch.topic.endswith("/arm/state"):
            s = codec.decode(msg.data, ArmState)
            states[s.seq] = s
    if not frames:
        raise InputError(f"session {str(p)!r} holds no {'settled ' if settled_only else ''}frame")
    meta = {m.name: dict(m.metadata) for m in ev.metadata}
    board = None
    if BOARD_METADATA in meta and "board" in meta[BOARD_METADATA]:
        board = BoardSpec.from_dict(json.loads(meta[BOARD_METADATA]["board"]))
    return SessionFrames(frames, states, meta, board)


def load_board(path: str | Path | None, session: SessionFrames | None = None) -> BoardSpec:
    """The board: from a TOML/JSON file (a ``[board]`` table or top-level keys), else the
    session's metadata, else the default :class:`BoardSpec`."""
    if path is not None:
        from plantnbv.common.cli_util import read_table_file

        data = read_table_file(path, "board")
        return BoardSpec.from_dict(data.get("board", data))
    if session is not None and session.board is not None:
        return session.board
    return BoardSpec()


def detect_frames(frames: list, spec: BoardSpec, upsample: int = 2) -> list[Detection | None]:
    """:func:`detect_board` on the amplitude of every frame."""
    det = charuco_detector(spec)
    return [detect_board(f.amplitude, spec, upsample, detector=det) for f in frames]


def read_camera_intrinsics(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(K, distortion)`` of a camera file (the ``[camera]`` table :func:`write_camera_file`
    writes); zeros for the distortion when ``distortion_enabled`` is false.

    Raises:
        ConfigError: unreadable file, or fx/fy/cx/cy missing.
    """
    from plantnbv.common.cli_util import read_table_file

    t = read_table_file(path, "camera")
    t = t.get("camera", t)
    try:
        K = np.array([[t["fx"], 0.0, t["cx"]], [0.0, t["fy"], t["cy"]], [0.0, 0.0, 1.0]], float)
    except KeyError as exc:
        raise ConfigError(f"camera file {str(path)!r} lacks {exc}") from None
    dist = np.asarray(t.get("distortion", [0.0] * 5), dtype=np.float64).ravel()
    if not t.get("distortion_enabled", True):
        dist = np.zeros(5)
    return K, dist


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} to a camera TOML file")


def write_camera_file(
    path: str | Path,
    result: IntrinsicsResult,
    base: dict[str, Any] | None = None,
    comment: str = "",
) -> dict[str, Any]:
    """Write the edge's camera TOML (a ``[camera]`` table, edge/data/camcube3.toml's keys).

    ``base`` (e.g. the data-sheet camera file's table) supplies every key calibration does not
    set; ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``, ``distortion`` and
    ``distortion_enabled`` come from ``result``. A ``.json`` suffix writes JSON instead.

    Returns:
        The table written.
    """
    table = dict(base or {})
    table.update(
        width=int(result.image_size[0]),
        height=int(result.image_size[1]),
        fx=float(result.K[0, 0]),
        fy=float(result.K[1, 1]),
        cx=float(result.K[0, 2]),
        cy=float(result.K[1, 2]),
        distortion=[float(v) for v in result.distortion],
        distortion_enabled=True,
    )
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.suffix.lower() == ".json":
        p.write_text(json.dumps({"camera": table}, indent=2) + "\n")
        return table
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines.append("[camera]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    p.write_text("\n".join(lines) + "\n")
    return table


# ------------------------------------------------------------------------ ground truth, CLI
def sim_truth(session: SessionFrames) -> dict[str, np.ndarray] | None:
    """The simulator's truth recorded in a simulated session (None for a real one)."""
    raw = session.metadata.get("plantnbv.sim_truth")
    if not raw:
        return None
    return {k: np.asarray(json.loads(v), dtype=np.float64) for k, v in raw.items()}


def intrinsics_errors(
    result: IntrinsicsResult, K_true: np.ndarray, dist_true: np.ndarray
) -> dict[str, float]:
    """Calibration vs truth: relative focal errors, principal point errors [px], and the image
    displacement between the two lens models (:func:`distortion_displacement_px`)."""
    K = result.K
    disp = distortion_displacement_px(K, result.distortion, K_true, dist_true, result.image_size)
    free = distortion_displacement_px(
        K, result.distortion, K_true, dist_true, result.image_size, align_rotation=True
    )
    return {
        "fx_rel": float(K[0, 0] / K_true[0, 0] - 1.0),
        "fy_rel": float(K[1, 1] / K_true[1, 1] - 1.0),
        "cx_px": float(K[0, 2] - K_true[0, 2]),
        "cy_px": float(K[1, 2] - K_true[1, 2]),
        "model_displacement_max_px": float(disp.max()),
        "model_displacement_mean_px": float(disp.mean()),
        "model_displacement_rotation_free_max_px": float(free.max()),
        "model_displacement_rotation_free_mean_px": float(free.mean()),
    }


def add_intrinsics_parser(sub) -> None:
    """The ``calibrate-intrinsics`` subcommand of ``plantnbv-edge``."""
    p = add_session_subparser(
        sub,
        "calibrate-intrinsics",
        "camera K and distortion from a ChArUco session (MCAP); needs [calib]",
        "Find the ChArUco board in the amplitude images of a recorded session "
        "(settled Frames), run cv2.calibrateCamera, print the reprojection RMS and write K "
        "and the distortion into a camera file (the [camera] table of edge/data/camcube3.toml; "
        "every other key from --base-camera). See docs/calibration.md.",
    )
    p.add_argument(
        "-o", "--output", metavar="CAMERA.toml", help="camera file to write (<session>_camera.toml)"
    )
    p.add_argument(
        "--base-camera", metavar="FILE", help="camera file for the other keys (CamCube 3.0)"
    )
    p.add_argument("--board", metavar="FILE", help="board TOML/JSON (default: the session's)")
    p.add_argument("--upsample", type=int, default=2, help="detection upsampling factor (2)")
    p.add_argument("--fit-k3", action="store_true", help="also fit k3 (default: k3 = 0)")
    p.add_argument("--min-views", type=int, default=5, help="fewest views with the board (5)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_log_level_arg(p, default="warning")


def cmd_calibrate_intrinsics(ns) -> int:
    """``plantnbv-edge calibrate-intrinsics``: see :func:`add_intrinsics_parser`."""
    from plantnbv.common.cli_util import read_table_file

    session = read_session(ns.session)
    board = load_board(ns.board, session)
    f0 = session.frames[0]
    dets = detect_frames(session.frames, board, ns.upsample)
    res = calibrate_intrinsics(
        dets, (f0.width, f0.height), fix_k3=not ns.fit_k3, min_views=ns.min_views
    )
    base_path = ns.base_camera or Path(__file__).parent / "data" / "camcube3.toml"
    base = read_table_file(base_path, "camera")
    base = dict(base.get("camera", base))
    out = Path(ns.output or f"{Path(ns.session).stem}_camera.toml")
    write_camera_file(
        out,
        res,
        base,
        comment=f"calibrated by plantnbv-edge calibrate-intrinsics from {ns.session}\n"
        f"{len(res.view_indices)} views, {res.n_corners} corners, RMS {res.rms_px:.4f} px",
    )
    report = res.to_dict()
    report.update(output=str(out), views_total=len(dets), board=board.to_dict())
    truth = sim_truth(session)
    if truth is not None:
        report["truth_errors"] = intrinsics_errors(res, truth["K"], truth["distortion"])
    if ns.json:
        print(json.dumps(report))
        return 0
    print(
        f"board found in {len(res.view_indices)}/{len(dets)} frames ({res.n_corners} corners)\n"
        f"reprojection RMS {res.rms_px:.4f} px\n"
        f"fx {res.K[0, 0]:.3f}  fy {res.K[1, 1]:.3f}  cx {res.K[0, 2]:.3f}  cy {res.K[1, 2]:.3f} px\n"
        f"distortion k1 k2 p1 p2 k3 = {np.array2string(res.distortion, precision=5)}\n"
        f"wrote {out}"
    )
    if truth is not None:
        e = report["truth_errors"]
        print(
            f"vs simulator truth: fx {100 * e['fx_rel']:+.3f} %  fy {100 * e['fy_rel']:+.3f} %  "
            f"cx {e['cx_px']:+.3f} px  cy {e['cy_px']:+.3f} px  lens model within "
            f"{e['model_displacement_max_px']:.3f} px (mean {e['model_displacement_mean_px']:.3f}; "
            f"{e['model_displacement_rotation_free_max_px']:.3f} px up to a camera rotation)"
        )
    return 0


__all__ = [
    "add_intrinsics_parser",
    "cmd_calibrate_intrinsics",
    "intrinsics_errors",
    "sim_truth",
    "BOARD_METADATA",
    "BoardSpec",
    "CalibrationError",
    "Detection",
    "IntrinsicsResult",
    "SessionFrames",
    "amplitude_to_u8",
    "board_pose",
    "calibrate_intrinsics",
    "charuco_detector",
    "detect_board",
    "detect_frames",
    "distortion_displacement_px",
    "import_cv2",
    "load_board",
    "read_camera_intrinsics",
    "read_session",
    "rt_to_pose",
    "write_camera_file",
]
