"""The simulated ToF camera as an edge camera source (``--camera sim``).

Wraps :mod:`plantnbv.edge.sim` (the ray-casting simulator, extra ``plantnbv-edge[sim]``), which is
imported only when a :class:`SimCamera` is created, so the edge core runs without open3d. Each
``read`` renders the scene from the pose returned by ``pose_provider`` (the node passes the camera
pose from the latest arm state), paced to ``rate_hz``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from plantnbv.common.rate import Rate
from plantnbv.common.timeutil import now_ns
from plantnbv.edge.camera import CAMERAS, CameraFrame, TofCamera, distortion5
from plantnbv.edge.errors import (
    CameraError,
    CameraTimeoutError,
    InputError,
    MissingDependencyError,
)

SIM_EXTRA_HINT = "install the simulator extra: pip install 'plantnbv-edge[sim]'"


def import_sim():
    """Import :mod:`plantnbv.edge.sim`, turning a missing extra into a clear error."""
    try:
        import plantnbv.edge.sim as sim
    except ImportError as exc:
        raise MissingDependencyError(
            f"the ToF simulator is not available ({exc}); {SIM_EXTRA_HINT}"
        ) from None
    return sim


class Pacer:
    """A camera's frame clock: :class:`~plantnbv.common.rate.Rate` ticks ``1/rate_hz`` apart,
    plus a count of the ticks lost when the caller came back late (no catch-up burst) and a
    read timeout."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / rate_hz
        self._rate: Rate | None = None  # started by the first tick
        self.missed = 0  # ticks skipped because the caller came back more than a period late

    @staticmethod
    def _sleep(delay_s: float) -> bool:
        time.sleep(delay_s)
        return False

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for the next tick (the first is immediate); False if further than ``timeout_s``."""
        if self._rate is None:
            # max_lag_s of one period: a full period late, the schedule restarts from now
            self._rate = Rate(
                self.rate_hz, clock=time.monotonic, wait=self._sleep, max_lag_s=self.period_s
            )
            return True
        late_s = time.monotonic() - self._rate.next_tick_s
        if timeout_s is not None and -late_s > timeout_s:
            time.sleep(max(0.0, timeout_s))
            return False
        if late_s >= self.period_s:
            self.missed += int(late_s / self.period_s)
        return self._rate.sleep()


@CAMERAS.register("sim")
class SimCamera(TofCamera):
    """The physically based ToF simulator as a camera.

    Args:
        scene: a named scene (``occlusion``, ``ambiguity``, ``tray``, ...) or a scene file path.
        seed: scene seed (also the base of the per-frame noise seeds).
        rate_hz: frame rate [Hz] (the CamCube's 30 fps by default).
        pose_provider: callable returning the 4×4 ``T_world_camera`` to render from, or None for
            the scene's start pose (of plant ``plant_index``).
        noise: render with phase noise.
        camera_file: a camera model file (TOML/JSON) instead of the CamCube 3.0 defaults.
        plant_index: the plant whose start pose is the default view.
        camera_id: name carried in the frames.
    """

    config_fields = ("scene", "seed", "rate_hz", "noise", "camera_file", "plant_index")
    context_args = ("pose_provider",)
    described = ("seed", "noise", "camera_file", "plant_index")

    def __init__(
        self,
        scene: str = "occlusion",
        seed: int = 0,
        rate_hz: float = 30.0,
        pose_provider: Callable[[], np.ndarray | None] | None = None,
        noise: bool = True,
        camera_file: str | None = None,
        plant_index: int = 0,
        camera_id: str = "sim",
    ) -> None:
        super().__init__()
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise InputError(f"rate_hz must be a positive number [Hz], got {rate_hz}")
        self.scene_name = scene
        self.seed = int(seed)
        self._rate_hz = float(rate_hz)
        self.pose_provider = pose_provider
        self.noise = bool(noise)
        self.camera_file = camera_file
        self.plant_index = int(plant_index)
        self.camera_id = camera_id
        self._sim = import_sim()
        self._scene = None
        self._renderer = None
        self._model = None
        self._pacer = Pacer(self._rate_hz)
        self._count = 0

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    @property
    def missed_frames(self) -> int:
        """Camera ticks skipped because rendering or the consumer ran late."""
        return self._pacer.missed

    def counters(self) -> dict[str, float]:
        return {"missed_frames": self.missed_frames}

    def plant_box_world(self) -> np.ndarray | None:
        return self.box_world

    @property
    def scene(self):
        """The loaded scene (after ``connect``)."""
        return self._scene

    @property
    def start_pose(self) -> np.ndarray:
        """The scene's start view ``T_world_camera`` of plant ``plant_index``."""
        if self._scene is None:
            raise CameraError("SimCamera.start_pose needs connect() first")
        plants = self._scene.plants
        if not 0 <= self.plant_index < len(plants):
            raise InputError(
                f"plant_index {self.plant_index} out of range: the scene has {len(plants)} plants"
            )
        return np.asarray(plants[self.plant_index].start_pose_world_camera, dtype=np.float64)

    @property
    def box_world(self) -> np.ndarray:
        """The plant's bounding box (2×3: min, max) in the world frame."""
        if self._scene is None:
            raise CameraError("SimCamera.box_world needs connect() first")
        return np.asarray(self._scene.plants[self.plant_index].box_world, dtype=np.float64)

    def _connect(self) -> None:
        sim = self._sim
        if self.camera_file:
            self._model = sim.CameraModel.from_file(self.camera_file)
        else:
            self._model = sim.CameraModel.camcube3()
        self._scene = sim.make_scene(self.scene_name, self.seed)
        self._renderer = sim.Renderer(self._scene, self._model)
        self.start_pose  # noqa: B018 - validates plant_index now

    def current_pose(self) -> np.ndarray:
        """The pose the next frame is rendered from."""
        pose = self.pose_provider() if self.pose_provider is not None else None
        return self.start_pose if pose is None else np.asarray(pose, dtype=np.float64)

    def render(self, T_world_camera: np.ndarray, from_provider: bool = False) -> CameraFrame:
        """Render one frame from ``T_world_camera`` now (no pacing).

        Args:
            T_world_camera: the camera pose.
            from_provider: the pose came from the pose provider (marked in the frame).
        """
        if self._renderer is None:
            raise CameraError("SimCamera.render needs connect() first")
        seed = (self.seed * 1_000_003 + self._count) % (2**31)
        self._count += 1
        res = self._renderer.render(T_world_camera, seed=seed, noise=self.noise)
        stamp = getattr(res, "stamp_ns", None) or now_ns()
        extras: dict[str, Any] = {}
        for name in ("gt_leaf_id", "gt_mixed"):
            value = getattr(res, name, None)
            if value is not None:
                extras[name] = value
        sat = getattr(res, "saturated", None)
        return CameraFrame(
            depth_m=np.asarray(res.depth_m, dtype=np.float32),
            amplitude=np.asarray(res.amplitude, dtype=np.float32),
            saturated=None if sat is None else np.asarray(sat, dtype=bool),
            K=np.asarray(res.K, dtype=np.float64),
            distortion=distortion5(res.distortion),
            stamp_ns=int(stamp),
            camera_id=self.camera_id,
            T_world_camera=np.asarray(res.T_world_camera, dtype=np.float64),
            pose_from_provider=from_provider,
            modulation_hz=float(getattr(self._model, "modulation_hz", 21e6)),
            source_seq=self._count - 1,
            extras=extras,
        )

    def _read(self, timeout_s: float) -> CameraFrame:
        if not self._pacer.wait(timeout_s):
            raise CameraTimeoutError(f"no simulated frame due within {timeout_s} s")
        pose = self.pose_provider() if self.pose_provider is not None else None
        if pose is None:
            return self.render(self.start_pose)
        return self.render(np.asarray(pose, dtype=np.float64), from_provider=True)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "scene": self.scene_name}
