"""``plantnbv-record``: record a session; ``info`` and ``recover`` subcommands.

Usage::

    plantnbv-record -o session.mcap [--keys 'plantnbv/**'] [--exclude KEYEXPR ...]
        [--split-size MB] [--split-duration S] [--no-viewing] [--metadata KEY=VALUE ...]
        [--foxglove-server HOST:PORT] [--duration S] [--ros2] [session flags]
    plantnbv-record info session.mcap [--json]
    plantnbv-record recover BROKEN.mcap -o FIXED.mcap
    plantnbv-record export-ros2 session.mcap -o session.ros2.mcap
"""

from __future__ import annotations

import argparse
import json
import sys

from plantnbv.common.cli_util import (
    ValueOption,
    add_common_args,
    add_key_filter_args,
    add_value_args,
    config_from_args,
    run_main,
    setup_logging,
)
from plantnbv.common.errors import ConfigError
from plantnbv.common.session import SessionConfig

SUBCOMMANDS = ("info", "recover", "export-ros2")


def _record_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plantnbv-record",
        description=(
            "Record every plantnbv Zenoh sample to MCAP (raw msgpack channels, bytes unchanged, "
            "plus Foxglove viewing channels). Subcommands: `plantnbv-record info FILE [--json]`, "
            "`plantnbv-record recover BROKEN.mcap -o FIXED.mcap`, "
            "`plantnbv-record export-ros2 IN.mcap -o OUT.mcap` (a ROS 2 bag). Without --connect/"
            "--listen/--zenoh-config it connects to tcp/127.0.0.1:7447, where `plantnbv demo` and "
            "`plantnbv launch --file deploy/one-host.toml` listen."
        ),
    )
    p.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="output file")
    add_key_filter_args(
        p,
        "key expression to record (repeatable; default: plantnbv/**)",
        "key expression not to record (repeatable)",
    )
    p.add_argument(
        "--no-viewing", action="store_true", help="raw channels only, no Foxglove viewing channels"
    )
    p.add_argument(
        "--metadata",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="file-level metadata, e.g. scene=occlusion seed=3 (repeatable)",
    )
    p.add_argument(
        "--foxglove-server",
        metavar="HOST:PORT",
        help="serve the viewing channels live over WebSocket",
    )
    add_value_args(p, _RECORD_VALUES)
    p.add_argument(
        "--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression"
    )
    p.add_argument(
        "--record-own-status", action="store_true", help="also record this recorder's own status"
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="also write a ROS 2 bag (profile ros2, ros2msg/cdr) of each file as FILE.ros2.mcap "
        "when the recording ends (docs/ros2.md)",
    )
    add_common_args(p)
    return p


_RECORD_VALUES: list[ValueOption] = [
    ("--split-size", float, None, "split_size_mb", "MB", "start a new file at this size"),
    ("--split-duration", float, None, "split_duration_s", "S", "start a new file after S seconds"),
    ("--duration", float, None, "duration_s", "S", "stop after S seconds"),
    ("--chunk-size", int, 1024, "chunk_size_kb", "KB", "MCAP chunk size (default: 1024 KiB)"),
    (
        "--view-max-rate",
        float,
        0.0,
        "view_max_rate_hz",
        "HZ",
        "at most HZ frame views (point cloud, image) per second (default 0: every frame)",
    ),
    (
        "--flush-interval",
        float,
        0.5,
        "flush_interval_s",
        "S",
        "close the chunk and flush at least this often: bounds what a crash loses (default: 0.5)",
    ),
]


def _parse_metadata(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k:
            raise ConfigError(f"--metadata {it!r} must be KEY=VALUE")
        out[k] = v
    return out


def _record(argv: list[str]) -> int:
    ns = _record_parser().parse_args(argv)
    setup_logging(ns.log_level)
    from plantnbv.common.record.recorder import Recorder, RecorderConfig

    cfg = config_from_args(
        RecorderConfig,
        ns,
        keys=tuple(ns.keys) if ns.keys else RecorderConfig.__dataclass_fields__["keys"].default,
        exclude=tuple(ns.exclude),
        viewing=not ns.no_viewing,
        metadata=_parse_metadata(ns.metadata),
    )
    rec = Recorder(cfg, SessionConfig.from_args_or_local(ns), cell=ns.cell)
    try:
        rec.run()
    finally:
        rec.close()
    if ns.ros2:
        from plantnbv.common.record.export_ros2 import companion_path, export_ros2

        for f in rec.files:
            rep = export_ros2(f, companion_path(f))
            print(f"wrote {rep.messages} ROS 2 messages to {rep.output}")
    return 1 if rec.state == "error" else 0


def _info(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="plantnbv-record info", description="Summarise a recording.")
    p.add_argument("file", help="the MCAP file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    ns = p.parse_args(argv)
    from plantnbv.common.record.info import format_info, session_info

    info = session_info(ns.file)
    print(json.dumps(info, indent=2) if ns.json else format_info(info))
    return 0


def _recover(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="plantnbv-record recover",
        description="Rewrite a recording cut short (missing footer/summary, truncated chunk) into a valid file.",
    )
    p.add_argument("file", help="the damaged MCAP file")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap", help="output file")
    ns = p.parse_args(argv)
    from plantnbv.common.record.recover import recover

    rep = recover(ns.file, ns.output, warn=lambda m: print(f"warning: {m}", file=sys.stderr))
    print(
        f"recovered {rep.messages} messages on {rep.channels} channels"
        f" ({rep.metadata} metadata records) into {ns.output}"
    )
    return 0


def _export_ros2(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="plantnbv-record export-ros2",
        description="Write a recording as a ROS 2 bag: MCAP profile ros2, ros2msg schemas, cdr "
        "messages (PointCloud2, Image, CameraInfo, TFMessage, JointState, PoseStamped, "
        "JointTrajectory, the URDF on /robot_description), for ros2 bag info/play and Foxglove.",
    )
    p.add_argument("file", help="the plantnbv MCAP recording")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="output file")
    p.add_argument(
        "--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression"
    )
    p.add_argument("--json", action="store_true", help="print the per-topic counts as JSON")
    ns = p.parse_args(argv)
    from plantnbv.common.record.export_ros2 import export_ros2

    rep = export_ros2(ns.file, ns.output, compression=ns.compression)
    if ns.json:
        print(
            json.dumps(
                {
                    "output": str(rep.output),
                    "messages": rep.messages,
                    "topics": dict(rep.per_topic),
                    "skipped": rep.skipped,
                    "bad": rep.bad,
                    "robot_description": rep.robot_description,
                }
            )
        )
    else:
        print(f"wrote {rep.messages} ROS 2 messages on {len(rep.per_topic)} topics to {rep.output}")
    return 0


def _main(argv: list[str]) -> int:
    if argv and argv[0] == "export-ros2":
        return _export_ros2(argv[1:])
    if argv and argv[0] == "info":
        return _info(argv[1:])
    if argv and argv[0] == "recover":
        return _recover(argv[1:])
    return _record(argv)


def main(argv: list[str] | None = None) -> int:
    """Console entry point of ``plantnbv-record``."""
    return run_main(_main, list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
