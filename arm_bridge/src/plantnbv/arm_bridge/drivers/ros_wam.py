"""ROS ``wam_node`` adapter (placeholder with the documented contract; needs rospy)."""

from __future__ import annotations

from plantnbv.arm_bridge.drivers.sdk_adapter import SdkAdapterArm

INSTALL_HINT = (
    "rospy is not importable: source a ROS 1 installation with barrett-ros-pkg's wam_node "
    "(topics wam/joint_states, wam/jnt_pos_cmd), or run the bridge with --arm zenoh"
)


class RosWamArm(SdkAdapterArm):
    """Publishes setpoints on ``wam/jnt_pos_cmd`` and reads ``wam/joint_states`` (not implemented)."""

    kind = "ros"
    sdk_module = "rospy"
    install_hint = INSTALL_HINT
    glue = "the ROS glue"
