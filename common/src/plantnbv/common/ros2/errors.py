"""Errors of the ROS 2 layer (:mod:`plantnbv.common.ros2`)."""

from __future__ import annotations

from plantnbv.common.errors import PlantNBVError


class Ros2Error(PlantNBVError):
    """A ROS 2 name, message or wire sample that cannot be used; the text says which and why."""
