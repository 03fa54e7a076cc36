"""Errors of the closed loop, the demo, the evaluation and the monitoring rounds."""

from __future__ import annotations

from plantnbv.common.errors import PlantNBVError


class LoopError(PlantNBVError):
    """Base of the system layer's errors (loop, strategies, evaluation, rounds, demo)."""


class LoopConfigError(LoopError):
    """A loop, strategy or evaluation setting is invalid; the text names it and the range."""


class ComponentMissingError(LoopError):
    """A component the loop needs (simulator, planner, arm bridge, a console script) is absent."""


class DemoError(LoopError):
    """The demo could not run (a process failed to start, died, or timed out)."""
