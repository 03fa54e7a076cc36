"""What a running arm bridge publishes, collected for the tests (one collector for all of them)."""

from __future__ import annotations

import contextlib
import threading

import numpy as np

from conftest import wait_for
from plantnbv.common import codec
from plantnbv.common.messages import ArmState, JointState, JointTrajectory, NBVGoal, Status
from plantnbv.common.timeutil import now_ns

WAIT_S = 60.0  # generous: the suite must pass on a busy machine


class Watch:
    """Collects what the bridge publishes (ArmState, its Status, JointState)."""

    def __init__(self, session, keys) -> None:
        self.lock = threading.Lock()
        self.states: list[ArmState] = []
        self.status: list[Status] = []
        self.joints: list[JointState] = []
        self.trajs: list[JointTrajectory] = []
        self._subs = [
            session.declare_subscriber(keys.arm_state, self._cb(ArmState, self.states)),
            session.declare_subscriber(keys.status("arm"), self._cb(Status, self.status)),
            session.declare_subscriber(keys.joint_state, self._cb(JointState, self.joints)),
            session.declare_subscriber(keys.arm_trajectory, self._cb(JointTrajectory, self.trajs)),
        ]

    def _cb(self, cls, out):
        def f(sample):
            msg = codec.decode(sample.payload.to_bytes(), cls)
            with self.lock:
                out.append(msg)
                if len(out) > 5000:
                    del out[:1000]

        return f

    def until(self, pred, what: str, timeout_s: float = WAIT_S):
        """Wait until ``pred(self)`` is truthy and return it."""
        box = []

        def check():
            with self.lock:
                v = pred(self)
            if v:
                box.append(v)
            return bool(v)

        assert wait_for(check, timeout_s, 0.02), f"timed out waiting for {what}"
        return box[-1]

    def wait(self, pred, timeout_s: float, what: str):
        """:meth:`until` with the timeout first."""
        return self.until(pred, what, timeout_s)

    def state(self, pred):
        return next((m for m in reversed(self.states) if pred(m)), None)

    def counter(self, name: str) -> float:
        return self.status[-1].counters.get(name, 0) if self.status else 0

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()


def goal(seq, T, pivot, stamp_ns=None, planner_id="planner") -> NBVGoal:
    """An NBVGoal with the fields a test varies (now, by default)."""
    return NBVGoal(
        seq=seq,
        stamp_ns=now_ns() if stamp_ns is None else stamp_ns,
        frame_seq=seq,
        planner_id=planner_id,
        reason="test",
        target_leaf=-1,
        T_world_camera_goal=T,
        axis=np.array([0.0, 1.0, 0.0]),
        angle_rad=0.0,
        pivot_m=pivot,
    )
