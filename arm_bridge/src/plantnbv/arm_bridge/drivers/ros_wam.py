"""ROS ``wam_node`` adapter (placeholder with the documented contract; needs rospy)."""

from __future__ import annotations

from plantnbv.arm_bridge.arm import Arm, ArmReading
from plantnbv.arm_bridge.errors import ArmDriverError

INSTALL_HINT = (
    "rospy is not importable: source a ROS 1 installation with barrett-ros-pkg's wam_node "
    "(topics wam/joint_states, wam/jnt_pos_cmd), or run the bridge with --arm zenoh"
)


class RosWamArm(Arm):
    """Publishes setpoints on ``wam/jnt_pos_cmd`` and reads ``wam/joint_states`` (not implemented).

    Raises:
        ArmDriverError: at construction when ``rospy`` is missing, or at ``connect``.
    """

    kind = "ros"

    def __init__(self, **_kwargs) -> None:
        try:
            import rospy  # noqa: F401  (SDK imported only when this driver is chosen)
        except ImportError:
            raise ArmDriverError(INSTALL_HINT) from None

    def connect(self) -> None:
        raise ArmDriverError(
            "RosWamArm: the ROS glue is not implemented; see docs/arm_bridge.md §Driver contract"
        )

    def close(self) -> None:
        pass

    def state(self) -> ArmReading:
        raise ArmDriverError("RosWamArm is not connected")

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        raise ArmDriverError("RosWamArm is not connected")
