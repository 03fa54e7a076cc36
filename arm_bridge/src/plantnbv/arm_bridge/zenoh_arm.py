"""The arm as a separate process over Zenoh, as on a real WAM PC.

* :class:`ZenohArm` (bridge side, ``--arm zenoh``): ``command()`` publishes ``JointCommand`` on
  ``Keys.arm_command``; ``state()`` returns the latest ``JointState`` from ``Keys.joint_state``.
* :func:`run_wam_sim` (``plantnbv-arm wam-sim``): a :class:`SimWAM` behind those two keys —
  subscribes to the streamed setpoints, publishes ``JointState`` at ``rate_hz`` (≥ 100 Hz), and
  stops with ``fault`` when the setpoint stream (the heartbeat) stops during a motion.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

import numpy as np

from plantnbv.arm_bridge.arm import Arm, ArmReading
from plantnbv.arm_bridge.errors import ArmDriverError
from plantnbv.arm_bridge.sim_wam import SimWAM, SimWAMConfig
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import JointCommand, JointState
from plantnbv.common.timeutil import now_ns


class ZenohArm(Arm):
    """Remote arm driver reached over Zenoh.

    Args:
        session: an open ``zenoh.Session`` (owned by the caller).
        keys: key expressions of the cell.
        state_timeout_s: a state older than this is reported as ``fault`` ("driver silent").
    """

    kind = "zenoh"

    def __init__(
        self,
        session,
        keys: Keys,
        state_timeout_s: float = 0.5,
        on_bad_message: Callable[[str, Exception], None] | None = None,
    ) -> None:
        """Args: on_bad_message(key, error) is called for every undecodable JointState."""
        self.on_bad_message = on_bad_message
        self.session = session
        self.keys = keys
        self.state_timeout_s = state_timeout_s
        self._lock = threading.Lock()
        self._latest: JointState | None = None
        self._latest_mono = 0.0
        self._seq = 0
        self._sub = None
        self._pub = None
        self.bad_messages = 0

    def connect(self) -> None:
        import zenoh

        if self._sub is not None:
            return
        self._pub = self.session.declare_publisher(
            self.keys.arm_command, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._sub = self.session.declare_subscriber(self.keys.joint_state, self._on_state)

    def _on_state(self, sample) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), JointState)
        except MessageError as exc:
            self.bad_messages += 1
            if self.on_bad_message is not None:
                self.on_bad_message(str(sample.key_expr), exc)
            return
        with self._lock:
            self._latest = msg
            self._latest_mono = time.monotonic()

    def wait_for_state(self, timeout_s: float) -> ArmReading:
        """Block until a first JointState arrives.

        Raises:
            ArmDriverError: none within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._latest is not None:
                    break
            time.sleep(0.01)
        return self.state()

    def state(self) -> ArmReading:
        with self._lock:
            msg, t = self._latest, self._latest_mono
        if msg is None:
            raise ArmDriverError(
                f"no JointState received on {self.keys.joint_state}: is the driver "
                "(plantnbv-arm wam-sim or the WAM PC) running and connected?"
            )
        status, message = msg.status, msg.message
        age = time.monotonic() - t
        if age > self.state_timeout_s:
            status, message = "fault", f"driver silent for {age:.2f} s"
        return ArmReading(msg.q_rad.copy(), msg.dq_rad_s.copy(), status, message, msg.stamp_ns)

    def command(self, q_rad, dq_rad_s, goal_seq: int = -1) -> None:
        if self._pub is None:
            raise ArmDriverError("ZenohArm.command before connect()")
        msg = JointCommand(
            seq=self._seq,
            stamp_ns=now_ns(),
            goal_seq=int(goal_seq),
            q_rad=np.asarray(q_rad, dtype=np.float64),
            dq_rad_s=np.asarray(dq_rad_s, dtype=np.float64),
        )
        self._seq += 1
        try:
            self._pub.put(codec.encode(msg))
        except MessageError as exc:
            raise ArmDriverError(f"cannot send setpoint: {exc}") from None

    def close(self) -> None:
        for h in (self._sub, self._pub):
            if h is not None:
                with contextlib.suppress(Exception):
                    h.undeclare()
        self._sub = self._pub = None


def run_wam_sim(node, sim: SimWAM, rate_hz: float = 200.0) -> None:
    """Serve a :class:`SimWAM` on a node's keys until the node is stopped.

    Args:
        node: a :class:`plantnbv.common.node.Node` (its session, keys, counters, stop event).
        sim: the simulated arm (threaded; connected here).
        rate_hz: JointState publication rate [Hz].
    """
    sim.connect()
    last_seq = [-1]

    def on_command(msg: JointCommand, _sample) -> None:
        if msg.seq <= last_seq[0] and msg.seq != 0:
            node.count("stale_commands")
            return
        last_seq[0] = msg.seq
        try:
            sim.command(msg.q_rad, msg.dq_rad_s, msg.goal_seq)
            node.count("commands")
        except ArmDriverError as exc:
            node.count("rejected_commands")
            node.message = f"rejected setpoint: {exc}"

    node.subscribe(node.keys.arm_command, JointCommand, on_command)
    pub = node.publisher(node.keys.joint_state, express=True)
    period = 1.0 / rate_hz
    seq = 0
    next_status = 0.0
    node.install_signal_handlers()
    node.set_state("ok", f"simulated WAM, state at {rate_hz:g} Hz")
    next_t = time.monotonic()
    try:
        while not node.stop_event.is_set():
            r = sim.state()
            pub.put(
                codec.encode(
                    JointState(
                        seq=seq,
                        stamp_ns=r.stamp_ns,
                        q_rad=r.q_rad,
                        dq_rad_s=r.dq_rad_s,
                        status=r.status,
                        message=r.message,
                    )
                )
            )
            seq += 1
            now = time.monotonic()
            if now >= next_status:
                node.set_counter("joint_state_published", seq)
                node.set_state(
                    "degraded" if r.status == "fault" else "ok", r.message or node.message
                )
                node.publish_status()
                next_status = now + 1.0
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:
                next_t = time.monotonic()
            elif delay > 0:
                node.stop_event.wait(delay)
    finally:
        sim.close()


__all__ = ["ZenohArm", "run_wam_sim", "SimWAMConfig"]
