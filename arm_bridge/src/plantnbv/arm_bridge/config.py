"""Configuration of the arm bridge: one frozen dataclass per component, loaded from TOML/JSON.

File layout (every section optional, unknown keys rejected)::

    [node]        # BridgeNodeConfig: rates, start pose, fault handling
    state_rate_hz = 100.0
    start_q_rad = [0.0, 0.75, 0.0, 2.0, 0.0, 0.4, 0.0]
    [model]       # ArmModelConfig: T_flange_camera, T_world_base, joint limits
    [ik]          # IKConfig
    [trajectory]  # TrajectoryLimits: max_velocity_rad_s, max_acceleration_rad_s2, command_rate_hz
    [safety]      # SafetyConfig: workspace box, plant distance, goal timeout, allowed planners
    [sim]         # SimWAMConfig (also used by ``plantnbv-arm wam-sim``)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError
from plantnbv.arm_bridge.ik import IKConfig
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, N_JOINTS, ArmModelConfig
from plantnbv.arm_bridge.safety import SafetyConfig
from plantnbv.arm_bridge.sim_wam import SimWAMConfig
from plantnbv.arm_bridge.trajectory import TrajectoryLimits
from plantnbv.common.cli_util import build_config, config_to_dict, load_config_file


@dataclasses.dataclass(frozen=True)
class BridgeNodeConfig:
    """Node-level settings.

    Attributes:
        state_rate_hz: ArmState publication rate [Hz] (≥ 100).
        start_q_rad: start configuration of the simulated arm [rad].
        start_camera_pose: optional 4×4 ``T_world_camera`` start pose, solved by IK from
            ``start_q_rad`` (overrides it when given).
        auto_clear_fault: clear a fault automatically once the arm is at rest and nothing is
            streaming, and when a new goal arrives (simulation convenience; keep False on a
            real arm, where an operator clears faults with ``plantnbv-arm clear-fault``).
        joint_state_timeout_s: remote driver: state older than this counts as lost [s].
        ik_seed: seed of the IK restarts' random generator (reproducible runs).
        goal_tolerance_rad: a goal counts as reached when every measured joint is within this
            of the goal and the arm is at rest [rad].
        reach_timeout_s: a goal not reached this long after its trajectory ended is reported
            ``fault`` with reason ``timeout`` [s].
    """

    state_rate_hz: float = 100.0
    start_q_rad: tuple = DEFAULT_START_Q_RAD
    start_camera_pose: tuple | None = None
    auto_clear_fault: bool = True
    joint_state_timeout_s: float = 0.5
    ik_seed: int = 0
    goal_tolerance_rad: float = 1e-3
    reach_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if not (isinstance(self.state_rate_hz, int | float) and 100 <= self.state_rate_hz <= 1000):
            raise ArmConfigError(
                f"state_rate_hz must be in [100, 1000] Hz, got {self.state_rate_hz!r}"
            )
        q = np.asarray(self.start_q_rad, dtype=np.float64)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise ArmConfigError(
                f"start_q_rad must be {N_JOINTS} finite values, got {self.start_q_rad!r}"
            )
        object.__setattr__(self, "start_q_rad", tuple(q.tolist()))
        if self.start_camera_pose is not None:
            T = np.asarray(self.start_camera_pose, dtype=np.float64)
            if T.shape == (16,):
                T = T.reshape(4, 4)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ArmConfigError(
                    f"start_camera_pose must be a finite 4x4 matrix, got {self.start_camera_pose!r}"
                )
            object.__setattr__(self, "start_camera_pose", tuple(map(tuple, T.tolist())))
        for name in ("joint_state_timeout_s", "goal_tolerance_rad", "reach_timeout_s"):
            t = getattr(self, name)
            if not (isinstance(t, int | float) and math.isfinite(t) and t > 0):
                raise ArmConfigError(f"{name} must be a finite number > 0, got {t!r}")


@dataclasses.dataclass(frozen=True)
class ArmBridgeConfig:
    """Everything the bridge needs, one section per component."""

    node: BridgeNodeConfig = dataclasses.field(default_factory=BridgeNodeConfig)
    model: ArmModelConfig = dataclasses.field(default_factory=ArmModelConfig)
    ik: IKConfig = dataclasses.field(default_factory=IKConfig)
    trajectory: TrajectoryLimits = dataclasses.field(default_factory=TrajectoryLimits)
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)
    sim: SimWAMConfig = dataclasses.field(default_factory=SimWAMConfig)

    def as_dict(self) -> dict:
        """JSON-able dict (published in the node's status)."""
        return config_to_dict(self)


_SECTIONS = {
    "node": BridgeNodeConfig,
    "model": ArmModelConfig,
    "ik": IKConfig,
    "trajectory": TrajectoryLimits,
    "safety": SafetyConfig,
    "sim": SimWAMConfig,
}


def _tuplify(v):
    if isinstance(v, list):
        return tuple(_tuplify(x) for x in v)
    return v


def config_from_dict(data: dict, overrides: dict | None = None) -> ArmBridgeConfig:
    """Build an :class:`ArmBridgeConfig` from ``{section: {key: value}}`` plus overrides.

    Args:
        data: parsed file contents.
        overrides: ``{"section.key": value}`` applied on top (None values ignored).

    Raises:
        ConfigError: unknown sections/keys or invalid values.
    """
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ArmConfigError(f"unknown config sections {unknown}; known: {sorted(_SECTIONS)}")
    merged: dict[str, dict] = {k: dict(v or {}) for k, v in data.items()}
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        section, _, name = key.partition(".")
        if section not in _SECTIONS or not name:
            raise ArmConfigError(
                f"override {key!r} must be <section>.<key>, sections {sorted(_SECTIONS)}"
            )
        merged.setdefault(section, {})[name] = value
    parts = {}
    for section, cls in _SECTIONS.items():
        values = {k: _tuplify(v) for k, v in merged.get(section, {}).items()}
        parts[section] = build_config(cls, values)
    return ArmBridgeConfig(**parts)


def load_bridge_config(path: str | None, overrides: dict | None = None) -> ArmBridgeConfig:
    """Load a TOML/JSON config file (None: defaults) and apply overrides."""
    return config_from_dict(load_config_file(path), overrides)
