"""Small Node-based processes for the deployment tests and the load benchmark.

Run as a script (``python tests/system/deploy_probe.py SUBCOMMAND ...``) with the usual session
flags. Every subcommand prints JSON lines on stdout, so a test in another network namespace can
follow it without joining the Zenoh network itself.

- ``pub``: publishes 200×200 :class:`Frame` messages on the cell's frame key at ``--rate-hz``.
- ``sub``: a subscriber on the frame key that keeps the latest frame only
  (:meth:`Node.subscribe_latest`) and sleeps ``--work-s`` per frame (a slow planner); prints its
  counters, RSS and the frame stamp → receive latency once a second.
- ``watch``: prints one line per sample under ``--key`` (schema, seq, goal_seq, status, ...).
- ``goal``: publishes NBVGoal messages (``--count``, ``--period-s``) from this session.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from plantnbv.common import codec
from plantnbv.common.cli_util import add_common_args, setup_logging
from plantnbv.common.errors import MessageError
from plantnbv.common.messages import Frame, NBVGoal
from plantnbv.common.node import Node
from plantnbv.common.session import SessionConfig, open_session
from plantnbv.common.timeutil import now_ns


def emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def rss_mb() -> float:
    """Resident set size of this process [MiB] from /proc (Linux)."""
    with open(f"/proc/{os.getpid()}/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def make_frame(seq: int, camera_id: str, rng: np.random.Generator) -> Frame:
    h = w = 200
    depth = rng.uniform(0.3, 0.6, (h, w)).astype(np.float32)
    return Frame(
        seq=seq,
        stamp_ns=now_ns(),
        camera_id=camera_id,
        width=w,
        height=h,
        K=np.array([[273.14, 0, 107.87], [0, 273.49, 98.38], [0, 0, 1.0]]),
        distortion=np.zeros(5),
        depth_m=depth,
        amplitude=np.ones((h, w), np.float32),
        flags=np.ones((h, w), np.uint8),
        T_world_camera=np.eye(4),
        arm_settled=True,
    )


def cmd_pub(args, session: SessionConfig) -> None:
    node = Node(f"probe_pub_{args.cell}", session, cell=args.cell)
    rng = np.random.default_rng(0)
    frames = [make_frame(0, args.cell, rng) for _ in range(4)]  # re-stamped per send
    period = 1.0 / args.rate_hz
    state = {"seq": 0, "next": time.monotonic(), "t_end": time.monotonic() + args.duration_s}
    pub = node.publisher(node.keys.frame, drop=True)

    def step() -> None:
        now = time.monotonic()
        if args.duration_s > 0 and now > state["t_end"]:
            node.stop_event.set()
            return
        if now < state["next"]:
            time.sleep(min(0.002, state["next"] - now))
            return
        state["next"] += period
        if state["next"] < now - 1.0:  # fell far behind: do not burst
            state["next"] = now + period
        base = frames[state["seq"] % len(frames)]
        fr = Frame(**{**base.__dict__, "seq": state["seq"], "stamp_ns": now_ns()})
        pub.put(codec.encode(fr))
        state["seq"] += 1
        node.set_counter("sent", state["seq"])

    try:
        node.spin(step, period_s=0.0005)
    finally:
        emit({"sent": state["seq"]})
        node.close()


def cmd_sub(args, session: SessionConfig) -> None:
    node = Node(args.name, session, cell=args.cell)
    lat_ms: list[float] = []
    seqs: list[int] = []

    def on_frame(msg: Frame, _sample) -> None:
        lat_ms.append((now_ns() - msg.stamp_ns) / 1e6)
        seqs.append(msg.seq)

    if args.all:
        node.subscribe(node.keys.frame, Frame, on_frame)
        slot = None
    else:
        slot = node.subscribe_latest(node.keys.frame, Frame)
    state = {"processed": 0, "next_report": time.monotonic() + args.report_s}
    t_end = time.monotonic() + args.duration_s if args.duration_s > 0 else float("inf")

    def report(final: bool = False) -> None:
        lat = np.array(lat_ms[-5000:]) if lat_ms else np.array([np.nan])
        out = {
            "t": time.time(),
            "processed": state["processed"],
            "received": slot.received if slot else len(seqs),
            "skipped": slot.skipped if slot else 0,
            "bad_messages": node.counters.get("bad_messages", 0),
            "rss_mb": round(rss_mb(), 2),
            "lat_p50_ms": float(np.nanpercentile(lat, 50)),
            "lat_p99_ms": float(np.nanpercentile(lat, 99)),
            "final": final,
        }
        if args.all and seqs:
            out["first_seq"], out["last_seq"] = seqs[0], seqs[-1]
            out["missing"] = int(seqs[-1] - seqs[0] + 1 - len(set(seqs)))
        for k in ("processed", "received", "skipped", "rss_mb"):
            node.set_counter(k, out[k])
        emit(out)

    def step() -> None:
        now = time.monotonic()
        if now > t_end:
            node.stop_event.set()
            return
        if now >= state["next_report"]:
            state["next_report"] = now + args.report_s
            report()
        if slot is None:
            time.sleep(0.01)
            return
        msg = slot.take(timeout_s=0.05)
        if msg is None:
            return
        lat_ms.append((now_ns() - msg.stamp_ns) / 1e6)
        seqs.append(msg.seq)
        state["processed"] += 1
        if args.work_s > 0:
            time.sleep(args.work_s)

    try:
        node.spin(step, period_s=0.0)
    finally:
        report(final=True)
        node.close()


def summarize(payload: bytes) -> dict:
    try:
        msg = codec.decode(payload)
    except MessageError as exc:
        return {"bad": str(exc)[:200]}
    out = {"schema": type(msg).SCHEMA}
    for f in ("seq", "goal_seq", "status", "state", "node", "planner_id", "frame_seq", "message"):
        v = getattr(msg, f, None)
        if v is not None:
            out[f] = v
    if hasattr(msg, "counters"):
        out["counters"] = msg.counters
    if hasattr(msg, "stamp_ns"):
        out["stamp_ns"] = msg.stamp_ns
    if isinstance(msg, NBVGoal):
        out["goal_xyz"] = [float(x) for x in msg.T_world_camera_goal[:3, 3]]
    return out


def cmd_watch(args, session: SessionConfig) -> None:
    import threading

    stop = threading.Event()
    with open_session(session) as s:

        def on_sample(sample) -> None:
            out = summarize(sample.payload.to_bytes())
            out["key"] = str(sample.key_expr)
            out["t_ns"] = now_ns()
            emit(out)

        subs = [s.declare_subscriber(k, on_sample) for k in args.key]
        if args.alive:
            subs.append(
                s.liveliness().declare_subscriber(
                    args.alive,
                    lambda smp: emit(
                        {"alive": str(smp.key_expr), "kind": str(smp.kind), "t_ns": now_ns()}
                    ),
                    history=True,
                )
            )
        emit({"watching": args.key})
        import signal

        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        stop.wait(args.duration_s if args.duration_s > 0 else None)
        for sub in subs:
            sub.undeclare()


def cmd_goal(args, session: SessionConfig) -> None:
    from plantnbv.common.keys import Keys
    from plantnbv.common.messages import ArmState

    keys = Keys(args.cell)
    T = np.eye(4)
    T[:3, 3] = args.xyz
    with open_session(session) as s:
        if args.from_arm_state:
            sub = s.declare_subscriber(keys.arm_state)
            st = codec.decode(sub.recv().payload.to_bytes(), ArmState)
            T = st.T_world_camera.copy()
            T[:3, 3] += np.asarray(args.offset)
            sub.undeclare()
        pub = s.declare_publisher(keys.goal)
        time.sleep(args.wait_s)
        for i in range(args.count):
            g = NBVGoal(
                seq=args.seq + i,
                stamp_ns=now_ns(),
                frame_seq=0,
                planner_id=args.planner_id,
                reason="probe",
                target_leaf=-1,
                T_world_camera_goal=T,
                axis=np.array([0.0, 0.0, 1.0]),
                angle_rad=0.0,
                pivot_m=T[:3, 3] + 0.2 * T[:3, 2],  # the plant 20 cm in front of the camera
            )
            pub.put(codec.encode(g))
            emit({"sent_goal": g.seq})
            time.sleep(args.period_s)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="deploy_probe")
    sp = p.add_subparsers(dest="cmd", required=True)
    pp = sp.add_parser("pub")
    pp.add_argument("--rate-hz", type=float, default=30.0)
    pp.add_argument("--duration-s", type=float, default=0.0)
    ps = sp.add_parser("sub")
    ps.add_argument("--name", default="probe_sub")
    ps.add_argument("--work-s", type=float, default=0.0)
    ps.add_argument("--report-s", type=float, default=1.0)
    ps.add_argument("--duration-s", type=float, default=0.0)
    ps.add_argument("--all", action="store_true", help="callback on every frame (no skipping)")
    pw = sp.add_parser("watch")
    pw.add_argument("--key", action="append", required=True)
    pw.add_argument("--alive", default=None)
    pw.add_argument("--duration-s", type=float, default=0.0)
    pg = sp.add_parser("goal")
    pg.add_argument("--count", type=int, default=1)
    pg.add_argument("--seq", type=int, default=1000)
    pg.add_argument("--period-s", type=float, default=0.2)
    pg.add_argument("--planner-id", default="probe")
    pg.add_argument("--xyz", type=float, nargs=3, default=[0.5, 0.0, 0.5])
    pg.add_argument("--from-arm-state", action="store_true", help="goal = current pose + offset")
    pg.add_argument("--offset", type=float, nargs=3, default=[0.0, 0.0, 0.05])
    pg.add_argument(
        "--wait-s", type=float, default=0.5, help="wait for routes before the first put"
    )
    for sub in (pp, ps, pw, pg):
        add_common_args(sub)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    session = SessionConfig.from_args(args)
    {"pub": cmd_pub, "sub": cmd_sub, "watch": cmd_watch, "goal": cmd_goal}[args.cmd](args, session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
