"""ROS 2 arm driver (``--arm ros2``): a ros2_control ``joint_trajectory_controller`` over rmw_zenoh.

The bridge's streamed setpoints become one-point ``trajectory_msgs/JointTrajectory`` messages on
the controller's ``~/joint_trajectory`` topic (``<controller>/joint_trajectory``): each point is the
setpoint extrapolated by ``lookahead_s`` with its feed-forward velocity, due ``lookahead_s`` after
receipt, so that the controller's spline tracks the stream. ``sensor_msgs/JointState`` on
``/joint_states`` gives the measured state (joints picked by name, any order, extra joints
ignored).

Safety, as for the simulated WAM (docs/arm_bridge.md, "Driver contract"): setpoints outside the
joint limits, above the velocity limit or non-finite are refused; when setpoints stop for more
than ``heartbeat_timeout_s`` while a motion is active, the driver sends a braking trajectory (one
point at rest where a constant deceleration of ``max_acceleration_rad_s2`` from the measured
velocity ends, an ordinary message every controller executes) and latches ``fault`` until
:meth:`clear_fault`; a
``/joint_states`` stream silent for ``state_timeout_s`` reads as ``fault`` too.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from plantnbv.arm_bridge.arm import ARMS, Arm, ArmReading, DriverContext, check_setpoint
from plantnbv.arm_bridge.errors import ArmConfigError, ArmDriverError
from plantnbv.arm_bridge.model import JOINT_NAMES, N_JOINTS, WAM7_LOWER_RAD, WAM7_UPPER_RAD
from plantnbv.common.messages import ArmStatus
from plantnbv.common.rate import Worker
from plantnbv.common.ros2 import convert as cv
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2 import wire
from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.timeutil import now_ns

DEFAULT_CONTROLLER = "/joint_trajectory_controller"
DEFAULT_JOINT_STATES = "/joint_states"


@ARMS.register("ros2")
class Ros2Arm(Arm):
    """A ros2_control arm reached over rmw_zenoh (see the module docstring).

    Args:
        session: an open ``zenoh.Session`` on the ROS 2 network (kept open on close).
        controller: the controller's node name (absolute), e.g. ``/joint_trajectory_controller``.
        joint_states_topic: the ``sensor_msgs/JointState`` topic.
        joint_names: the controller's names of the 7 WAM joints, in plantnbv's joint order.
        lower_rad, upper_rad: joint limits [rad].
        max_velocity_rad_s: setpoint velocity limit [rad/s].
        max_acceleration_rad_s2: deceleration of the stop on a lost heartbeat [rad/s²].
        heartbeat_timeout_s: stop and fault after this long without setpoints during motion [s].
        state_timeout_s: a joint state older than this reads as ``fault`` [s].
        lookahead_s: how far ahead each streamed point is due [s].
        reach_tolerance_rad: |q − setpoint| below which a motion counts as reached [rad].
        still_velocity_rad_s: |dq| below which the arm counts as still [rad/s].
        domain: ROS domain (None: ``$ROS_DOMAIN_ID``, else 0).
    """

    def __init__(
        self,
        session,
        controller: str = DEFAULT_CONTROLLER,
        joint_states_topic: str = DEFAULT_JOINT_STATES,
        joint_names=JOINT_NAMES,
        lower_rad=WAM7_LOWER_RAD,
        upper_rad=WAM7_UPPER_RAD,
        max_velocity_rad_s: float = 1.5,
        max_acceleration_rad_s2: float = 10.0,
        heartbeat_timeout_s: float = 0.3,
        state_timeout_s: float = 0.5,
        lookahead_s: float = 0.05,
        reach_tolerance_rad: float = 1e-3,
        still_velocity_rad_s: float = 1e-2,
        domain: int | None = None,
    ) -> None:
        try:
            self.trajectory_topic = wire.check_topic(f"{controller.rstrip('/')}/joint_trajectory")
            self.joint_states_topic = wire.check_topic(joint_states_topic)
            self.domain = wire.domain_id(domain)
        except Ros2Error as exc:
            raise ArmConfigError(str(exc)) from None
        self.joint_names = tuple(joint_names)
        if len(self.joint_names) != N_JOINTS:
            raise ArmConfigError(f"joint_names needs {N_JOINTS} names, got {self.joint_names}")
        for name, v in (
            ("max_velocity_rad_s", max_velocity_rad_s),
            ("max_acceleration_rad_s2", max_acceleration_rad_s2),
            ("heartbeat_timeout_s", heartbeat_timeout_s),
            ("state_timeout_s", state_timeout_s),
            ("lookahead_s", lookahead_s),
        ):
            if not (np.isfinite(v) and v > 0):
                raise ArmConfigError(f"{name} must be > 0, got {v!r}")
        self.session = session
        self.lower = np.asarray(lower_rad, dtype=np.float64)
        self.upper = np.asarray(upper_rad, dtype=np.float64)
        self.max_velocity_rad_s = float(max_velocity_rad_s)
        self.max_acceleration_rad_s2 = float(max_acceleration_rad_s2)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.state_timeout_s = float(state_timeout_s)
        self.lookahead_s = float(lookahead_s)
        self.reach_tolerance_rad = float(reach_tolerance_rad)
        self.still_velocity_rad_s = float(still_velocity_rad_s)
        self._lock = threading.Lock()
        self._node = None
        self._pub = None
        self._q: np.ndarray | None = None
        self._dq = np.zeros(N_JOINTS)
        self._state_mono = 0.0
        self._state_ns = 0
        self._sp_q: np.ndarray | None = None
        self._sp_dq = np.zeros(N_JOINTS)
        self._sp_mono = 0.0
        self._goal_seq = -1
        self._fault = ""
        self._watchdog = Worker(self._watch, "ros2-arm-watchdog")
        self.counters = {"setpoints": 0, "stops": 0, "joint_states": 0, "bad_joint_states": 0}

    @classmethod
    def from_context(cls, ctx: DriverContext) -> Ros2Arm:
        """A driver on the bridge's session, with the model's joint limits, the simulated WAM's
        velocity, acceleration and heartbeat limits, and ``ctx.options`` (``controller``,
        ``joint_states_topic``, ...) as keywords."""
        sim = ctx.config.sim
        return cls(
            ctx.session,
            lower_rad=ctx.lower_rad,
            upper_rad=ctx.upper_rad,
            max_velocity_rad_s=sim.max_velocity_rad_s,
            max_acceleration_rad_s2=sim.max_acceleration_rad_s2,
            heartbeat_timeout_s=sim.heartbeat_timeout_s,
            state_timeout_s=ctx.config.node.joint_state_timeout_s,
            **ctx.options,
        )

    # --- connection ------------------------------------------------------------------------------

    def connect(self) -> None:
        from plantnbv.common.ros2.participant import Ros2Node

        if self._node is not None:
            return
        self._node = Ros2Node(self.session, "plantnbv_arm_bridge", "/", self.domain)
        self._pub = self._node.publisher(self.trajectory_topic, rt.JOINT_TRAJECTORY)
        self._node.subscribe(self.joint_states_topic, rt.JOINT_STATE, self._on_joint_state)
        self._watchdog.start()

    def close(self) -> None:
        self._watchdog.stop()
        if self._node is not None:
            if self._active():
                self._send_stop()
            self._node.close()
            self._node = self._pub = None

    # --- joint states ----------------------------------------------------------------------------

    def _on_joint_state(self, msg, _att) -> None:
        names = list(msg.name)
        try:
            idx = [names.index(n) for n in self.joint_names]
        except ValueError:
            self.counters["bad_joint_states"] += 1
            return  # another arm's joints (several controllers may share /joint_states)
        pos = np.asarray(msg.position, dtype=np.float64)
        vel = np.asarray(msg.velocity, dtype=np.float64)
        q = pos[idx]
        dq = vel[idx] if vel.size == pos.size else np.zeros(N_JOINTS)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            self.counters["bad_joint_states"] += 1
            return
        with self._lock:
            self._q, self._dq = q, dq
            self._state_mono = time.monotonic()
            self._state_ns = cv.stamp_ns(msg.header.stamp) or now_ns()
            self.counters["joint_states"] += 1

    def _active(self) -> bool:
        with self._lock:
            if self._sp_q is None or self._q is None or self._fault:
                return False
            return bool(
                np.any(self._sp_dq != 0.0)
                or np.max(np.abs(self._sp_q - self._q)) > self.reach_tolerance_rad
                or np.max(np.abs(self._dq)) > self.still_velocity_rad_s
            )

    def state(self) -> ArmReading:
        with self._lock:
            q, dq, t, ns = self._q, self._dq, self._state_mono, self._state_ns
            sp_q, sp_dq, fault, goal = self._sp_q, self._sp_dq, self._fault, self._goal_seq
        if q is None:
            raise ArmDriverError(
                f"no sensor_msgs/JointState with joints {list(self.joint_names)} on "
                f"{self.joint_states_topic}: is the ROS 2 controller running and connected?"
            )
        age = time.monotonic() - t
        status: ArmStatus
        if fault:
            status, message = ArmStatus.FAULT, fault
        elif age > self.state_timeout_s:
            status, message = ArmStatus.FAULT, f"{self.joint_states_topic} silent for {age:.2f} s"
        elif sp_q is None:
            status, message = ArmStatus.IDLE, ""
        else:
            err = float(np.max(np.abs(sp_q - q)))
            still = float(np.max(np.abs(dq))) <= self.still_velocity_rad_s
            reached = err <= self.reach_tolerance_rad and still and not np.any(sp_dq)
            status, message = (ArmStatus.REACHED if reached else ArmStatus.MOVING), ""
        return ArmReading(q.copy(), dq.copy(), status, message, ns, goal)

    # --- setpoints -------------------------------------------------------------------------------

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        q, dq = check_setpoint(q_rad, dq_rad_s, self.lower, self.upper, self.max_velocity_rad_s)
        if self._pub is None:
            raise ArmDriverError("Ros2Arm.command before connect()")
        with self._lock:
            if self._fault:
                raise ArmDriverError(f"arm is in fault ({self._fault}); clear_fault() first")
            self._sp_q, self._sp_dq = q.copy(), dq.copy()
            self._sp_mono = time.monotonic()
            self._goal_seq = int(goal_seq)
        ahead = np.clip(q + dq * self.lookahead_s, self.lower, self.upper)
        msg = rt.make(
            rt.JOINT_TRAJECTORY,
            header=cv.header(0, ""),  # stamp 0: start now (the controller's clock)
            joint_names=list(self.joint_names),
            points=[cv.trajectory_point(ahead, dq, self.lookahead_s)],
        )
        self._pub.publish(msg)
        self.counters["setpoints"] += 1

    def _send_stop(self) -> None:
        """Brake to rest: one point at zero velocity where constant deceleration ends."""
        if self._pub is None:
            return
        with self._lock:
            q = self._q if self._q is not None else self._sp_q
            dq = self._dq.copy()
        if q is None:
            return
        t_brake = max(float(np.max(np.abs(dq))) / self.max_acceleration_rad_s2, 0.05)
        q_rest = np.clip(q + 0.5 * dq * t_brake, self.lower, self.upper)
        msg = rt.make(
            rt.JOINT_TRAJECTORY,
            header=cv.header(0, ""),
            joint_names=list(self.joint_names),
            points=[cv.trajectory_point(q_rest, np.zeros(N_JOINTS), t_brake)],
        )
        self._pub.publish(msg)
        self.counters["stops"] += 1

    def _watch(self) -> None:
        period = min(0.01, self.heartbeat_timeout_s / 5)
        while not self._watchdog.stop_event.wait(period):
            with self._lock:
                age = time.monotonic() - self._sp_mono
            if self._active() and age > self.heartbeat_timeout_s:
                with self._lock:
                    self._fault = (
                        f"heartbeat lost: no setpoint for {age:.2f} s "
                        f"(> {self.heartbeat_timeout_s} s) during motion; stopped"
                    )
                self._send_stop()

    def clear_fault(self) -> str:
        """Unlatch a fault; the controller holds where the stop left it until the next setpoint."""
        with self._lock:
            was = self._fault
            self._fault = ""
            self._sp_q = None
            self._sp_dq = np.zeros(N_JOINTS)
        return f"fault cleared ({was})" if was else "no fault"
