"""The arm interface every driver implements, and the registry that picks a driver by name.

Drivers register themselves with :data:`ARMS` (``@ARMS.register("sim")``) in their own modules;
this module only declares where each built-in kind lives, so that it imports no driver:

* ``sim`` — :class:`~plantnbv.arm_bridge.sim_wam.SimWAM` in-process (the default, used by the demo);
* ``zenoh`` — :class:`~plantnbv.arm_bridge.zenoh_arm.ZenohArm`: streams ``JointCommand`` to a
  separate driver process (``plantnbv-arm wam-sim`` or a real WAM PC) and reads its ``JointState``;
* ``ros2`` — :class:`~plantnbv.arm_bridge.drivers.ros2.Ros2Arm`: a ros2_control
  ``joint_trajectory_controller`` over rmw_zenoh (docs/ros2.md).

Contract every driver keeps (docs/arm_bridge.md, "Driver contract"): ``command(q, dq)`` takes
streamed position setpoints (with feed-forward velocity) that already passed the bridge's limits;
the driver enforces its own rate limits too, and stops the arm (status ``fault``) when setpoints
stop arriving for more than its heartbeat timeout (0.3 s) while a motion is active.
"""

from __future__ import annotations

import abc
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from plantnbv.arm_bridge.errors import ArmDriverError
from plantnbv.common.messages import ArmStatus
from plantnbv.common.registry import Registry


@dataclasses.dataclass(frozen=True)
class ArmReading:
    """One state sample of an arm driver.

    Attributes:
        q_rad: (7,) joint positions [rad].
        dq_rad_s: (7,) joint velocities [rad/s].
        status: the driver's :class:`ArmStatus`.
        message: fault reason or note.
        stamp_ns: time of the sample [ns].
        goal_seq: goal seq of the last setpoint received (-1: none).
    """

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    status: ArmStatus
    message: str
    stamp_ns: int
    goal_seq: int = -1


@dataclasses.dataclass(frozen=True)
class DriverContext:
    """What the bridge hands a driver factory (:meth:`Arm.from_context`).

    Attributes:
        config: the bridge configuration (``ArmBridgeConfig``).
        q0_rad: the start configuration (simulated arms start there) [rad].
        lower_rad, upper_rad: joint limits of the model [rad].
        session: the bridge's open Zenoh session (drivers reached over Zenoh).
        keys: the cell's key expressions.
        on_bad_message: ``(key, error)`` callback for undecodable driver messages.
        options: driver-specific options from the command line (``--arm ros2``: ``controller``,
            ``joint_states_topic``), passed to the driver as keywords.
    """

    config: Any
    q0_rad: np.ndarray
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    session: Any = None
    keys: Any = None
    on_bad_message: Callable[[str, Exception], None] | None = None
    options: dict[str, Any] = dataclasses.field(default_factory=dict)


def check_setpoint(q_rad, dq_rad_s, lower_rad, upper_rad, max_velocity_rad_s: float):
    """A driver's own check of one setpoint: shape (7,), finite, within limits and speed.

    Returns:
        (q, dq) as float64 arrays.

    Raises:
        ArmDriverError: naming what is wrong.
    """
    q = np.asarray(q_rad, dtype=np.float64)
    dq = np.asarray(dq_rad_s, dtype=np.float64)
    n = len(lower_rad)
    if q.shape != (n,) or dq.shape != (n,):
        raise ArmDriverError(f"setpoint must be 2x{n} values, got {q.shape}/{dq.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
        raise ArmDriverError("setpoint has non-finite values")
    if np.any(q < np.asarray(lower_rad) - 1e-6) or np.any(q > np.asarray(upper_rad) + 1e-6):
        raise ArmDriverError(f"setpoint {np.round(q, 4).tolist()} is outside the joint limits")
    if np.any(np.abs(dq) > max_velocity_rad_s + 1e-9):
        raise ArmDriverError(
            f"setpoint velocity {np.round(dq, 3).tolist()} exceeds {max_velocity_rad_s} rad/s"
        )
    return q, dq


class Arm(abc.ABC):
    """A 7-DoF arm that takes streamed joint setpoints."""

    kind: str = "abstract"

    @classmethod
    @abc.abstractmethod
    def from_context(cls, ctx: DriverContext) -> Arm:
        """Construct the driver from the bridge's context (the registry's factory)."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection / start the driver. Idempotent."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop streaming, hold the arm, release the connection. Idempotent."""

    @abc.abstractmethod
    def state(self) -> ArmReading:
        """The latest state sample.

        Raises:
            ArmDriverError: not connected or no state received yet.
        """

    @abc.abstractmethod
    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        """Stream one joint setpoint (position + feed-forward velocity); also the heartbeat."""

    @abc.abstractmethod
    def clear_fault(self) -> str:
        """Acknowledge a latched fault so that new motions are accepted.

        Returns:
            What was done, for people ("fault cleared", "no fault").

        Raises:
            ArmDriverError: the fault could not be cleared (the driver did not answer, ...).
        """

    def wait_for_state(self, timeout_s: float, poll_s: float = 0.01) -> ArmReading:
        """Block until the driver has a first state.

        Raises:
            ArmDriverError: none within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.state()
            except ArmDriverError:
                if time.monotonic() >= deadline:
                    raise
            time.sleep(poll_s)

    def __enter__(self) -> Arm:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


ARMS: Registry[Arm] = Registry("arm")
ARMS.declare("sim", "plantnbv.arm_bridge.sim_wam")
ARMS.declare("zenoh", "plantnbv.arm_bridge.zenoh_arm")
ARMS.declare("ros2", "plantnbv.arm_bridge.drivers.ros2")


def make_arm(kind: str, ctx: DriverContext) -> Arm:
    """The driver registered as ``kind``, built from ``ctx``.

    Raises:
        RegistryError: unknown kind (a ``ConfigError``; the message lists the known kinds).
    """
    return ARMS.get(kind).from_context(ctx)
