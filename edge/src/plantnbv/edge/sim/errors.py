"""Errors of the simulator, under the edge package's :class:`~plantnbv.edge.errors.EdgeError`."""

from __future__ import annotations

from plantnbv.edge.errors import EdgeError


class SimError(EdgeError):
    """Base class of every error raised by ``plantnbv.edge.sim``."""


class CameraModelError(SimError):
    """A camera model field or file is invalid; the text names the field and what was expected."""


class SceneError(SimError):
    """A scene name, parameter or file is invalid; the text names it and what was expected."""
