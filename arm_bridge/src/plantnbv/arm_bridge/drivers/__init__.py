"""Drivers for real arms, one module each; each registers its class with
:data:`plantnbv.arm_bridge.arm.ARMS` and implements :class:`plantnbv.arm_bridge.arm.Arm`
(docs/arm_bridge.md, "Driver contract")."""
