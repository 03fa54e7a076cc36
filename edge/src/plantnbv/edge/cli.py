"""``plantnbv-edge``: the camera-side process and its offline tools.

Subcommands:

* ``run``      — the edge node: a camera source → flags → Frames on Zenoh.
* ``filter``   — flags for a frame stored in an .npz file (offline, no Zenoh).
* ``snapshot`` — render one simulated frame to .npz and PNG (needs ``plantnbv-edge[sim]``).
* ``calibrate-intrinsics`` — K and distortion from a ChArUco session (needs ``[calib]``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.cli_util import add_common_args, add_log_level_arg, run_main, setup_logging
from plantnbv.common.errors import ConfigError
from plantnbv.common.frames import FrameError, read_frame_npz
from plantnbv.common.session import SessionConfig
from plantnbv.edge.camera import CAMERAS
from plantnbv.edge.camera_sim import import_sim
from plantnbv.edge.config import (
    build_edge_config,
    flags_of_arrays,
    load_file,
    make_filter_params,
    with_world_box,
)
from plantnbv.edge.errors import InputError
from plantnbv.edge.filters import flag_counts
from plantnbv.edge.node import EdgeNode
from plantnbv.edge.snapshot import snapshot_with_jump_edges

NPZ_REQUIRED = ("depth_m", "amplitude", "K", "T_world_camera")


def _add_scene_parser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, help: str, description: str
) -> argparse.ArgumentParser:
    """Subcommand ``name`` on one simulated scene: ``--scene`` (required), ``--seed``, ``--log-level``."""
    p = sub.add_parser(name, help=help, description=description)
    p.add_argument("--scene", required=True, help="scene name (occlusion, ambiguity, ...)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (0)")
    add_log_level_arg(p, default="warning")
    return p


def _add_filter_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("filters (override the config file)")
    g.add_argument("--threshold-deg", type=float, help="jump-edge grazing threshold [deg] (12)")
    g.add_argument("--neighbourhood", type=int, choices=[4, 8], help="neighbours tested (8)")
    g.add_argument(
        "--aggregation",
        choices=["both", "any", "all", "nearer", "farther"],
        help="how neighbours combine (both: a grazing neighbour nearer and one farther)",
    )
    g.add_argument("--min-jump-m", type=float, help="minimum step along the ray [m] (0.003)")
    g.add_argument("--no-isolated", action="store_true", help="do not flag lone flying pixels")
    g.add_argument(
        "--noise-sigmas",
        type=float,
        help="a jump must exceed this many σ of the depth noise measured from the amplitude "
        "(3; 0: off)",
    )
    g.add_argument(
        "--box",
        type=float,
        nargs=6,
        metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
        help="plant bounding box [m]; points outside get OUT_OF_BOX",
    )
    g.add_argument("--box-frame", choices=["world", "camera"], help="frame of --box (world)")
    g.add_argument("--min-amplitude", type=float, help="LOW_AMPLITUDE below this (0: off)")
    g.add_argument("--saturation-amplitude", type=float, help="SATURATED at/above this")


def _filter_overrides(ns: argparse.Namespace) -> dict:
    out = {
        "threshold_deg": ns.threshold_deg,
        "neighbourhood": ns.neighbourhood,
        "aggregation": ns.aggregation,
        "min_jump_m": ns.min_jump_m,
        "isolated": False if ns.no_isolated else None,
        "noise_sigmas": ns.noise_sigmas,
        "box_frame": ns.box_frame,
        "min_amplitude": ns.min_amplitude,
        "saturation_amplitude": ns.saturation_amplitude,
    }
    if ns.box is not None:
        out["box_min_m"] = tuple(ns.box[:3])
        out["box_max_m"] = tuple(ns.box[3:])
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plantnbv-edge",
        description="plantnbv camera-side process: ToF camera sources, jump-edge and "
        "bounding-box filter, frames over Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="run the edge node (camera -> flags -> Frames on plantnbv/<cell>/camera/frame)",
        description="Stream filtered ToF frames on plantnbv/<cell>/camera/frame, stamped with "
        "the camera pose of the latest arm state (plantnbv/<cell>/arm/state).",
    )
    run.add_argument("--camera", choices=CAMERAS.kinds(), help="camera source (sim)")
    run.add_argument("--ros2", action="store_true", help=_ros2_help())
    run.add_argument("--config", metavar="FILE", help="edge config file (TOML or JSON)")
    run.add_argument("--rate", type=float, dest="rate_hz", help="frame rate [Hz] (30)")
    run.add_argument("--camera-id", help="camera name in the frames")
    g = run.add_argument_group("simulator (--camera sim)")
    g.add_argument("--scene", help="scene name or scene file (occlusion)")
    g.add_argument("--seed", type=int, help="scene seed (0)")
    g.add_argument("--no-noise", action="store_true", help="render without phase noise")
    g.add_argument("--camera-file", help="camera model file (default: CamCube 3.0)")
    g.add_argument("--plant-index", type=int, help="plant whose start view and box are used (0)")
    g.add_argument(
        "--no-scene-box", action="store_true", help="do not use the plant's box as the filter box"
    )
    g = run.add_argument_group("replay (--camera replay)")
    g.add_argument("--file", help="MCAP recording to replay")
    g.add_argument("--fast", action="store_true", help="as fast as possible, not recorded timing")
    g.add_argument("--loop", action="store_true", help="start again at the end")
    g = run.add_argument_group("ROS 2 camera (--camera ros2, over rmw_zenoh)")
    g.add_argument("--depth-topic", help="depth sensor_msgs/Image, 32FC1 [m] or 16UC1 [mm]")
    g.add_argument("--info-topic", help="sensor_msgs/CameraInfo of the depth image")
    g.add_argument("--amplitude-topic", help="amplitude / IR sensor_msgs/Image (optional)")
    g = run.add_argument_group("pose")
    g.add_argument(
        "--pose-source",
        choices=["auto", "arm", "camera"],
        help="where the frame pose comes from (auto: arm state, else the camera's own)",
    )
    g.add_argument("--settle-time-s", type=float, help="arm still this long = settled [s] (0.3)")
    _add_filter_args(run)
    add_common_args(run)

    flt = sub.add_parser(
        "filter",
        help="flag jump-edge, out-of-box, low-amplitude, saturated pixels of an .npz frame",
        description="Read IN.npz (depth_m HxW float32 [m, z along the optical axis, NaN "
        "invalid], amplitude HxW, K 3x3, T_world_camera 4x4, optional distortion, saturated) "
        "and write OUT.npz with the same arrays plus flags (HxW uint8: 1 VALID, 2 JUMP_EDGE, "
        "4 OUT_OF_BOX, 8 LOW_AMPLITUDE, 16 SATURATED).",
    )
    flt.add_argument("input", metavar="IN.npz")
    flt.add_argument("-o", "--output", required=True, metavar="OUT.npz")
    flt.add_argument("--config", metavar="FILE", help="config file with a [filter] table")
    flt.add_argument("--json", action="store_true", help="print the flag counts as JSON")
    flt.add_argument(
        "--no-file-box",
        action="store_true",
        help="ignore a box_world array in the file (used as the plant box when no --box is given)",
    )
    _add_filter_args(flt)
    add_log_level_arg(flt, default="warning")

    snap = _add_scene_parser(
        sub,
        "snapshot",
        help="render one simulated frame to .npz (and PNG); needs plantnbv-edge[sim]",
        description="Render one frame of a simulated scene: FRAME.npz with depth_m, amplitude, "
        "K, T_world_camera, gt_leaf_id, gt_mixed (see the simulator), and with --png a figure "
        "of depth, amplitude, the mixed-pixel mask and the detected jump-edge pixels.",
    )
    snap.add_argument(
        "--pose", metavar="T.json", help="4x4 T_world_camera as JSON (default: start)"
    )
    snap.add_argument("-o", "--output", required=True, metavar="FRAME.npz")
    snap.add_argument("--png", metavar="FIG.png", help="also write the figure")
    snap.add_argument("--camera-file", help="camera model file (default: CamCube 3.0)")
    sp = _add_scene_parser(
        sub,
        "start-pose",
        help="print a simulated scene's start view (4x4 T_world_camera, JSON); needs [sim]",
        description="The paper's initial placement for a simulated scene: the camera 15-20 cm "
        "from the plant's region of interest, as a JSON 4x4 T_world_camera. Give it to the arm "
        "bridge so that the arm starts there: plantnbv-arm run --arm sim --start-camera-pose "
        '"$(plantnbv-edge start-pose --scene occlusion)".',
    )
    sp.add_argument("--plant-index", type=int, default=0, help="plant of a tray (0)")
    from plantnbv.edge.calibration import add_intrinsics_parser

    add_intrinsics_parser(sub)
    return parser


def cmd_start_pose(ns: argparse.Namespace) -> int:

    sim = import_sim()
    scene = sim.make_scene(ns.scene, seed=ns.seed)
    if not 0 <= ns.plant_index < len(scene.plants):
        raise InputError(
            f"--plant-index {ns.plant_index}: scene {ns.scene!r} has {len(scene.plants)} plants"
        )
    T = scene.plants[ns.plant_index].start_pose_world_camera
    print(json.dumps(np.asarray(T).tolist()))
    return 0


# --- filter ------------------------------------------------------------------------------------


def load_frame_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a frame .npz; raises InputError naming a missing key."""
    try:
        data = read_frame_npz(path)
    except FrameError as exc:
        raise InputError(str(exc)) from None
    missing = [k for k in NPZ_REQUIRED if k not in data]
    if missing:
        raise InputError(
            f"{str(path)!r} lacks {missing}; an edge frame .npz holds {list(NPZ_REQUIRED)} "
            "(+ optional distortion, saturated)"
        )
    return data


