"""Synthetic plantnbv traffic for record/replay tests and benchmarks (seeded, all message kinds).

Not a simulator: the frame is a tilted plane with a step (so that jump-edge flags, NaNs and a
distorted camera all occur), the rest are plausible values of every field.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import zenoh

from helpers.camcube import CAMCUBE_D, CAMCUBE_K
from plantnbv.common import codec
from plantnbv.common.geometry import look_at
from plantnbv.common.keys import Keys
from plantnbv.common.messages import (
    ArmState,
    Frame,
    JointCommand,
    JointState,
    JointTrajectory,
    Leaf,
    NBVGoal,
    PixelFlag,
    Region,
    Segmentation,
    Status,
)


def camera_pose(t: float = 0.0) -> np.ndarray:
    """A camera 18 cm from the plant, circling slowly with ``t`` [s]."""
    eye = np.array([0.6 + 0.05 * np.cos(t), 0.05 * np.sin(t), 0.5])
    return look_at(eye, np.array([0.6, 0.0, 0.32]))


def frame(seq: int, stamp_ns: int, rng: np.random.Generator, size: int = 200) -> Frame:
    """A Frame with a depth step: some NaN, JUMP_EDGE pixels along the step, amplitude noise."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float32)
    depth = 0.18 + 0.0002 * u + np.where(u > size / 2, 0.05, 0.0).astype(np.float32)
    depth = depth + rng.normal(0, 0.001, depth.shape).astype(np.float32)
    amp = (1000.0 / (depth * depth) * (0.9 + 0.2 * rng.random(depth.shape))).astype(np.float32)
    flags = np.full(depth.shape, int(PixelFlag.VALID), dtype=np.uint8)
    edge = np.abs(u - size / 2) < 2
    flags[edge] |= int(PixelFlag.JUMP_EDGE)
    depth[edge] = 0.18 + 0.025 + rng.normal(0, 0.01, int(edge.sum())).astype(np.float32)
    hole = (u - 30) ** 2 + (v - 30) ** 2 < 100
    depth[hole] = np.nan
    flags[hole] = 0
    return Frame(
        seq=seq,
        stamp_ns=stamp_ns,
        camera_id="synthetic",
        width=size,
        height=size,
        K=CAMCUBE_K,
        distortion=CAMCUBE_D,
        depth_m=depth.astype(np.float32),
        amplitude=amp,
        flags=flags,
        T_world_camera=camera_pose(seq / 30.0),
        arm_settled=seq % 2 == 0,
        arm_state_seq=seq,
        filter_params={"angle_deg": 10.0, "neighbourhood": 8},
    )


def arm_state(seq: int, stamp_ns: int) -> ArmState:
    q = np.array([0.1, -0.5, 0.0, 1.5, 0.0, 0.4, 0.0]) + 0.001 * seq
    return ArmState(
        seq=seq,
        stamp_ns=stamp_ns,
        q_rad=q,
        dq_rad_s=np.full(7, 0.01),
        T_world_camera=camera_pose(seq / 100.0),
        status="moving" if seq % 50 else "reached",
        goal_seq=seq // 50,
    )


def joint_state(seq: int, stamp_ns: int) -> JointState:
    return JointState(
        seq=seq,
        stamp_ns=stamp_ns,
        q_rad=np.linspace(-0.3, 0.3, 7) + 0.001 * seq,
        dq_rad_s=np.zeros(7),
        status="idle",
    )


def joint_command(seq: int, stamp_ns: int) -> JointCommand:
    return JointCommand(
        seq=seq,
        stamp_ns=stamp_ns,
        goal_seq=1,
        q_rad=np.linspace(-0.2, 0.2, 7),
        dq_rad_s=np.zeros(7),
    )


def trajectory(seq: int, stamp_ns: int, n: int = 20) -> JointTrajectory:
    t = np.linspace(0, 2.0, n)
    q = np.outer(t, np.ones(7)) * 0.1
    return JointTrajectory(
        seq=seq,
        stamp_ns=stamp_ns,
        goal_seq=seq,
        positions_rad=q,
        velocities_rad_s=np.gradient(q, axis=0),
        time_from_start_s=t,
    )


