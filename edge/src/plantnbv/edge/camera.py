"""The edge's camera interface, its frame type, and the factory that picks a source by name.

Sources (one class each, all behind :class:`TofCamera`):

* ``sim`` — :class:`plantnbv.edge.camera_sim.SimCamera`, the physically based ToF simulator
  (needs the ``plantnbv-edge[sim]`` extra; imported only when chosen).
* ``replay`` — :class:`plantnbv.edge.camera_replay.ReplayCamera`, the Frame messages of an MCAP
  recording at their original rate or as fast as possible.
* ``royale`` — :class:`plantnbv.edge.drivers.royale.RoyaleCamera`, an adapter for pmd's Royale SDK
  (``roypy``), imported only when chosen. Further real drivers go in
  :mod:`plantnbv.edge.drivers` and register here; docs/edge.md gives the contract.
* ``ros2`` — :class:`plantnbv.edge.drivers.ros2.Ros2Camera`, any ROS 2 ToF camera driver's depth
  image and camera info over rmw_zenoh (docs/ros2.md).
"""

from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.edge.errors import CameraError, InputError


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
    modulation_hz: float = 21e6
    source_seq: int = -1
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])


def distortion5(distortion) -> np.ndarray:
    """Distortion as a (5,) float64 array (None → zeros; shorter lists zero-padded)."""
    out = np.zeros(5, dtype=np.float64)
    if distortion is not None:
        d = np.asarray(distortion, dtype=np.float64).ravel()
        if d.size > 5:
            raise InputError(f"distortion has {d.size} coefficients, expected at most 5")
        out[: d.size] = d
    return out


class TofCamera(abc.ABC):
    """A time-of-flight camera source.

    Lifecycle: ``connect()`` → ``read()`` repeatedly → ``close()``; also a context manager.
    ``read`` blocks until the next frame is due (sources pace themselves to :attr:`rate_hz`,
    except replay with ``fast``) and raises :class:`~plantnbv.edge.errors.CameraTimeoutError`
    when none arrives within ``timeout_s``, :class:`~plantnbv.edge.errors.EndOfStreamError` when
    a finite source is exhausted.
    """

    #: name under which the factory knows the source
    kind: str = ""

    def __init__(self) -> None:
        self._connected = False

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
        return {"kind": self.kind, "rate_hz": self.rate_hz}

    def __enter__(self) -> TofCamera:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()


#: kind → "module:Class". Modules are imported only when their source is chosen, so a missing
#: optional dependency (open3d, roypy) never affects the other sources.
CAMERA_REGISTRY: dict[str, str] = {
    "sim": "plantnbv.edge.camera_sim:SimCamera",
    "replay": "plantnbv.edge.camera_replay:ReplayCamera",
    "royale": "plantnbv.edge.drivers.royale:RoyaleCamera",
    "ros2": "plantnbv.edge.drivers.ros2:Ros2Camera",
}


def camera_class(kind: str) -> type[TofCamera]:
    """The camera class registered under ``kind`` (imports its module)."""
    target = CAMERA_REGISTRY.get(kind)
    if target is None:
        raise CameraError(f"unknown camera {kind!r}; known: {sorted(CAMERA_REGISTRY)}")
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)


def make_camera(kind: str, **kwargs: Any) -> TofCamera:
    """Create (not connect) the camera source ``kind`` with its keyword arguments."""
    return camera_class(kind)(**kwargs)
