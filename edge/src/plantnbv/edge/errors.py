"""Errors of the edge package: one hierarchy under :class:`EdgeError`."""

from __future__ import annotations

from plantnbv.common.errors import PlantNBVError


class EdgeError(PlantNBVError):
    """Base class of every error raised by ``plantnbv.edge``."""


class InputError(EdgeError):
    """An input array or parameter has the wrong shape, dtype or value; the text names it."""


class CameraError(EdgeError):
    """A camera source could not connect, read, or was used in the wrong state."""


class CameraTimeoutError(CameraError):
    """No frame arrived within the read timeout."""


class EndOfStreamError(CameraError):
    """A finite source (a replayed recording) has no more frames."""


class MissingDependencyError(EdgeError):
    """An optional dependency (the simulator extra, a vendor SDK) is not installed."""
