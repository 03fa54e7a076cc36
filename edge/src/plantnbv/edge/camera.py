"""The edge's camera interface, its frame type, and the registry that picks a source by name.

Sources (one class each, all behind :class:`TofCamera`):

* ``sim`` — :class:`plantnbv.edge.camera_sim.SimCamera`, the physically based ToF simulator
  (needs the ``plantnbv-edge[sim]`` extra; imported only when chosen).
* ``replay`` — :class:`plantnbv.edge.camera_replay.ReplayCamera`, the Frame messages of an MCAP
  recording at their original rate or as fast as possible.
* ``royale`` — :class:`plantnbv.edge.drivers.royale.RoyaleCamera`, an adapter for pmd's Royale SDK
  (``roypy``), imported only when chosen. Further real drivers go in
  :mod:`plantnbv.edge.drivers`, register with ``@CAMERAS.register("name")`` and are declared in
  :data:`CAMERAS` below; docs/edge.md gives the contract.
* ``ros2`` — :class:`plantnbv.edge.drivers.ros2.Ros2Camera`, any ROS 2 ToF camera driver's depth
  image and camera info over rmw_zenoh (docs/ros2.md).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.common import geometry
from plantnbv.common.errors import GeometryError
from plantnbv.common.registry import Registry, RegistryError
from plantnbv.common.session import SessionConfig
from plantnbv.edge.errors import CameraError, InputError

#: returns the 4×4 ``T_world_camera`` a source that renders should render from (None: its own)
PoseProvider = Callable[[], "np.ndarray | None"]


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One raw frame from a ToF camera source, before the edge's filters.

    Attributes:
        depth_m: (H, W) float32 z-depth along the optical axis [m], NaN = invalid.
        amplitude: (H, W) float32 modulation amplitude [camera counts].
        saturated: (H, W) bool saturation mask, or None if the camera does not report it.
        K: 3×3 float64 camera matrix [px].
        distortion: (5,) float64 Brown–Conrady ``k1 k2 p1 p2 k3`` (zeros: none).
        stamp_ns: acquisition time [ns since the Unix epoch].
        camera_id: the source's name.
        T_world_camera: the pose the source knows the frame was taken from (the simulator's
            render pose, a recording's stamped pose), or None (a real camera knows no pose).
        arm_settled: the source's own knowledge of whether the arm was at rest (replay), or None.
        pose_from_provider: the source rendered from the pose its pose provider returned (so
            ``T_world_camera`` is the arm's pose the edge handed it, not the source's own).
        modulation_hz: modulation frequency [Hz].
        source_seq: the frame's sequence number in its source (replay: the recorded seq).
        extras: source-specific extras (the simulator's ground truth: ``gt_leaf_id``,
            ``gt_mixed``); never published.
    """

    depth_m: np.ndarray
    amplitude: np.ndarray
    saturated: np.ndarray | None
    K: np.ndarray
    distortion: np.ndarray
    stamp_ns: int
    camera_id: str
    T_world_camera: np.ndarray | None = None
    arm_settled: bool | None = None
    pose_from_provider: bool = False
    modulation_hz: float = 21e6
    source_seq: int = -1
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])


def distortion5(distortion: Any) -> np.ndarray:
    """Distortion as a (5,) float64 array (None → zeros; shorter lists zero-padded).

    Raises:
        InputError: more than 5 coefficients, or non-finite ones.
    """
    try:
        return geometry.distortion5(distortion)
    except GeometryError as exc:
        raise InputError(str(exc)) from None


