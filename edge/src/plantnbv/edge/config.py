"""Configuration of the edge node: one validated dataclass, loadable from TOML/JSON, CLI overrides.

File layout (TOML; JSON the same as an object)::

    camera = "sim"          # a kind of plantnbv.edge.camera.CAMERAS: sim | replay | royale | ros2
    scene = "occlusion"
    seed = 0
    rate_hz = 30.0

    [filter]                # FilterParams fields
    threshold_deg = 12.0
    neighbourhood = 8
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.cli_util import check_known_keys, load_config_file
from plantnbv.common.errors import ConfigError
from plantnbv.edge.camera import CAMERAS as CAMERA_KINDS
from plantnbv.edge.errors import InputError
from plantnbv.edge.filters import FilterParams, compute_flags

POSE_SOURCES = ("auto", "arm", "camera")


@dataclass(frozen=True)
class EdgeConfig:
    """The edge node's configuration.

    Attributes:
        camera: camera source: sim | replay | royale | ros2.
        camera_id: name carried in the frames (default: the source's).
        rate_hz: camera frame rate [Hz] (sim; nominal for real cameras). Replay keeps the
            recording's rate unless ``fast``.
        scene: simulator scene name or scene file.
        seed: simulator scene seed.
        noise: simulator phase noise on.
        camera_file: simulator camera model file (TOML/JSON), or None for the CamCube 3.0.
        plant_index: simulator plant whose start pose is the default view (and whose box is used).
        file: replay: the MCAP recording.
        fast: replay: as fast as possible instead of the recorded timing.
        loop: replay: start again at the end.
        restamp: replay: stamp frames with the time they are published, not the recorded time.
        box_from_scene: sim: use the plant's world bounding box when the filter has no box.
        pose_source: auto (latest arm state, else the camera's own pose, else ``default_pose``) |
            arm (arm state only; ``default_pose`` until one arrives) | camera (never the arm).
        default_pose: 4×4 ``T_world_camera`` when nothing else is known (None: identity).
        settle_time_s: the arm must be still this long before frames count as settled [s].
        settle_dq_rad_s: joint speed below which the arm counts as still [rad/s].
        arm_state_max_future_s: clock skew allowed on arm-state stamps: a state stamped later
            than now plus this is refused (counted in ``arm_states_future``) [s].
        read_timeout_s: camera read timeout [s].
        depth_topic: ros2: the depth ``sensor_msgs/Image`` topic (32FC1 m or 16UC1 mm).
        info_topic: ros2: its ``sensor_msgs/CameraInfo`` topic.
        amplitude_topic: ros2: an amplitude / IR ``sensor_msgs/Image`` topic (None: none).
        filter: the per-pixel filters.
    """

    camera: str = "sim"
    camera_id: str | None = None
    rate_hz: float = 30.0
    scene: str = "occlusion"
    seed: int = 0
    noise: bool = True
    camera_file: str | None = None
    plant_index: int = 0
    file: str | None = None
    fast: bool = False
    loop: bool = False
    restamp: bool = True
    box_from_scene: bool = True
    pose_source: str = "auto"
    default_pose: tuple | None = None
    settle_time_s: float = 0.3
    settle_dq_rad_s: float = 0.01
    arm_state_max_future_s: float = 0.5
    read_timeout_s: float = 2.0
    depth_topic: str | None = None
    info_topic: str | None = None
    amplitude_topic: str | None = None
    filter: FilterParams = field(default_factory=FilterParams)

    def __post_init__(self) -> None:
        if self.camera not in CAMERA_KINDS:
            raise ConfigError(f"camera must be one of {CAMERA_KINDS.kinds()}, got {self.camera!r}")
        if not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz <= 1000):
            raise ConfigError(f"rate_hz must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if self.camera == "replay" and not self.file:
            raise ConfigError("camera 'replay' needs a recording: --file F.mcap")
        if self.camera == "ros2" and not (self.depth_topic and self.info_topic):
            raise ConfigError("camera 'ros2' needs --depth-topic T and --info-topic T")
        if self.pose_source not in POSE_SOURCES:
            raise ConfigError(
                f"pose_source must be one of {POSE_SOURCES}, got {self.pose_source!r}"
            )
        for name in ("settle_time_s", "read_timeout_s", "arm_state_max_future_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 s, got {v!r}")
        if not (isinstance(self.settle_dq_rad_s, (int, float)) and self.settle_dq_rad_s > 0):
            raise ConfigError(f"settle_dq_rad_s must be > 0 rad/s, got {self.settle_dq_rad_s!r}")
        if self.default_pose is not None:
            T = np.asarray(self.default_pose, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ConfigError("default_pose must be a finite 4x4 matrix (list of 4 rows)")
            object.__setattr__(self, "default_pose", tuple(tuple(r) for r in T.tolist()))
        if isinstance(self.filter, dict):
            object.__setattr__(self, "filter", make_filter_params(self.filter))
        if not isinstance(self.filter, FilterParams):
            raise ConfigError(f"filter must be a table of FilterParams fields, got {self.filter!r}")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["filter"] = self.filter.to_dict()
        if self.default_pose is not None:
            d["default_pose"] = [list(r) for r in self.default_pose]
        return d


def make_filter_params(data: dict[str, Any]) -> FilterParams:
    """FilterParams from a dict, rejecting unknown keys with the list of known ones."""
    names = {f.name for f in dataclasses.fields(FilterParams)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"filter: unknown keys {unknown}; known: {sorted(names)}")
    try:
        return FilterParams(**data)
    except InputError as exc:
        raise ConfigError(f"filter: {exc}") from None


def with_world_box(params: FilterParams, box_world: Any) -> FilterParams:
    """``params`` with the box filter set to a plant's world box (2×3: min, max) [m]."""
    b = np.asarray(box_world, dtype=np.float64).reshape(2, 3)
    d = params.to_dict()
    d.update(box_min_m=b[0].tolist(), box_max_m=b[1].tolist(), box_frame="world")
    return make_filter_params(d)


def flags_of_arrays(data: dict[str, Any], params: FilterParams) -> np.ndarray:
    """The edge's flags of a frame held as named arrays (a snapshot or a frame .npz)."""
    return compute_flags(
        data["depth_m"],
        data["amplitude"],
        data["K"],
        data.get("distortion"),
        data["T_world_camera"],
        params,
        saturated=data.get("saturated"),
    )


def load_file(path: str | Path | None) -> dict[str, Any]:
    """Read a TOML or JSON edge config file into a dict ({} for None)."""
    return load_config_file(path)


def build_edge_config(
    data: dict[str, Any] | None = None,
    filter_overrides: dict[str, Any] | None = None,
    **overrides: Any,
) -> EdgeConfig:
    """EdgeConfig from file data plus non-None CLI overrides (top level and filter)."""
    merged = dict(data or {})
    check_known_keys(EdgeConfig, merged, "edge config")
    filt = dict(merged.pop("filter", {}) or {})
    if not isinstance(filt, dict):
        raise ConfigError("edge config: 'filter' must be a table")
    filt.update({k: v for k, v in (filter_overrides or {}).items() if v is not None})
    merged.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return EdgeConfig(filter=make_filter_params(filt), **merged)
    except TypeError as exc:
        raise ConfigError(f"edge config: {exc}") from None