def cmd_filter(ns: argparse.Namespace) -> int:

    file_cfg = load_file(ns.config)
    base = file_cfg.get("filter", file_cfg) if ns.config else {}
    if not isinstance(base, dict):
        raise ConfigError("the config's 'filter' must be a table")
    merged = dict(base)
    merged.update({k: v for k, v in _filter_overrides(ns).items() if v is not None})
    params = make_filter_params(merged)
    data = load_frame_npz(ns.input)
    box_note = ""
    if not params.has_box and not ns.no_file_box and "box_world" in data:
        # A snapshot carries its plant's box (world frame): use it, as the live sim camera does.
        params = with_world_box(params, data["box_world"])
        box_note = " (plant box from the file's box_world)"
    flags = flags_of_arrays(data, params)
    out: dict[str, Any] = dict(data)
    out["flags"] = flags
    out_path = Path(ns.output)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_path, **out)
    counts = flag_counts(flags)
    if ns.json:
        print(json.dumps({"output": str(out_path), "counts": counts, "params": params.to_dict()}))
    else:
        print(
            f"wrote {out_path}: "
            + ", ".join(f"{k} {v}" for k, v in counts.items())
            + f" of {flags.size} pixels{box_note}"
        )
    return 0


# --- snapshot ----------------------------------------------------------------------------------


