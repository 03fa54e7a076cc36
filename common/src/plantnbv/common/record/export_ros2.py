"""``plantnbv-record export-ros2 IN.mcap -o OUT.mcap``: a recording as a ROS 2 bag (MCAP).

The output is what ``ros2 bag record`` writes with the MCAP storage plugin, so that
``ros2 bag info/play`` and Foxglove open it natively: header profile ``ros2``; one schema per
type with encoding ``ros2msg`` and the type's ``.msg`` text plus its nested definitions
(``rosbags`` ``generate_msgdef``); channels with message encoding ``cdr``. Topics and types are
the live mirror's (:mod:`plantnbv.common.ros2.mirror`, docs/ros2.md): one PointCloud2, depth and
amplitude Image and CameraInfo per Frame, one JointState and /tf per ArmState, one PoseStamped per
NBVGoal, one JointTrajectory per JointTrajectory; header stamps are the source stamps, log times
the recording's. When the arm's status config gives its mount (and ``plantnbv-arm`` is
installed), the file also carries ``/robot_description`` (the WAM URDF), ``/tf_static`` and the
per-joint transforms on ``/tf``, so that Foxglove draws the arm.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from pathlib import Path

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.keys import cell_of
from plantnbv.common.messages import Status
from plantnbv.common.record.errors import RecordError
from plantnbv.common.record.reader import RAW_ENCODING, iter_channel_messages
from plantnbv.common.record.viewing import find_pose
from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2.mirror import TOPIC_TYPES, CellConverter, RobotDescription, topic_names

log = logging.getLogger(__name__)
PROFILE = "ros2"


@dataclasses.dataclass
class ExportReport:
    """What an export wrote."""

    output: Path
    messages: int = 0
    per_topic: Counter = dataclasses.field(default_factory=Counter)
    skipped: int = 0  # raw messages without a ROS 2 topic (Status, Segmentation, ...)
    bad: int = 0  # raw messages that did not decode
    robot_description: bool = False


def companion_path(path: str | Path) -> Path:
    """``session.mcap`` → ``session.ros2.mcap`` (the ``plantnbv-record --ros2`` companion)."""
    p = Path(path)
    return p.with_name(p.stem + ".ros2" + p.suffix)


def robot_for(cell: str, status_config: dict) -> RobotDescription | None:
    """The WAM's description from an arm status config, or None (no mount, or no plantnbv-arm)."""
    H = find_pose(status_config, "T_flange_camera")
    if H is None:
        return None
    B = find_pose(status_config, "T_world_base")
    try:
        from plantnbv.arm_bridge.urdf import robot_description
    except ImportError:
        log.info("plantnbv-arm is not installed: no /robot_description in the export")
        return None
    return robot_description(H, np.eye(4) if B is None else B, cell)


def _arm_configs(path: Path) -> dict[str, dict]:
    """First pass: the last arm status config of each cell."""
    out: dict[str, dict] = {}
    for ch, rec in iter_channel_messages(path, warn=lambda _m: None):
        if ch.message_encoding != RAW_ENCODING or not ch.topic.endswith("/arm/status"):
            continue
        try:
            st = codec.decode(rec.data, Status)
        except MessageError:
            continue
        out[cell_of(ch.topic) or "default"] = st.config
    return out


def export_ros2(src: str | Path, dst: str | Path, compression: str = "zstd") -> ExportReport:
    """Convert a plantnbv recording into a ROS 2 MCAP file (see the module docstring).

    Args:
        src: the plantnbv MCAP recording (a truncated one is read as far as it goes).
        dst: the output file.
        compression: chunk compression, ``zstd``, ``lz4`` or ``none``.

    Raises:
        RecordError: the input is not readable or the output cannot be written.
    """
    from mcap.writer import CompressionType, Writer

    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise RecordError(f"input recording {str(src)!r} does not exist")
    if src.resolve() == dst.resolve():
        raise RecordError("export-ros2 must not overwrite its input")
    configs = _arm_configs(src)
    converters: dict[str, CellConverter] = {}
    report = ExportReport(dst)
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        fh = open(dst, "wb")  # noqa: SIM115 - closed in finally
    except OSError as exc:
        raise RecordError(f"cannot write {str(dst)!r}: {exc}") from None
    try:
        w = Writer(fh, compression=CompressionType[compression.upper()])
        w.start(profile=PROFILE, library="plantnbv-record export-ros2")

        def channel(topic: str, type_name: str) -> int:
            cid = channels.get(topic)
            if cid is None:
                sid = schemas.get(type_name)
                if sid is None:
                    sid = w.register_schema(type_name, "ros2msg", rt.msgdef(type_name).encode())
                    schemas[type_name] = sid
                cid = w.register_channel(topic, "cdr", sid)
                channels[topic] = cid
            return cid

        def write(cell: str, items, log_time: int) -> None:
            names = topic_names(cell)
            for name, msg, ns in items:
                data = rt.serialize(msg)
                w.add_message(channel(names[name], TOPIC_TYPES[name]), log_time, data, ns)
                report.messages += 1
                report.per_topic[names[name]] += 1

        for ch, rec in iter_channel_messages(src):
            if ch.message_encoding != RAW_ENCODING:
                continue  # viewing channels are derived data
            cell = cell_of(ch.topic) or "default"
            conv = converters.get(cell)
            if conv is None:
                robot = robot_for(cell, configs[cell]) if cell in configs else None
                conv = converters[cell] = CellConverter(cell, robot)
                if robot is not None:
                    write(cell, conv.robot_items(rec.log_time), rec.log_time)
                    report.robot_description = True
            try:
                msg = codec.decode(rec.data)
            except MessageError:
                report.bad += 1
                continue
            items = conv.convert(msg)
            if not items:
                report.skipped += 1
                continue
            write(cell, items, rec.log_time)
        w.finish()
    except OSError as exc:
        raise RecordError(f"cannot write {str(dst)!r}: {exc}") from None
    finally:
        fh.close()
    return report
