"""libbarrett adapter (placeholder with the documented contract; needs the WAM PC's SDK)."""

from __future__ import annotations

from plantnbv.arm_bridge.arm import Arm, ArmReading
from plantnbv.arm_bridge.errors import ArmDriverError

INSTALL_HINT = (
    "the libbarrett Python bindings are not installed: build libbarrett "
    "(https://git.barrett.com/software/libbarrett) with -DWITH_PYTHON=ON on the WAM PC, or run "
    "the bridge with --arm zenoh against a driver process on the WAM PC"
)


class LibbarrettArm(Arm):
    """Streams setpoints into libbarrett's ``trackReferenceSignal`` (not implemented here).

    Raises:
        ArmDriverError: at construction when the ``barrett`` module is missing (the message says
            what to install), or at ``connect`` because the streaming glue is not written yet.
    """

    kind = "libbarrett"

    def __init__(self, **_kwargs) -> None:
        try:
            import barrett  # noqa: F401  (SDK imported only when this driver is chosen)
        except ImportError:
            raise ArmDriverError(INSTALL_HINT) from None

    def connect(self) -> None:
        raise ArmDriverError(
            "LibbarrettArm: the streaming glue is not implemented; see docs/arm_bridge.md "
            "§Driver contract"
        )

    def close(self) -> None:
        pass

    def state(self) -> ArmReading:
        raise ArmDriverError("LibbarrettArm is not connected")

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        raise ArmDriverError("LibbarrettArm is not connected")
