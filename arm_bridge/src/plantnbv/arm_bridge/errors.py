"""The arm bridge's error hierarchy.

Every error raised by :mod:`plantnbv.arm_bridge` derives from :class:`ArmBridgeError`, itself a
:class:`plantnbv.common.errors.PlantNBVError`, so callers catch one type per package.
"""

from __future__ import annotations

from plantnbv.common.errors import ConfigError, PlantNBVError


class ArmBridgeError(PlantNBVError):
    """Base class of every error raised by the arm bridge."""


class ArmConfigError(ArmBridgeError, ConfigError):
    """An arm-bridge configuration value is invalid; the text names the key and what was expected."""


class KinematicsError(ArmBridgeError):
    """Bad input to forward kinematics or the model (wrong shape, non-finite joint values, ...)."""


class IKError(ArmBridgeError):
    """Inverse kinematics found no configuration within tolerance and time budget.

    Attributes:
        position_error_m: best position residual reached [m].
        rotation_error_rad: best rotation residual reached [rad].
        q_best: the configuration with the smallest residual (7,) [rad].
        attempts: number of starts tried (seed + random restarts).
    """

    def __init__(
        self,
        message: str,
        position_error_m: float = float("nan"),
        rotation_error_rad: float = float("nan"),
        q_best=None,
        attempts: int = 0,
    ) -> None:
        super().__init__(message)
        self.position_error_m = float(position_error_m)
        self.rotation_error_rad = float(rotation_error_rad)
        self.q_best = q_best
        self.attempts = int(attempts)


class TrajectoryError(ArmBridgeError):
    """A trajectory cannot be planned (non-finite input, limits that are not positive, ...)."""


class SafetyError(ArmBridgeError):
    """A goal, pose or path violates a safety rule; ``reason`` is a short machine-readable code.

    Reason codes: ``non_finite``, ``stale``, ``unknown_sender``, ``workspace``, ``plant_distance``,
    ``joint_limits``, ``velocity_limits``, ``acceleration_limits``, ``unreachable``, ``bad_goal``.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.detail = message


class ArmDriverError(ArmBridgeError):
    """An arm driver failed: not connected, SDK missing, the arm reports a fault, ..."""
