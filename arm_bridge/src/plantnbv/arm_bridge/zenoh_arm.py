"""The arm as a separate process over Zenoh, as on a real WAM PC.

* :class:`ZenohArm` (bridge side, ``--arm zenoh``): ``command()`` publishes ``JointCommand`` on
  ``Keys.arm_command``; ``state()`` returns the latest ``JointState`` from ``Keys.joint_state``;
  ``clear_fault()`` asks the driver on ``Keys.driver_clear_fault``.
* :func:`run_wam_sim` (``plantnbv-arm wam-sim``): a :class:`SimWAM` behind those keys —
  subscribes to the streamed setpoints (admitted by a :class:`SetpointGate`), publishes
  ``JointState`` at ``rate_hz`` (≥ 100 Hz), stops with ``fault`` when the setpoint stream (the
  heartbeat) stops during a motion, and serves ``Keys.driver_clear_fault``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

import numpy as np

from plantnbv.arm_bridge.arm import ARMS, Arm, ArmReading, DriverContext
from plantnbv.arm_bridge.errors import ArmDriverError
from plantnbv.arm_bridge.sim_wam import SimWAM, SimWAMConfig
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmStatus, JointCommand, JointState, ReasonCode, Status
from plantnbv.common.rate import Rate
from plantnbv.common.timeutil import now_ns


class SetpointGate:
    """Admits streamed setpoints by their stamps, so no sequence number is trusted forever.

    A setpoint is refused when it is older than ``max_age_s`` or stamped more than
    ``max_skew_s`` ahead of the receiver's clock, or when it is older than the newest setpoint
    admitted (out of order; equal stamps are ordered by seq). A sender that restarts (seq from 0)
    is admitted at once, and a forged setpoint with a huge seq or a future stamp blocks the
    stream for at most ``max_skew_s``.

    Args:
        max_age_s: oldest admitted setpoint [s].
        max_skew_s: largest admitted lead of a stamp over the receiver clock [s].
    """

    def __init__(self, max_age_s: float = 0.5, max_skew_s: float = 0.25) -> None:
        self.max_age_ns = int(max_age_s * 1e9)
        self.max_skew_ns = int(max_skew_s * 1e9)
        self._last: tuple[int, int] | None = None  # (stamp_ns, seq) of the newest admitted

    def admit(self, seq: int, stamp_ns: int, now_ns: int) -> ReasonCode:
        """``ReasonCode.NONE`` to admit; ``stale`` or ``future`` (with the state unchanged)."""
        stamp_ns, seq = int(stamp_ns), int(seq)
        if now_ns - stamp_ns > self.max_age_ns:
            return ReasonCode.STALE
        if stamp_ns - now_ns > self.max_skew_ns:
            return ReasonCode.FUTURE
        if self._last is not None and (stamp_ns, seq) <= self._last:
            return ReasonCode.STALE
        self._last = (stamp_ns, seq)
        return ReasonCode.NONE


def status_reply(node: str, ok: bool, message: str) -> bytes:
    """The encoded ``Status`` a clear-fault queryable answers with."""
    return codec.encode(
        Status(
            seq=0,
            stamp_ns=now_ns(),
            node=node,
            state="ok" if ok else "error",
            message=message,
        )
    )


@ARMS.register("zenoh")
class ZenohArm(Arm):
    """Remote arm driver reached over Zenoh.

    Args:
        session: an open ``zenoh.Session`` (owned by the caller).
        keys: key expressions of the cell.
        state_timeout_s: a state older than this is reported as ``fault`` ("driver silent").
        on_bad_message: ``(key, error)``, called for every undecodable JointState.
    """

    def __init__(
        self,
        session,
        keys: Keys,
        state_timeout_s: float = 0.5,
        on_bad_message: Callable[[str, Exception], None] | None = None,
    ) -> None:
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

    @classmethod
    def from_context(cls, ctx: DriverContext) -> ZenohArm:
        """A remote driver on the bridge's session and keys."""
        return cls(
            ctx.session,
            ctx.keys,
            state_timeout_s=ctx.config.node.joint_state_timeout_s,
            on_bad_message=ctx.on_bad_message,
        )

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

    def state(self) -> ArmReading:
        with self._lock:
            msg, t = self._latest, self._latest_mono
        if msg is None:
            raise ArmDriverError(
                f"no JointState received on {self.keys.joint_state}: is the driver "
                "(plantnbv-arm wam-sim or the WAM PC) running and connected?"
            )
        status, message = ArmStatus(msg.status), msg.message
        age = time.monotonic() - t
        if age > self.state_timeout_s:
            status, message = ArmStatus.FAULT, f"driver silent for {age:.2f} s"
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

    def clear_fault(self, timeout_s: float = 2.0) -> str:
        """Ask the driver to clear its fault (``Keys.driver_clear_fault``).

        Raises:
            ArmDriverError: no driver answered, or it could not clear the fault.
        """
        replies = list(self.session.get(self.keys.driver_clear_fault, timeout=timeout_s))
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                st = codec.decode(reply.ok.payload.to_bytes(), Status)
            except MessageError as exc:
                raise ArmDriverError(f"bad clear-fault reply from the driver: {exc}") from None
            if st.state == "error":
                raise ArmDriverError(f"the driver did not clear its fault: {st.message}")
            return st.message
        raise ArmDriverError(f"no driver answered on {self.keys.driver_clear_fault}")

    def close(self) -> None:
        for h in (self._sub, self._pub):
            if h is not None:
                with contextlib.suppress(Exception):
                    h.undeclare()
        self._sub = self._pub = None