class TofCamera(abc.ABC):
    """A time-of-flight camera source.

    Lifecycle: ``connect()`` → ``read()`` repeatedly → ``close()``; also a context manager.
    ``read`` blocks until the next frame is due (sources pace themselves to :attr:`rate_hz`,
    except replay with ``fast``) and raises :class:`~plantnbv.edge.errors.CameraTimeoutError`
    when none arrives within ``timeout_s``, :class:`~plantnbv.edge.errors.EndOfStreamError` when
    a finite source is exhausted.
    """

    #: name under which :data:`CAMERAS` knows the source (set by ``@CAMERAS.register``)
    kind: str = ""
    #: the edge config fields :meth:`from_config` passes to the constructor, by the same names
    #: (``camera_id`` too, when the config sets one)
    config_fields: tuple[str, ...] = ("rate_hz",)
    #: what else the constructor takes from the node: ``pose_provider``, ``session_config``
    context_args: tuple[str, ...] = ()
    #: attributes :meth:`describe` reports (under their names) besides ``kind`` and ``rate_hz``
    described: tuple[str, ...] = ()

    def __init__(self) -> None:
        self._connected = False

    @classmethod
    def from_config(
        cls,
        cfg: Any,
        pose_provider: PoseProvider | None = None,
        session_config: SessionConfig | None = None,
    ) -> TofCamera:
        """The source as an edge config (:class:`plantnbv.edge.config.EdgeConfig`) describes it.

        Args:
            cfg: the edge configuration; each source reads the fields it needs.
            pose_provider: for sources that render: the pose to render from.
            session_config: the node's Zenoh session settings, for sources that subscribe on the
                same network (ros2).
        """
        context = {"pose_provider": pose_provider, "session_config": session_config}
        kwargs: dict[str, Any] = {name: getattr(cfg, name) for name in cls.config_fields}
        kwargs |= {name: context[name] for name in cls.context_args}
        if cfg.camera_id:
            kwargs["camera_id"] = cfg.camera_id
        return cls(**kwargs)

    def plant_box_world(self) -> np.ndarray | None:
        """The plant's bounding box (2×3: min, max, world) if the source knows it (a scene)."""
        return None

    def counters(self) -> dict[str, float]:
        """The source's own counters, published in the edge's status (``missed_frames``: ticks
        the source skipped because its consumer ran late)."""
        return {}

    @property
    @abc.abstractmethod
    def rate_hz(self) -> float:
        """Nominal frame rate [Hz] (0: as fast as possible)."""

    @property
    def connected(self) -> bool:
        return self._connected

    @abc.abstractmethod
    def _connect(self) -> None: ...

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> CameraFrame: ...

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the device (default: nothing to release)."""

    def connect(self) -> TofCamera:
        """Open the device / file / simulator. Idempotent."""
        if not self._connected:
            self._connect()
            self._connected = True
        return self

    def read(self, timeout_s: float = 1.0) -> CameraFrame:
        """The next frame (blocks at most ``timeout_s``)."""
        if not self._connected:
            raise CameraError(f"{type(self).__name__}.read() called before connect()")
        return self._read(timeout_s)

    def close(self) -> None:
        """Release the source. Idempotent."""
        if self._connected:
            self._connected = False
            self._close()

    def describe(self) -> dict[str, Any]:
        """The source's configuration (published in the node's status)."""
        return {
            "kind": self.kind,
            "rate_hz": self.rate_hz,
            **{name: getattr(self, name) for name in self.described},
        }

    def __enter__(self) -> TofCamera:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Camera sources by kind. Each source module registers its class (``@CAMERAS.register``); the
#: modules are declared here and imported only when their source is chosen, so a missing
#: optional dependency (open3d, roypy) never affects the other sources.
CAMERAS: Registry[TofCamera] = Registry("camera")
CAMERAS.declare("sim", "plantnbv.edge.camera_sim")
CAMERAS.declare("replay", "plantnbv.edge.camera_replay")
CAMERAS.declare("royale", "plantnbv.edge.drivers.royale")
CAMERAS.declare("ros2", "plantnbv.edge.drivers.ros2")


def camera_class(kind: str) -> type[TofCamera]:
    """The camera class registered under ``kind`` (imports its module).

    Raises:
        CameraError: unknown kind.
    """
    try:
        return CAMERAS.get(kind)
    except RegistryError as exc:
        raise CameraError(str(exc)) from None


def make_camera(kind: str, **kwargs: Any) -> TofCamera:
    """Create (not connect) the camera source ``kind`` with its keyword arguments."""
    return camera_class(kind)(**kwargs)


def build_camera(
    cfg: Any,
    pose_provider: PoseProvider | None = None,
    session_config: SessionConfig | None = None,
) -> TofCamera:
    """The camera source an edge config describes (not connected): ``cfg.camera`` picks it."""
    return camera_class(cfg.camera).from_config(cfg, pose_provider, session_config)
