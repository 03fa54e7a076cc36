"""The root of plantnbv's error hierarchy.

Every package derives its own base error from :class:`PlantNBVError`, so a caller can catch
everything plantnbv raises with one ``except`` while each package keeps its own types.
"""

from __future__ import annotations


class PlantNBVError(Exception):
    """Base class of every error raised by plantnbv code."""


class MessageError(PlantNBVError):
    """A message could not be encoded or decoded; the text names the offending field."""


class ConfigError(PlantNBVError):
    """A configuration value or file is invalid; the text names the key and what was expected."""


class GeometryError(PlantNBVError):
    """Camera intrinsics or poses that cannot be used (singular K, non-rigid pose, ...)."""
