"""Record one small sample session of the simulated pipeline (see recordings/README.md).

Starts, as separate processes on loopback Zenoh: a router, ``plantnbv-arm run --arm sim`` at the
scene's start view, ``plantnbv-edge run --camera sim``, ``plantnbv-planner run`` and
``plantnbv-record``; waits until the arm has executed the first NBV goal (ArmState ``reached``
for a goal) and a few frames from the new view have been recorded; stops everything with
SIGINT (the recorder finishes its file properly).

Usage: ``python recordings/make_sample.py SCENE OUT.mcap [--seed N] [--rate HZ]
[--view-max-rate HZ] [--after-s S] [--timeout-s S]``
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=2.0, help="edge frame rate [Hz]")
    ap.add_argument("--view-max-rate", type=float, default=1.0, help="frame views per second")
    ap.add_argument("--after-s", type=float, default=1.5, help="keep recording after the move [s]")
    ap.add_argument("--timeout-s", type=float, default=120.0)
    a = ap.parse_args()

    from plantnbv.common import codec
    from plantnbv.common.messages import ArmState, NBVGoal
    from plantnbv.common.session import SessionConfig, free_tcp_port, open_session
    from plantnbv.system.loop import PlantWorld

    T0 = PlantWorld.make(a.scene, a.seed).start_pose
    port = free_tcp_port()
    sess = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "warning"]
    procs: list[subprocess.Popen] = []
    me = open_session(SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    goals: list[int] = []
    reached: list[float] = []

    def on_goal(s):
        goals.append(codec.decode(s.payload.to_bytes(), NBVGoal).seq)

    def on_arm(s):
        st = codec.decode(s.payload.to_bytes(), ArmState)
        if goals and st.status == "reached" and st.goal_seq == goals[0] and not reached:
            reached.append(time.monotonic())

    subs = [
        me.declare_subscriber("plantnbv/default/planner/goal", on_goal),
        me.declare_subscriber("plantnbv/default/arm/state", on_arm),
    ]
    try:
        rec = subprocess.Popen(
            [str(BIN / "plantnbv-record"), "-o", a.out, "--view-max-rate", str(a.view_max_rate),
             "--metadata", f"scene={a.scene}", "--metadata", f"seed={a.seed}",
             "--metadata", f"made_by=recordings/make_sample.py {a.scene}", *sess]
        )  # fmt: skip
        procs.append(rec)
        time.sleep(2.0)
        procs.append(
            subprocess.Popen(
                [
                    str(BIN / "plantnbv-arm"),
                    "run",
                    "--arm",
                    "sim",
                    "--start-camera-pose",
                    json.dumps(T0.tolist()),
                    *sess,
                ]
            )  # fmt: skip
        )
        procs.append(
            subprocess.Popen(
                [
                    str(BIN / "plantnbv-edge"),
                    "run",
                    "--camera",
                    "sim",
                    "--scene",
                    a.scene,
                    "--seed",
                    str(a.seed),
                    "--rate",
                    str(a.rate),
                    *sess,
                ]
            )  # fmt: skip
        )
        procs.append(subprocess.Popen([str(BIN / "plantnbv-planner"), "run", *sess]))
        deadline = time.monotonic() + a.timeout_s
        while not reached and time.monotonic() < deadline:
            if any(p.poll() is not None for p in procs):
                print("a process exited early", file=sys.stderr)
                return 1
            time.sleep(0.1)
        if not reached:
            print(f"no NBV move within {a.timeout_s} s (goals: {goals})", file=sys.stderr)
            return 1
        time.sleep(a.after_s)
        print(f"goals {goals}; first goal reached; stopping", file=sys.stderr)
        return 0
    finally:
        for p in reversed(procs[1:]):
            p.send_signal(signal.SIGINT)
        for p in procs[1:]:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        if procs:
            procs[0].send_signal(signal.SIGINT)
            procs[0].wait(timeout=30)
        for s in subs:
            s.undeclare()
        me.close()


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
