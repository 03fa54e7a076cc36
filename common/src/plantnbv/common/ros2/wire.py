"""The rmw_zenoh wire format as pure functions: key expressions, attachments, gids, tokens, QoS.

Facts from rmw_zenoh's sources (``docs/design.md``, ``liveliness_utils.cpp``,
``attachment_helpers.cpp``, ``qos.cpp``); docs/ros2.md, "Wire format", has the details:

* data key ``<domain>/<topic without leading/trailing '/'>/<pkg>::msg::dds_::<Type>_/RIHS01_<hex>``;
* attachment of every sample: int64 LE sequence number (from 1), int64 LE source timestamp [ns],
  then the gid as a zenoh-ext sequence (``0x10`` + 16 bytes): 33 bytes;
* liveliness tokens ``@ros2_lv/<dom>/<zid>/<nid>/<id>/<NN|MP|MS>/<enclave>/<ns>/<node>[/...]``
  with every ``/`` of a name written ``%`` and an empty name written ``%``;
* QoS ``R:D:H,depth:DLs,DLns:LSs,LSns:LV,LVs,LVns``, each field empty when it equals rmw_zenoh's
  default (reliable, volatile, keep-last, depth 42, infinite deadline/lifespan, automatic).
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
from dataclasses import dataclass

from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.ros2.types import dds_type_name, type_hash

LIVELINESS_ROOT = "@ros2_lv"
ATTACHMENT_SIZE = 33
GID_SIZE = 16
_NAME = re.compile(r"^[A-Za-z_~{}][A-Za-z0-9_/~{}]*$")

# rmw enums (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
_DEFAULT_DEPTH = 42  # rmw_zenoh's default history depth (qos.cpp)


def domain_id(value: int | str | None = None) -> int:
    """The ROS domain: ``value``, else ``$ROS_DOMAIN_ID``, else 0.

    Raises:
        Ros2Error: not an integer in [0, 232].
    """
    raw = value if value is not None else os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    try:
        dom = int(raw)
    except (TypeError, ValueError):
        raise Ros2Error(f"ROS_DOMAIN_ID {raw!r} must be an integer") from None
    if not 0 <= dom <= 232:
        raise Ros2Error(f"ROS_DOMAIN_ID {dom} must be in [0, 232]")
    return dom


def check_topic(topic: str) -> str:
    """A fully qualified ROS 2 topic (``/a/b``), validated and without a trailing ``/``."""
    t = str(topic).rstrip("/")
    if not t.startswith("/") or "//" in t or not _NAME.match(t.lstrip("/") or "_"):
        raise Ros2Error(f"ROS 2 topic {topic!r} must be absolute (/ns/name) with [A-Za-z0-9_/]")
    if len(t) < 2:
        raise Ros2Error(f"ROS 2 topic {topic!r} is empty")
    return t


def data_key(domain: int, topic: str, type_name: str) -> str:
    """The Zenoh key of a topic's samples, e.g. ``0/plantnbv/default/camera/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_…``."""
    t = check_topic(topic).strip("/")
    return f"{domain}/{t}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def mangle(name: str) -> str:
    """A name as one liveliness key chunk: every ``/`` → ``%``, empty → ``%``."""
    return str(name).replace("/", "%") or "%"


@dataclass(frozen=True)
class QoS:
    """The QoS fields rmw_zenoh puts in a liveliness token.

    Attributes:
        reliability: ``RELIABLE`` (1) or ``BEST_EFFORT`` (2).
        durability: ``VOLATILE`` (2) or ``TRANSIENT_LOCAL`` (1, "latched").
        history: ``KEEP_LAST`` (1) or ``KEEP_ALL`` (2).
        depth: history depth (keep-last).
    """

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    @property
    def latched(self) -> bool:
        return self.durability == TRANSIENT_LOCAL

    def encode(self) -> str:
        """The token's QoS string, e.g. ``::,10:,:,:,,`` or latched ``:1:,1:,:,:,,``."""

        def opt(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (
            f"{opt(self.reliability, RELIABLE)}:{opt(self.durability, VOLATILE)}:"
            f"{opt(self.history, KEEP_LAST)},{opt(self.depth, _DEFAULT_DEPTH)}:,:,:,,"
        )


DEFAULT_QOS = QoS()
LATCHED_QOS = QoS(durability=TRANSIENT_LOCAL, depth=1)


def node_token(
    domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/"
) -> str:
    """Liveliness key of a node (``NN``): ``ros2 node list`` shows it."""
    return (
        f"{LIVELINESS_ROOT}/{domain}/{zid}/{node_id}/{node_id}/NN/"
        f"{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}"
    )


def entity_token(
    kind: str,
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    namespace: str,
    node: str,
    topic: str,
    type_name: str,
    qos: QoS,
    enclave: str = "/",
) -> str:
    """Liveliness key of a publisher (``MP``) or subscription (``MS``) of a node."""
    if kind not in ("MP", "MS"):
        raise Ros2Error(f"entity kind {kind!r} must be MP or MS")
    return (
        f"{LIVELINESS_ROOT}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
        f"{mangle(namespace)}/{mangle(node)}/{mangle(check_topic(topic))}/"
        f"{dds_type_name(type_name)}/{type_hash(type_name)}/{qos.encode()}"
    )


def gid_of(token_key: str) -> bytes:
    """A stable 16-byte gid of an entity, derived from its liveliness key.

    rmw_zenoh uses XXH3-128 of the key; receivers only copy the gid into
    ``message_info.publisher_gid``, so any stable, non-zero 16 bytes interoperate. This uses the
    first 16 bytes of SHA-256 (standard library).
    """
    return hashlib.sha256(token_key.encode()).digest()[:GID_SIZE]


def pack_attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of a sample: ``<q seq><q ts> 0x10 <gid×16>``."""
    if len(gid) != GID_SIZE:
        raise Ros2Error(f"gid must have {GID_SIZE} bytes, got {len(gid)}")
    return struct.pack("<qqB", int(seq), int(source_timestamp_ns), GID_SIZE) + bytes(gid)


@dataclass(frozen=True)
class Attachment:
    """A decoded sample attachment."""

    seq: int
    source_timestamp_ns: int
    gid: bytes


def unpack_attachment(data: bytes | None) -> Attachment:
    """Decode an attachment; raises :class:`Ros2Error` when it is missing or misshapen."""
    if data is None:
        raise Ros2Error("sample without attachment (rmw_zenoh drops these)")
    if len(data) != ATTACHMENT_SIZE or data[16] != GID_SIZE:
        raise Ros2Error(f"attachment of {len(data)} bytes is not <q seq><q ts> 0x10 <gid×16>")
    seq, ts = struct.unpack_from("<qq", data)
    return Attachment(seq, ts, bytes(data[17:]))
