"""Every Zenoh key expression of plantnbv, built in one place (docs/wire.md).

Keys carry a *cell* prefix so several robots can share one Zenoh network:
``plantnbv/<cell>/<area>/<topic>``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from plantnbv.common.errors import ConfigError

ROOT = "plantnbv"
_SEGMENT = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_segment(value: str, what: str) -> str:
    """Validate one key segment (cell or node name): letters, digits, ``_`` and ``-`` only."""
    if not isinstance(value, str) or not _SEGMENT.match(value):
        raise ConfigError(f"{what} {value!r} must be a non-empty key segment of [A-Za-z0-9_-]")
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of one cell."""

    cell: str = "default"

    def __post_init__(self) -> None:
        check_segment(self.cell, "cell")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.cell}"

    @property
    def frame(self) -> str:
        """Filtered ToF frames (Frame), edge → planner, recorder."""
        return f"{self.prefix}/camera/frame"

    @property
    def segmentation(self) -> str:
        """Planner segmentation per planned frame (Segmentation)."""
        return f"{self.prefix}/planner/segmentation"

    @property
    def goal(self) -> str:
        """Next-best-view goals (NBVGoal), planner → arm bridge."""
        return f"{self.prefix}/planner/goal"

    @property
    def arm_command(self) -> str:
        """Streamed joint setpoints (JointCommand), arm bridge → arm driver."""
        return f"{self.prefix}/arm/command"

    @property
    def arm_trajectory(self) -> str:
        """Planned trajectories (JointTrajectory), arm bridge → recorder/viewers."""
        return f"{self.prefix}/arm/trajectory"

    @property
    def arm_state(self) -> str:
        """Arm state with the camera pose (ArmState), arm bridge → edge, planner."""
        return f"{self.prefix}/arm/state"

    @property
    def joint_state(self) -> str:
        """Raw joint state (JointState), arm driver → arm bridge."""
        return f"{self.prefix}/arm/joint_state"

    @property
    def reachable(self) -> str:
        """Queryable: ReachabilityQuery → ReachabilityReply, served by the arm bridge."""
        return f"{self.prefix}/arm/reachable"

    @property
    def arm_clear_fault(self) -> str:
        """Queryable: an operator clears the arm's latched fault (reply: Status), arm bridge."""
        return f"{self.prefix}/arm/clear_fault"

    @property
    def driver_clear_fault(self) -> str:
        """Queryable: the arm bridge clears a remote driver's latched fault (reply: Status)."""
        return f"{self.prefix}/arm/driver/clear_fault"

    def status(self, node: str) -> str:
        """Status (Status) of one node."""
        return f"{self.prefix}/{check_segment(node, 'node')}/status"

    def alive(self, node: str) -> str:
        """Liveliness token of one node."""
        return f"{self.prefix}/alive/{check_segment(node, 'node')}"

    @property
    def all_status(self) -> str:
        return f"{self.prefix}/*/status"

    @property
    def all_alive(self) -> str:
        return f"{self.prefix}/alive/*"

    @property
    def all(self) -> str:
        """Everything of this cell."""
        return f"{self.prefix}/**"


ALL_CELLS = f"{ROOT}/**"


def cell_of(key: str) -> str | None:
    """The cell of a plantnbv key, or None if the key is not ``plantnbv/<cell>/...``."""
    parts = str(key).split("/")
    if len(parts) >= 3 and parts[0] == ROOT:
        return parts[1]
    return None


def remap_cell(key: str, cell: str) -> str:
    """The same key in another cell (replay ``--remap``)."""
    check_segment(cell, "cell")
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ConfigError(f"key {key!r} is not of the form plantnbv/<cell>/...")
    parts[1] = cell
    return "/".join(parts)


def is_wildcard(key_expr: str) -> bool:
    """True if ``key_expr`` holds a Zenoh wildcard (``*``, ``**`` or ``$*``)."""
    return "*" in key_expr


def from_exact_put(sample_key: str, subscribed: str) -> bool:
    """Whether a sample on a subscription is one put on exactly its key.

    A subscriber of an exact key (``plantnbv/c/planner/goal``) also receives puts on any key
    expression that intersects it (``plantnbv/**``, ``plantnbv/c/planner/goa$*``). The nodes'
    own publishers always put on exact keys, so on an exact subscription anything else is an
    intruder's or a mistake; wildcard subscriptions (a recorder's ``plantnbv/**``) take all.
    """
    return is_wildcard(subscribed) or sample_key == subscribed
