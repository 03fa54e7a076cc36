"""The arm bridge's error hierarchy.

Every error raised by :mod:`plantnbv.arm_bridge` derives from :class:`ArmBridgeError`, itself a
:class:`plantnbv.common.errors.PlantNBVError`, so callers catch one type per package.
"""

from __future__ import annotations

from plantnbv.common.errors import ConfigError, PlantNBVError
from plantnbv.common.messages import ReasonCode


class ArmBridgeError(PlantNBVError):
    """Base class of every error raised by the arm bridge.

    Attributes:
        code: the typed cause (:class:`~plantnbv.common.messages.ReasonCode`) a refusal built from
            this error carries on the wire; ``error`` unless a subclass knows better.
        detail: what was wrong, for people (the message without the code).
    """

    code: ReasonCode = ReasonCode.ERROR

    @property
    def detail(self) -> str:
        return str(self)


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
        iterations: damped least-squares iterations spent over all starts.
    """

    code = ReasonCode.UNREACHABLE

    def __init__(
        self,
        message: str,
        position_error_m: float = float("nan"),
        rotation_error_rad: float = float("nan"),
        q_best=None,
        attempts: int = 0,
        iterations: int = 0,
    ) -> None:
        super().__init__(message)
        self.position_error_m = float(position_error_m)
        self.rotation_error_rad = float(rotation_error_rad)
        self.q_best = q_best
        self.attempts = int(attempts)
        self.iterations = int(iterations)


class TrajectoryError(ArmBridgeError):
    """A trajectory cannot be planned (non-finite input, limits that are not positive, ...)."""


class SafetyError(ArmBridgeError):
    """A goal, pose or path violates a safety rule.

    Args:
        code: the rule that refused it (a :class:`ReasonCode` or its value).
        message: what was wrong, for people.

    Attributes:
        code: the :class:`ReasonCode`; ``reason`` is the same value (older name).
        detail: ``message`` without the code.
    """

    def __init__(self, code: ReasonCode | str, message: str) -> None:
        self.code = ReasonCode(code)
        self._detail = message
        super().__init__(f"{self.code.value}: {message}")

    @property
    def detail(self) -> str:
        return self._detail

    @property
    def reason(self) -> ReasonCode:
        """The same as :attr:`code` (a ``StrEnum``, so it compares equal to its string value)."""
        return self.code


class ArmDriverError(ArmBridgeError):
    """An arm driver failed: not connected, the arm reports a fault, a setpoint was refused, ..."""

    code = ReasonCode.FAULT
