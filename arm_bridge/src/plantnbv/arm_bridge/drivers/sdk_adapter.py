"""The common shape of a real-arm adapter whose vendor SDK is imported only when chosen."""

from __future__ import annotations

import importlib

from plantnbv.arm_bridge.arm import Arm, ArmReading
from plantnbv.arm_bridge.errors import ArmDriverError


class SdkAdapterArm(Arm):
    """Imports ``sdk_module`` at construction; the streaming glue is the documented contract.

    Subclasses set ``kind``, ``sdk_module``, ``install_hint`` and ``glue`` (what is missing).

    Raises:
        ArmDriverError: at construction when the SDK is missing (the message says what to
            install), or at ``connect`` because the streaming glue is not written yet.
    """

    sdk_module = ""
    install_hint = ""
    glue = "the streaming glue"

    def __init__(self, **_kwargs) -> None:
        try:
            importlib.import_module(self.sdk_module)
        except ImportError:
            raise ArmDriverError(self.install_hint) from None

    def connect(self) -> None:
        raise ArmDriverError(
            f"{type(self).__name__}: {self.glue} is not implemented; see docs/arm_bridge.md "
            "§Driver contract"
        )

    def close(self) -> None:
        pass

    def state(self) -> ArmReading:
        raise ArmDriverError(f"{type(self).__name__} is not connected")

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        raise ArmDriverError(f"{type(self).__name__} is not connected")
