"""Adapters for a real Barrett WAM. Each imports its SDK only when constructed.

The contract (docs/arm_bridge.md §Driver contract) is :class:`plantnbv.arm_bridge.arm.Arm`:

* ``connect()`` — open the SDK / node, check the arm is active (shift-activate done on the
  pendant), read the first joint state; raise ``ArmDriverError`` otherwise.
* ``command(q, dq, goal_seq)`` — one streamed setpoint, already inside the bridge's limits; pass it
  to the arm's position controller with the driver's own rate limiting (libbarrett:
  ``systems::Ramp`` / ``RateLimiter`` into ``wam.trackReferenceSignal``; ROS ``wam_node``: the
  ``jnt_pos_cmd`` topic, which ``wam_node`` rate-limits and drops after ~0.3 s without messages).
* ``state()`` — latest q, dq and status (``fault`` when the safety module reports one).
* ``close()`` — stop streaming; the arm holds position (``wam.idle()`` / ``hold_joint_pos``).

A driver that can only do whole moves (libbarrett ``wam.moveTo(q, vel, acc)``) may implement
``command`` by forwarding the final setpoint of a trajectory; streaming is preferred because it
gives the heartbeat.
"""
