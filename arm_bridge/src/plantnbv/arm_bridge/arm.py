"""The arm interface: one ABC, a simulated WAM, and a factory that picks a driver by name.

Drivers (``make_arm(kind)``):

* ``sim`` — :class:`~plantnbv.arm_bridge.sim_wam.SimWAM` in-process (the default, used by the demo);
* ``zenoh`` — :class:`~plantnbv.arm_bridge.zenoh_arm.ZenohArm`: streams ``JointCommand`` to a
  separate driver process (``plantnbv-arm wam-sim`` or a real WAM PC) and reads its ``JointState``;
* ``libbarrett`` / ``ros`` — adapters for a real WAM (:mod:`plantnbv.arm_bridge.drivers`); their
  SDKs are imported only when chosen;
* ``ros2`` — :class:`~plantnbv.arm_bridge.drivers.ros2.Ros2Arm`: a ros2_control
  ``joint_trajectory_controller`` over rmw_zenoh (docs/ros2.md).

Contract every driver keeps (docs/arm_bridge.md §Driver contract): ``command(q, dq)`` takes streamed
position setpoints (with feed-forward velocity) that already passed the bridge's limits; the driver
enforces its own rate limits too, and stops the arm (status ``fault``) when setpoints stop arriving
for more than ``heartbeat_timeout_s`` (0.3 s) while a motion is active.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from plantnbv.arm_bridge.errors import ArmConfigError, ArmDriverError


@dataclasses.dataclass(frozen=True)
class ArmReading:
    """One state sample of an arm driver.

    Attributes:
        q_rad: (7,) joint positions [rad].
        dq_rad_s: (7,) joint velocities [rad/s].
        status: ``idle``, ``moving``, ``reached`` or ``fault``.
        message: fault reason or note.
        stamp_ns: time of the sample [ns].
        goal_seq: goal seq of the last setpoint received (-1: none).
    """

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    status: str
    message: str
    stamp_ns: int
    goal_seq: int = -1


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

    def clear_fault(self) -> None:  # noqa: B027 - optional in drivers
        """Acknowledge a fault so that new motions are accepted (no-op by default)."""

    def __enter__(self) -> Arm:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


ARM_KINDS = ("sim", "zenoh", "libbarrett", "ros", "ros2")


def make_arm(kind: str, **kwargs) -> Arm:
    """Create a driver by name; vendor SDKs are imported only in their branch.

    Args:
        kind: one of ``sim``, ``zenoh``, ``libbarrett``, ``ros``, ``ros2``.
        **kwargs: passed to the driver's constructor.

    Raises:
        ArmConfigError: unknown kind.
        ArmDriverError: the driver's SDK is missing (the message says what to install).
    """
    if kind == "sim":
        from plantnbv.arm_bridge.sim_wam import SimWAM

        return SimWAM(**kwargs)
    if kind == "zenoh":
        from plantnbv.arm_bridge.zenoh_arm import ZenohArm

        return ZenohArm(**kwargs)
    if kind == "libbarrett":
        from plantnbv.arm_bridge.drivers.libbarrett import LibbarrettArm

        return LibbarrettArm(**kwargs)
    if kind == "ros":
        from plantnbv.arm_bridge.drivers.ros_wam import RosWamArm

        return RosWamArm(**kwargs)
    if kind == "ros2":
        from plantnbv.arm_bridge.drivers.ros2 import Ros2Arm

        return Ros2Arm(**kwargs)
    raise ArmConfigError(f"arm kind {kind!r} is not one of {list(ARM_KINDS)}")
