"""``plantnbv-arm``: the arm bridge's console script.

Subcommands:

* ``run --arm sim|zenoh|ros2 [--ros2] [--config FILE] [--start-camera-pose JSON] [session args]``
  — the node (``--arm ros2 [--controller NODE] [--joint-states-topic T]``: docs/ros2.md).
* ``wam-sim [--config FILE] [session args]`` — a simulated WAM as its own process
  (JointCommand in on ``arm/command``, JointState out on ``arm/joint_state``).
* ``fk Q1 … Q7 --json`` — prints ``{"T_base_flange": 4×4, "T_base_camera": 4×4}``.
* ``ik --targets FILE.json --json [--frame flange|camera]`` — per target
  ``{"ok", "q", "position_error_m", "rotation_error_rad", "time_ms"}``; ``FILE.json`` is a JSON
  list of 4×4 poses (base frame), e.g. ``arm_bridge/examples/targets.json``.
* ``clear-fault [session args]`` — clear the arm's latched fault (operator action, the
  ``arm/clear_fault`` queryable); prints the answer, exits 1 when no arm answered or it failed.
* ``calibrate-hand-eye SESSION.mcap [--camera CAM.toml] [--json]`` — ``T_flange_camera`` per
  hand-eye method with residuals (needs ``[calib]``; see docs/calibration.md).

Each subcommand is one ``_cmd_<name>(ns)`` plus its parser in :func:`build_parser`, registered in
``COMMANDS``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from plantnbv.arm_bridge.arm import ARMS
from plantnbv.arm_bridge.config import load_bridge_config
from plantnbv.arm_bridge.errors import ArmConfigError, IKError
from plantnbv.arm_bridge.model import N_JOINTS, WamModel
from plantnbv.common.cli_util import add_common_args, run_main, setup_logging


def _parse_pose_json(text: str) -> list:
    try:
        T = np.asarray(json.loads(text), dtype=np.float64)
    except (json.JSONDecodeError, ValueError, TypeError) as exc:
        raise ArmConfigError(f"--start-camera-pose must be a JSON 4x4 matrix: {exc}") from None
    if T.shape not in ((4, 4), (16,)):
        raise ArmConfigError(f"--start-camera-pose must be 4x4, got shape {T.shape}")
    return T.reshape(4, 4).tolist()


def _cmd_fk(ns) -> int:
    from plantnbv.arm_bridge.kinematics import fk

    if len(ns.q) != N_JOINTS:
        raise ArmConfigError(
            f"fk needs {N_JOINTS} joint values Q1 … Q{N_JOINTS} [rad], got {len(ns.q)}"
        )
    cfg = load_bridge_config(ns.config)
    wam = WamModel(cfg.model)
    q = np.array(ns.q, dtype=np.float64)
    T_f, T_c = fk(wam, q)
    out = {"T_base_flange": T_f.tolist(), "T_base_camera": T_c.tolist()}
    if ns.json:
        print(json.dumps(out))
    else:
        print("T_base_flange =\n", np.array2string(T_f, precision=5))
        print("T_base_camera =\n", np.array2string(T_c, precision=5))
        bad = wam.limit_violations(q)
        if bad:
            print("warning: outside joint limits: " + "; ".join(bad), file=sys.stderr)
    return 0


def _cmd_ik(ns) -> int:
    from plantnbv.arm_bridge.ik import solve_ik
    from plantnbv.arm_bridge.kinematics import frame_pose, pose_error

    cfg = load_bridge_config(ns.config)
    wam = WamModel(cfg.model)
    try:
        with open(ns.targets) as fh:
            targets = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise ArmConfigError(f"--targets {ns.targets!r}: cannot read a JSON list: {exc}") from None
    if not isinstance(targets, list):
        raise ArmConfigError(f"--targets {ns.targets!r} must hold a JSON list of 4x4 matrices")
    seed = np.array(ns.seed if ns.seed else cfg.node.start_q_rad, dtype=np.float64)
    rng = np.random.default_rng(cfg.node.ik_seed)
    # An offline answer must not depend on how busy the machine is: the live bridge's budget
    # ([ik] time_budget_s) bounds a real-time step, this command's bounds a hang.
    ik_cfg = dataclasses.replace(cfg.ik, time_budget_s=ns.time_budget_s)
    results = []
    for i, raw in enumerate(targets):
        T = np.asarray(raw, dtype=np.float64) if isinstance(raw, list) else np.zeros(0)
        t0 = time.perf_counter()
        entry: dict = {"ok": False, "q": None}
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            entry.update(position_error_m=None, rotation_error_rad=None, time_ms=0.0)
            entry["error"] = f"target {i} is not a finite 4x4 matrix"
            results.append(entry)
            continue
        try:
            r = solve_ik(wam, T, seed, ik_cfg, ns.frame, rng)
            dt = (time.perf_counter() - t0) * 1e3
            ep, er = pose_error(frame_pose(wam, r.q, ns.frame), T)
            entry = {
                "ok": True,
                "q": r.q.tolist(),
                "position_error_m": ep,
                "rotation_error_rad": er,
            }
            entry["time_ms"] = dt
        except IKError as exc:
            dt = (time.perf_counter() - t0) * 1e3
            entry.update(
                position_error_m=exc.position_error_m,
                rotation_error_rad=exc.rotation_error_rad,
                time_ms=dt,
            )
        results.append(entry)
    if ns.json:
        print(json.dumps(results))
    else:
        for i, e in enumerate(results):
            print(
                f"{i}: ok={e['ok']} pos={e['position_error_m']} rot={e['rotation_error_rad']} "
                f"t={e['time_ms']:.2f} ms q={e['q']}"
            )
    return 0 if all(e["ok"] for e in results) else 1


def _overrides(ns) -> dict:
    ov = {}
    if getattr(ns, "start_camera_pose", None):
        ov["node.start_camera_pose"] = _parse_pose_json(ns.start_camera_pose)
    if getattr(ns, "start_q", None):
        ov["node.start_q_rad"] = list(ns.start_q)
    if getattr(ns, "allowed_planner", None):
        ov["safety.allowed_planners"] = list(ns.allowed_planner)
    if getattr(ns, "goal_timeout_s", None) is not None:
        ov["safety.goal_timeout_s"] = ns.goal_timeout_s
    return ov


def _cmd_run(ns) -> int:
    from plantnbv.arm_bridge.node import ArmBridgeNode
    from plantnbv.common.session import SessionConfig

    setup_logging(ns.log_level)
    from plantnbv.arm_bridge.urdf import robot_description
    from plantnbv.common.ros2.mirror import mirrored

    cfg = load_bridge_config(ns.config, _overrides(ns))
    # driver options of the "ROS 2 arm" group; drivers that do not use them ignore them
    options = {"controller": ns.controller, "joint_states_topic": ns.joint_states_topic}
    node = ArmBridgeNode(
        cfg, SessionConfig.from_args(ns), arm_kind=ns.arm, cell=ns.cell, arm_options=options
    )
    robot = robot_description(cfg.model.T_flange_camera, cfg.model.T_world_base, ns.cell)
    with mirrored(ns.ros2, node.session, ns.cell, "arm", ["arm"], robot=robot):
        node.run()
    return 0


def _cmd_wam_sim(ns) -> int:
    from plantnbv.arm_bridge.sim_wam import SimWAM
    from plantnbv.arm_bridge.zenoh_arm import run_wam_sim
    from plantnbv.common.node import Node
    from plantnbv.common.session import SessionConfig

    setup_logging(ns.log_level)
    cfg = load_bridge_config(ns.config, _overrides(ns))
    wam = WamModel(cfg.model)
    q0 = wam.clamp_to_limits(cfg.node.start_q_rad)
    sim = SimWAM(q0, cfg.sim, wam.lower_rad, wam.upper_rad, threaded=True)
    node = Node("wam_sim", SessionConfig.from_args(ns), ns.cell, config=cfg.as_dict())
    try:
        run_wam_sim(node, sim, rate_hz=ns.rate_hz)
    finally:
        node.close()
    return 0


def _cmd_clear_fault(ns) -> int:
    from plantnbv.common import codec
    from plantnbv.common.errors import MessageError
    from plantnbv.common.keys import Keys
    from plantnbv.common.messages import Status
    from plantnbv.common.session import SessionConfig, open_session

    setup_logging(ns.log_level)
    key = Keys(ns.cell).arm_clear_fault
    session = open_session(SessionConfig.from_args(ns))
    answers: list[Status] = []
    deadline = time.monotonic() + ns.timeout_s
    try:
        # A fresh session may ask before its routes reach the bridge: ask again until answered
        # (clearing is idempotent) or the timeout.
        while not answers and time.monotonic() < deadline:
            wait_s = max(0.1, min(5.0, deadline - time.monotonic()))
            for reply in session.get(key, timeout=wait_s):
                if reply.ok is None:
                    continue
                try:
                    answers.append(codec.decode(reply.ok.payload.to_bytes(), Status))
                except MessageError as exc:
                    print(f"bad reply on {key}: {exc}", file=sys.stderr)
            if not answers:
                time.sleep(0.2)
    finally:
        session.close()
    if not answers:
        print(f"no arm bridge answered on {key} within {ns.timeout_s:g} s", file=sys.stderr)
        return 1
    for st in answers:
        print(f"{st.node}: {st.state}: {st.message}")
    return 0 if all(st.state != "error" for st in answers) else 1


def _cmd_calibrate_hand_eye(ns) -> int:
    from plantnbv.arm_bridge.hand_eye import cmd_calibrate_hand_eye

    return cmd_calibrate_hand_eye(ns)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plantnbv-arm", description="plantnbv arm bridge (Barrett WAM)"
    )
    sub = p.add_subparsers(dest="cmd", required=True)

    run = sub.add_parser("run", help="run the arm-bridge node")
    run.add_argument("--arm", choices=ARMS.kinds(), default="sim", help="arm driver (default: sim)")
    from plantnbv.common.ros2.mirror import ROS2_HELP

    run.add_argument("--ros2", action="store_true", help=ROS2_HELP)
    g = run.add_argument_group("ROS 2 arm (--arm ros2: a ros2_control joint_trajectory_controller)")
    g.add_argument(
        "--controller",
        default="/joint_trajectory_controller",
        help="controller node; setpoints go to its ~/joint_trajectory (default: %(default)s)",
    )
    g.add_argument(
        "--joint-states-topic",
        default="/joint_states",
        help="sensor_msgs/JointState topic (default: %(default)s)",
    )
    run.add_argument(
        "--config",
        help="TOML/JSON config file (sections: node, model, ik, trajectory, safety, sim)",
    )
    run.add_argument(
        "--start-camera-pose", help="JSON 4x4 T_world_camera start pose (solved by IK)"
    )
    run.add_argument(
        "--start-q", type=float, nargs=N_JOINTS, metavar="Q", help="start configuration [rad]"
    )
    run.add_argument(
        "--allowed-planner", action="append", help="accepted NBVGoal.planner_id (repeatable)"
    )
    run.add_argument("--goal-timeout-s", type=float, help="refuse goals older than this [s]")
    add_common_args(run)

    sim = sub.add_parser("wam-sim", help="run a simulated WAM as its own process")
    sim.add_argument("--config", help="TOML/JSON config file (uses sections node, model, sim)")
    sim.add_argument(
        "--start-q", type=float, nargs=N_JOINTS, metavar="Q", help="start configuration [rad]"
    )
    sim.add_argument(
        "--rate-hz", type=float, default=200.0, help="JointState rate [Hz] (default 200)"
    )
    add_common_args(sim)

    f = sub.add_parser("fk", help="forward kinematics of flange and camera")
    f.add_argument(
        "q", type=float, nargs="*", metavar="Q", help=f"the {N_JOINTS} joint positions [rad]"
    )
    f.add_argument("--json", action="store_true", help="print JSON")
    f.add_argument("--config", help="config file (model section: camera mount)")

    ik = sub.add_parser("ik", help="inverse kinematics of targets from a JSON file")
    ik.add_argument(
        "--targets",
        required=True,
        help="JSON list of 4x4 target poses (base frame), e.g. arm_bridge/examples/targets.json",
    )
    ik.add_argument("--json", action="store_true", help="print JSON")
    ik.add_argument(
        "--frame",
        choices=["flange", "camera"],
        default="flange",
        help="target frame (default flange)",
    )
    ik.add_argument(
        "--seed",
        type=float,
        nargs=N_JOINTS,
        metavar="Q",
        help="IK seed [rad] (default: start pose)",
    )
    ik.add_argument("--config", help="config file (model, ik, node sections)")
    ik.add_argument(
        "--time-budget-s",
        type=float,
        default=2.0,
        help="wall-clock budget per target over all restarts [s] (default 2; the restart count "
        "[ik] max_restarts bounds the work, so a busy machine does not change the answer)",
    )

    cf = sub.add_parser(
        "clear-fault", help="clear the arm's latched fault (operator action over Zenoh)"
    )
    cf.add_argument(
        "--timeout-s", type=float, default=10.0, help="wait this long for the answer [s]"
    )
    add_common_args(cf)

    from plantnbv.arm_bridge.hand_eye import add_hand_eye_parser

    add_hand_eye_parser(sub)
    return p


COMMANDS = {
    "run": _cmd_run,
    "wam-sim": _cmd_wam_sim,
    "fk": _cmd_fk,
    "ik": _cmd_ik,
    "clear-fault": _cmd_clear_fault,
    "calibrate-hand-eye": _cmd_calibrate_hand_eye,
}


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return run_main(COMMANDS[ns.cmd], ns)


if __name__ == "__main__":
    sys.exit(main())
