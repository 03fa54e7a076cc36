"""pmd Royale SDK adapter (``--camera royale``): pico flexx / pico monstar and other Royale devices.

The PMD CamCube 3.0 of the paper predates Royale (it used the older PMDSDK); Royale is pmd's
current SDK and ships a Python wrapper, ``roypy``, in its installer (not on PyPI). This adapter uses
the wrapper's documented listener API: ``roypy.CameraManager().getConnectedCameraList()``,
``createCamera(id)``, ``initialize()``, ``registerDataListener(listener)`` with a
``roypy.IDepthDataListener`` whose ``onNewData(data)`` receives depth data, ``data.npoints()``
(an (H, W, ≥6) array of x, y, z [m], noise, gray value, depth confidence), ``data.width``,
``data.height``, ``getLensParameters()``, ``startCapture()`` / ``stopCapture()``.

It has not been run against hardware here (there is none); it is the documented place and shape of
a real driver. Without the SDK, :meth:`RoyaleCamera.connect` raises a clear
:class:`~plantnbv.edge.errors.MissingDependencyError`.
"""

from __future__ import annotations

import contextlib
import queue

import numpy as np

from plantnbv.common.timeutil import now_ns
from plantnbv.edge.camera import CAMERAS, CameraFrame, TofCamera
from plantnbv.edge.errors import CameraError, CameraTimeoutError, MissingDependencyError

ROYALE_HINT = (
    "the pmd Royale SDK's Python wrapper 'roypy' is not importable: install the pmd Royale SDK "
    "(https://pmdtec.com, 'Royale'), then add its python/ folder (roypy.py and the _roypy "
    "library) to PYTHONPATH"
)


def import_roypy():
    """Import ``roypy`` or raise :class:`MissingDependencyError` saying what to install."""
    try:
        import roypy
    except ImportError as exc:
        raise MissingDependencyError(f"{ROYALE_HINT} ({exc})") from None
    return roypy


def lens_to_intrinsics(lens: dict) -> tuple[np.ndarray, np.ndarray]:
    """K and (k1 k2 p1 p2 k3) from Royale's ``getLensParameters()`` dict.

    Accepts both layouts Royale versions return: flat keys (``fx fy cx cy k1 k2 k3 p1 p2``) or
    ``principalPoint``, ``focalLength``, ``distortionRadial``, ``distortionTangential``.
    """
    if "fx" in lens:
        fx, fy, cx, cy = (float(lens[k]) for k in ("fx", "fy", "cx", "cy"))
        k1, k2, k3 = (float(lens.get(k, 0.0)) for k in ("k1", "k2", "k3"))
        p1, p2 = (float(lens.get(k, 0.0)) for k in ("p1", "p2"))
    else:
        cx, cy = (float(v) for v in lens["principalPoint"])
        fx, fy = (float(v) for v in lens["focalLength"])
        radial = [float(v) for v in lens.get("distortionRadial", [])] + [0.0, 0.0, 0.0]
        tangential = [float(v) for v in lens.get("distortionTangential", [])] + [0.0, 0.0]
        k1, k2, k3 = radial[:3]
        p1, p2 = tangential[:2]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, np.array([k1, k2, p1, p2, k3])


def points_to_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z-depth [m] (NaN where there is no point) and gray-value amplitude from ``npoints()``."""
    pts = np.asarray(points)
    if pts.ndim != 3 or pts.shape[2] < 5:
        raise CameraError(f"Royale npoints() returned shape {pts.shape}, expected (H, W, >=5)")
    z = pts[:, :, 2].astype(np.float32)
    conf = pts[:, :, 5] if pts.shape[2] > 5 else np.ones_like(z)
    z[(z <= 0) | (conf <= 0)] = np.nan
    return z, pts[:, :, 4].astype(np.float32)


@CAMERAS.register("royale")
class RoyaleCamera(TofCamera):
    """A Royale-supported ToF camera.

    Args:
        camera_index: which connected camera to open (0 = first).
        use_case: Royale use case name (operating mode, e.g. ``"MODE_5_45FPS_500"``) or None.
        rate_hz: nominal frame rate of the use case [Hz] (for status; the camera paces itself).
        camera_id: name carried in the frames.
    """

    described = ("camera_index", "use_case")

    def __init__(
        self,
        camera_index: int = 0,
        use_case: str | None = None,
        rate_hz: float = 30.0,
        camera_id: str = "royale",
    ) -> None:
        super().__init__()
        self.camera_index = int(camera_index)
        self.use_case = use_case
        self._rate_hz = float(rate_hz)
        self.camera_id = camera_id
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._cam = None
        self._listener = None
        self._K = np.eye(3)
        self._dist = np.zeros(5)

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    def _connect(self) -> None:
        roypy = import_roypy()
        manager = roypy.CameraManager()
        ids = manager.getConnectedCameraList()
        if len(ids) <= self.camera_index:
            raise CameraError(
                f"Royale found {len(ids)} camera(s); camera_index {self.camera_index} is not there"
            )
        cam = manager.createCamera(ids[self.camera_index])
        cam.initialize()
        if self.use_case is not None:
            cam.setUseCase(self.use_case)
        self._K, self._dist = lens_to_intrinsics(cam.getLensParameters())
        q = self._queue

        class _Listener(roypy.IDepthDataListener):
            def onNewData(self, data):  # runs on Royale's thread: copy, hand over, drop if full
                with contextlib.suppress(queue.Full):
                    q.put_nowait((now_ns(), np.array(data.npoints(), copy=True)))

        self._listener = _Listener()
        cam.registerDataListener(self._listener)
        cam.startCapture()
        self._cam = cam

    def _read(self, timeout_s: float) -> CameraFrame:
        try:
            stamp, points = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            raise CameraTimeoutError(f"no Royale frame within {timeout_s} s") from None
        depth, amp = points_to_frame(points)
        return CameraFrame(
            depth_m=depth,
            amplitude=amp,
            saturated=None,
            K=self._K,
            distortion=self._dist,
            stamp_ns=stamp,
            camera_id=self.camera_id,
        )

    def _close(self) -> None:
        if self._cam is not None:
            try:
                self._cam.stopCapture()
            finally:
                self._cam = None
