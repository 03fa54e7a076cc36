"""The planner's error hierarchy: everything it raises derives from :class:`PlannerError`."""

from __future__ import annotations

from plantnbv.common.errors import ConfigError, PlantNBVError


class PlannerError(PlantNBVError):
    """Base class of every error raised by :mod:`plantnbv.planner`."""


class PlannerInputError(PlannerError):
    """A frame or array handed to the planner cannot be used (wrong shape, dtype, pose ...)."""


class PlannerConfigError(PlannerError, ConfigError):
    """A planner parameter is out of range; the text names the key, the value and the range."""