def segmentation(seq: int, stamp_ns: int, size: int = 200) -> Segmentation:
    labels = np.zeros((size, size), dtype=np.uint16)
    labels[:, : size // 2 - 2] = 1
    labels[:, size // 2 + 2 :] = 2
    leaves = [
        Leaf(
            id=i,
            normal=np.array([0.0, -0.6, 0.8]),
            offset_m=-0.3,
            centroid_m=np.array([0.55 + 0.05 * i, 0.0, 0.32]),
            area_m2=0.0012 * i,
            n_pixels=9000,
            rms_m=0.0008,
        )
        for i in (1, 2)
    ]
    regions = [
        Region(
            kind="occlusion",
            n_points=380,
            median_point_m=np.array([0.6, 0.0, 0.33]),
            leaf_ids=[1, 2],
            normal=np.array([0.0, -0.6, 0.8]),
        )
    ]
    return Segmentation(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_seq=seq,
        labels=labels,
        leaves=leaves,
        regions=regions,
        T_world_camera=camera_pose(0.0),
        plan_time_s=0.004,
        reason="occlusion between leaves 1 and 2",
    )


def goal(seq: int, stamp_ns: int) -> NBVGoal:
    return NBVGoal(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_seq=seq,
        planner_id="planner",
        reason="occlusion",
        target_leaf=2,
        T_world_camera_goal=camera_pose(0.7),
        axis=np.array([0.0, 1.0, 0.0]),
        angle_rad=np.pi / 4,
        pivot_m=np.array([0.6, 0.0, 0.33]),
        expected_gain=0.3,
    )


def status(node: str, seq: int, stamp_ns: int, config: dict | None = None) -> Status:
    return Status(
        seq=seq,
        stamp_ns=stamp_ns,
        node=node,
        state="ok",
        message="",
        counters={"fps": 30.0},
        config=config or {"scene": "occlusion", "seed": 7},
    )


def schedule(duration_s: float, cell: str = "default", seed: int = 0, frame_hz: float = 30.0):
    """A timed list ``(t_s, key, bytes)`` of mixed traffic: frames at ``frame_hz``, arm state at
    100 Hz, joint state and commands at 100 Hz, segmentation at 2 Hz, goals, trajectories,
    status at 1 Hz per node. Sorted by time.
    """
    k = Keys(cell)
    rng = np.random.default_rng(seed)
    base_ns = 1_700_000_000_000_000_000
    items: list[tuple[float, str, bytes]] = []

    def ns(t: float) -> int:
        return base_ns + int(t * 1e9)

    pool = [frame(i, 0, rng) for i in range(6)]  # distinct noise: realistic compression
    for i in range(int(duration_s * frame_hz)):
        t = i / frame_hz
        f = _restamp(pool[i % len(pool)], i, ns(t))
        items.append((t, k.frame, codec.encode(f)))
    for i in range(int(duration_s * 100)):
        t = i / 100 + 0.003
        items.append((t, k.arm_state, codec.encode(arm_state(i, ns(t)))))
        items.append((t + 0.001, k.joint_state, codec.encode(joint_state(i, ns(t)))))
        items.append((t + 0.002, k.arm_command, codec.encode(joint_command(i, ns(t)))))
    for i in range(int(duration_s * 2)):
        t = i / 2 + 0.1
        items.append((t, k.segmentation, codec.encode(segmentation(i, ns(t)))))
    for i in range(max(1, int(duration_s / 2))):
        t = i * 2 + 0.2
        items.append((t, k.goal, codec.encode(goal(i, ns(t)))))
        items.append((t + 0.01, k.arm_trajectory, codec.encode(trajectory(i, ns(t)))))
    for i in range(max(1, int(duration_s))):
        for j, node in enumerate(("edge", "planner", "arm")):
            t = i + 0.05 * (j + 1)
            cfg = {"scene": "occlusion", "seed": 7} if node == "edge" else {"node": node}
            if node == "arm":
                cfg = {"T_flange_camera": np.eye(4).tolist(), "T_world_base": np.eye(4).tolist()}
            items.append((t, k.status(node), codec.encode(status(node, i, ns(t), cfg))))
    items.sort(key=lambda it: it[0])
    return items


def publish(
    session,
    items,
    *,
    wait_match_s: float = 10.0,
    kill=None,
    kill_at_s: float = math.inf,
    stop_at_kill: bool = False,
) -> tuple[list[tuple[int, str, bytes]], int | None]:
    """Publish ``(t_s, key, bytes)`` at their times, on publishers that block when congested.

    Args:
        session: the Zenoh session to publish on.
        items: the schedule (see :func:`schedule`).
        wait_match_s: how long to wait for every key to have a subscriber.
        kill: a process to SIGKILL once the schedule reaches ``kill_at_s``.
        kill_at_s: when to kill it [s from the start].
        stop_at_kill: stop at the kill (else the rest of the schedule is published too).

    Returns:
        ``(put_time_ns, key, bytes)`` of each put, and the time of the kill [ns] (None: none).
    """
    pubs = {}
    for _, k, _ in items:
        if k not in pubs:
            pubs[k] = session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + wait_match_s
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline:
            raise RuntimeError("the subscriptions never matched")
        time.sleep(0.01)
    sent = []
    killed_ns = None
    t0 = time.monotonic()
    for i, (t, k, d) in enumerate(items):
        while time.monotonic() - t0 < t:
            time.sleep(0.0002)
        if kill is not None and killed_ns is None and t >= kill_at_s:
            killed_ns = time.time_ns()
            kill.send_signal(signal.SIGKILL)
            if stop_at_kill:
                break
        sent.append((time.time_ns(), k, d))
        pubs[k].put(d)
        if i == 0:  # the first put on a link is slow (zenoh sets up): keep the rest's spacing
            t0 = time.monotonic() - t
    for p in pubs.values():
        p.undeclare()
    return sent, killed_ns


def _restamp(proto: Frame, seq: int, stamp_ns: int) -> Frame:
    """A copy of a frame with a new seq/stamp (rendering 30 fresh frames/s would dominate a bench)."""
    import dataclasses

    return dataclasses.replace(
        proto, seq=seq, stamp_ns=stamp_ns, T_world_camera=camera_pose(seq / 30)
    )