def run_wam_sim(node, sim: SimWAM, rate_hz: float = 200.0) -> None:
    """Serve a :class:`SimWAM` on a node's keys until the node is stopped.

    Counters: ``commands`` (setpoints passed to the sim), ``stale_commands`` (refused by the
    :class:`SetpointGate`: old, out of order or future), ``rejected_commands`` (refused by the
    sim: fault, limits), ``faults_cleared``, ``joint_state_published``.

    Args:
        node: a :class:`plantnbv.common.node.Node` (its session, keys, counters, stop event).
        sim: the simulated arm (threaded; connected here).
        rate_hz: JointState publication rate [Hz].
    """
    sim.connect()
    gate = SetpointGate()
    node.counters.update(
        {"commands": 0, "stale_commands": 0, "rejected_commands": 0, "faults_cleared": 0}
    )

    def on_command(msg: JointCommand, _sample) -> None:
        if gate.admit(msg.seq, msg.stamp_ns, now_ns()) != ReasonCode.NONE:
            node.count("stale_commands")
            return
        try:
            sim.command(msg.q_rad, msg.dq_rad_s, msg.goal_seq)
            node.count("commands")
        except ArmDriverError as exc:
            node.count("rejected_commands")
            node.message = f"rejected setpoint: {exc}"

    def on_clear_fault(query) -> None:
        if str(query.key_expr) != node.keys.driver_clear_fault:
            node.count("wildcard_clear_queries")  # a browse (plantnbv/**), not a clear
            return
        text = sim.clear_fault()
        node.count("faults_cleared")
        node.log.warning("clear-fault request: %s", text)
        query.reply(node.keys.driver_clear_fault, status_reply(node.name, True, text))

    node.subscribe(node.keys.arm_command, JointCommand, on_command)
    node.hold(node.session.declare_queryable(node.keys.driver_clear_fault, on_clear_fault))
    pub = node.publisher(node.keys.joint_state, express=True)
    seq = 0
    next_status = 0.0
    node.install_signal_handlers()
    node.set_state("ok", f"simulated WAM, state at {rate_hz:g} Hz")
    rate = Rate(rate_hz, stop_event=node.stop_event)
    try:
        while True:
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
                    "degraded" if r.status == ArmStatus.FAULT else "ok", r.message or node.message
                )
                node.publish_status()
                next_status = now + 1.0
            if not rate.sleep():
                break
    finally:
        sim.close()


__all__ = ["SetpointGate", "SimWAMConfig", "ZenohArm", "run_wam_sim", "status_reply"]
