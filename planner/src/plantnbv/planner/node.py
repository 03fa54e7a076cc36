"""The planner node: frames in, Segmentation and NBVGoal out (thin Zenoh shell around the core).

Keys (cell prefix ``plantnbv/<cell>``, see planner/README.md):

* in  ``Keys.frame``: ``Frame``, each decoded on receipt (``frames``, or ``bad_messages``), the
  newest kept: a planner slower than the camera skips frames, never queues them
  (``frames_skipped`` counts the seqs it never planned from).
* in  ``Keys.arm_state``: ``ArmState`` — the goal protocol of :mod:`plantnbv.planner.goal_ack`:
  the planner waits for ``reached``/``fault`` of the goal it sent (or a typed refusal of it, or
  ``goal_timeout_s``) before it plans again, and plans nothing while the arm is faulted.
* query ``Keys.reachable``: ``ReachabilityQuery`` → ``ReachabilityReply`` for each candidate pose.
* out ``Keys.segmentation``: ``Segmentation`` per planned frame.
* out ``Keys.goal``: ``NBVGoal`` when there is one.
* out ``Keys.status("planner")``: plan time, frames received / skipped / planned, last reason,
  views used, done.

Only frames with ``arm_settled`` true and taken after the last goal ended are planned from. Bad input never raises out of the node: it becomes a null goal with the reason in status.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import (
    ArmState,
    Frame,
    Leaf,
    NBVGoal,
    ReachabilityQuery,
    ReachabilityReply,
    Region,
    Segmentation,
)
from plantnbv.common.node import LatestSlot, Node
from plantnbv.common.session import SessionConfig
from plantnbv.common.timeutil import now_ns
from plantnbv.planner import kernels
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.core import Planner, PlanResult
from plantnbv.planner.errors import PlannerConfigError
from plantnbv.planner.goal_ack import GoalAck, Outcome


def world_box_of(filter_params: dict) -> np.ndarray | None:
    """The edge's plant box in the world frame, (2, 3) [m], from ``Frame.filter_params``.

    The volume of seen and unseen space is laid over this box; a box in the camera frame, or
    none, leaves the planner to derive one from the first frame's points.
    """
    lo, hi = filter_params.get("box_min_m"), filter_params.get("box_max_m")
    if filter_params.get("box_frame", "world") != "world" or lo is None or hi is None:
        return None
    box = np.asarray([lo, hi], dtype=np.float64)
    if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[1] <= box[0]):
        return None
    return box


@dataclass(frozen=True)
class PlannerNodeConfig:
    """The node's own settings (the algorithm's are in :class:`PlannerParams`)."""

    planner_id: str = "planner"  # identity written into every goal
    reachability_timeout_s: float = 0.25  # wait for the arm bridge's reply per candidate [s]
    bridge_absent_retry_s: float = 5.0  # after a query got no reply, assume no bridge this long
    require_bridge: bool = False  # without a bridge reply: refuse (True) or accept (False) a pose
    goal_timeout_s: float = 20.0  # stop waiting for the arm after this [s]
    goal_resend_s: float = 0.5  # re-send an unacknowledged goal (same seq and bytes) this often [s]
    stop_when_done: bool = False  # exit the node when the stop rule holds

    def __post_init__(self) -> None:
        for name in (
            "reachability_timeout_s",
            "bridge_absent_retry_s",
            "goal_timeout_s",
            "goal_resend_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise PlannerConfigError(f"node.{name}={v!r} is invalid: expected > 0 s")
        if not self.planner_id:
            raise PlannerConfigError("node.planner_id must not be empty")


class PlannerNode(Node):
    """The planner process."""

    def __init__(
        self,
        session: SessionConfig,
        params: PlannerParams | None = None,
        node_config: PlannerNodeConfig | None = None,
        cell: str = "default",
    ) -> None:
        self.params = params or PlannerParams()
        self.node_config = node_config or PlannerNodeConfig()
        kernels.warm()  # ready to plan before it announces itself (liveliness, status)
        super().__init__(
            "planner",
            session,
            cell,
            config={"planner": self.params.to_dict(), "node": dataclasses.asdict(self.node_config)},
        )
        self.planner = Planner(self.params, reachable=self._reachable)
        self.ack = GoalAck(
            self.node_config.planner_id,
            timeout_s=self.node_config.goal_timeout_s,
            resend_s=self.node_config.goal_resend_s,
        )
        for k in (
            "frames",
            "frames_skipped",
            "frames_planned",
            "frames_ignored_moving",
            "frames_ignored_arm_fault",
            "goals",
            "goal_resends",
            "views_used",
            "plan_time_ms",
            "plan_errors",
        ):
            self.counters[k] = 0
        self.counters["done"] = 0
        self._last_frame_seq: int | None = None
        # Every frame is decoded on receipt (so every bad one is counted in bad_messages), and
        # only the newest is kept: a planner slower than the camera skips frames, never queues.
        self._frames = LatestSlot()
        self.subscribe(self.keys.frame, Frame, self._on_frame)
        self.subscribe(self.keys.arm_state, ArmState, self._on_arm_state)
        # Declared up front: a put on a publisher declared a moment earlier can be lost while
        # zenoh is still learning the matching subscribers (seen in client mode via a router).
        self.publisher(self.keys.goal, drop=False)
        self.publisher(self.keys.segmentation)
        # Goal seqs start at the start time in ms, so a restarted planner's goals are never
        # taken for the previous run's (the bridge refuses a (planner_id, seq) it has handled).
        self._goal_seq = now_ns() // 1_000_000
        self._seg_seq = 0
        self._bridge_absent_until = 0.0
        self.done = False

    # -- arm ---------------------------------------------------------------------------------

    def _on_frame(self, frame: Frame, _sample) -> None:
        self.count("frames")
        last = self._last_frame_seq
        if last is not None and frame.seq > last + 1:
            self.count("frames_skipped", frame.seq - last - 1)
        self._last_frame_seq = frame.seq
        self._frames.put(frame)

    def _on_arm_state(self, msg: ArmState, _sample) -> None:
        was_faulted = self.ack.arm_fault is not None
        ended = self.ack.on_arm_state(msg)
        if ended is not None and ended.outcome != Outcome.REACHED:
            self.message = ended.describe()
            self.log.warning("%s", self.message)
        if self.ack.arm_fault is not None and not was_faulted:
            code = f" [{msg.reason_code}]" if msg.reason_code else ""
            self.set_state("degraded", f"arm fault{code}: {msg.message}; waiting for the arm")
        elif was_faulted and self.ack.arm_fault is None:
            self.set_state("ok", f"arm back ({msg.status}): planning again")

    def _reachable(self, T: np.ndarray, pivot_m: np.ndarray | None = None):
        """Ask the arm bridge (``Keys.reachable``); no bridge → accept unless ``require_bridge``.

        With the goal's pivot the bridge plans the whole move (path clearance included), so a
        pose it would refuse for its path is answered unreachable and the next candidate tried.
        """
        cfg = self.node_config
        if time.monotonic() < self._bridge_absent_until:
            return not cfg.require_bridge
        pivot = np.full(3, np.nan) if pivot_m is None else np.asarray(pivot_m, dtype=np.float64)
        payload = codec.encode(
            ReachabilityQuery(T_world_camera=np.asarray(T, dtype=np.float64), pivot_m=pivot)
        )
        got_reply = False
        try:
            for reply in self.session.get(
                self.keys.reachable, payload=payload, timeout=cfg.reachability_timeout_s
            ):
                got_reply = True
                if reply.ok is None:
                    continue
                try:
                    return codec.decode(reply.ok.payload.to_bytes(), ReachabilityReply)
                except MessageError as exc:
                    self._bad(self.keys.reachable, exc)
        except Exception as exc:  # noqa: BLE001 - a failed query is an unreachable pose
            self.count("reachability_errors")
            return ReachabilityReply(
                reachable=False,
                q_rad=np.full(7, np.nan),
                joint_distance_rad=0.0,
                position_error_m=0.0,
                rotation_error_rad=0.0,
                reason=f"query failed: {exc}",
            )
        if not got_reply:
            self._bridge_absent_until = time.monotonic() + cfg.bridge_absent_retry_s
            self.count("reachability_no_reply")
        return not cfg.require_bridge

    # -- frames ------------------------------------------------------------------------------

    def step(self) -> None:
        """Take the newest frame (if any) and plan from it."""
        payload = self.ack.resend_due()
        if payload is not None:
            self.publisher(self.keys.goal, drop=False).put(payload)
            self.count("goal_resends")
        ended = self.ack.check_timeout()
        if ended is not None:
            self.message = ended.describe()
            self.log.warning("%s", self.message)
        frame = self._frames.take(timeout_s=0.05)
        if frame is None or self.done:
            return
        self.set_counter("frames_overwritten", self._frames.skipped)
        skip = self.ack.skip_reason(frame)
        if skip is not None:
            self.count(f"frames_ignored_{skip}")
            return
        self.plan_frame(frame)

    def plan_frame(self, frame: Frame) -> PlanResult | None:
        """Plan from one frame and publish; never raises."""
        try:
            res = self.planner.plan(
                frame.depth_m,
                frame.flags,
                frame.K,
                frame.T_world_camera,
                frame.distortion,
                box_world_m=world_box_of(frame.filter_params),
            )
        except Exception as exc:  # noqa: BLE001 - bad input must not kill the node
            self.count("plan_errors")
            self.message = f"frame {frame.seq}: no goal: {exc}"
            self.publish_status()
            return None
        self.count("frames_planned")
        self.set_counter("plan_time_ms", res.plan_time_s * 1e3)
        self.set_counter("views_used", self.planner.views_used)
        self.set_counter("leaves_fused", self.planner.fused.leaf_count)
        self._publish_segmentation(frame, res)
        if res.goal is not None:
            self._publish_goal(frame, res)
        else:
            self.message = f"frame {frame.seq}: no goal: {res.reason}"
            if res.done and self.node_config.stop_when_done:
                self.done = True
                self.stop_event.set()
        self.set_counter("done", int(res.done))
        self.publish_status()
        return res

    def _publish_segmentation(self, frame: Frame, res: PlanResult) -> None:
        leaves = [Leaf.from_attributes(lf) for lf in res.leaves_world]
        regions = [
            Region.from_attributes(r, leaf_ids=[int(i) for i in r.leaf_ids])
            for r in res.regions_world
        ]
        seg = Segmentation(
            seq=self._seg_seq,
            stamp_ns=now_ns(),
            frame_seq=frame.seq,
            labels=res.labels,
            leaves=leaves,
            regions=regions,
            T_world_camera=frame.T_world_camera,
            plan_time_s=res.plan_time_s,
            reason=res.reason,
        )
        self._seg_seq += 1
        self.publish(self.keys.segmentation, seg)

    def _publish_goal(self, frame: Frame, res: PlanResult) -> None:
        g = res.goal
        if g is None:
            return
        track = int(self.planner.target_track(res))
        seq = self._goal_seq
        self._goal_seq += 1
        msg = NBVGoal(
            seq=seq,
            stamp_ns=now_ns(),
            frame_seq=frame.seq,
            planner_id=self.node_config.planner_id,
            reason=res.reason,
            target_leaf=track,
            T_world_camera_goal=g.T_world_camera,
            axis=g.axis_world,
            angle_rad=g.angle_rad,
            pivot_m=g.pivot_world_m,
            expected_gain=float(g.region.n_points),
            target_track_id=track,
            region_kind=str(g.region.kind),
            region_points=int(g.region.n_points),
            strategy=res.strategy,
            score=float(res.score),
            score_terms={k: float(v) for k, v in res.score_terms.items()},
        )
        payload = codec.encode(msg)
        self.ack.sent(seq, payload, frame.stamp_ns)
        self.publisher(self.keys.goal, drop=False).put(payload)
        self.count("goals")
        self.message = f"goal {seq}: {res.reason}"

    def run(self) -> None:
        """Spin until SIGINT/SIGTERM (or done with ``stop_when_done``)."""
        self.spin(self.step)