def cmd_snapshot(ns: argparse.Namespace) -> int:

    snapshot_with_jump_edges(
        scene=ns.scene,
        seed=ns.seed,
        pose_path=ns.pose,
        out_npz=ns.output,
        png_path=ns.png,
        camera_file=ns.camera_file,
    )
    print(f"wrote {ns.output}" + (f" and {ns.png}" if ns.png else ""))
    return 0


# --- run ---------------------------------------------------------------------------------------


def cmd_run(ns: argparse.Namespace) -> int:

    cfg = build_edge_config(
        load_file(ns.config),
        filter_overrides=_filter_overrides(ns),
        camera=ns.camera,
        rate_hz=ns.rate_hz,
        camera_id=ns.camera_id,
        scene=ns.scene,
        seed=ns.seed,
        noise=False if ns.no_noise else None,
        camera_file=ns.camera_file,
        plant_index=ns.plant_index,
        box_from_scene=False if ns.no_scene_box else None,
        file=ns.file,
        fast=True if ns.fast else None,
        loop=True if ns.loop else None,
        pose_source=ns.pose_source,
        settle_time_s=ns.settle_time_s,
        depth_topic=ns.depth_topic,
        info_topic=ns.info_topic,
        amplitude_topic=ns.amplitude_topic,
    )
    edge = EdgeNode(cfg, SessionConfig.from_args(ns), ns.cell)
    from plantnbv.common.ros2.mirror import mirrored

    with mirrored(ns.ros2, edge.node.session, ns.cell, "edge", ["camera"]):
        return edge.run()


def _ros2_help() -> str:
    from plantnbv.common.ros2.mirror import ROS2_HELP

    return ROS2_HELP


def _cmd_calibrate_intrinsics(ns: argparse.Namespace) -> int:
    from plantnbv.edge.calibration import cmd_calibrate_intrinsics

    return cmd_calibrate_intrinsics(ns)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    setup_logging(ns.log_level)
    handler = {
        "run": cmd_run,
        "filter": cmd_filter,
        "snapshot": cmd_snapshot,
        "start-pose": cmd_start_pose,
        "calibrate-intrinsics": _cmd_calibrate_intrinsics,
    }[ns.command]
    return run_main(handler, ns)


if __name__ == "__main__":
    sys.exit(main())
