"""Errors of the deployment layer."""

from __future__ import annotations

from plantnbv.common.errors import PlantNBVError


class DeployError(PlantNBVError):
    """A launch file, role or process specification is invalid, or a child cannot start."""
