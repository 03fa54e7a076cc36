"""A ROS 2 node made of plain Zenoh entities, as ``rmw_zenoh_cpp`` makes it.

:class:`Ros2Node` declares the node's liveliness token on a Zenoh session and hands out
:class:`Ros2Publisher` and subscriptions; each declares its own token, so ``ros2 node list`` and
``ros2 topic list/info`` see them. Latched (transient-local) publishers use zenoh-ext's
``AdvancedPublisher`` with a cache of ``depth`` samples, and latched subscriptions an
``AdvancedSubscriber`` that queries the publishers' caches (late joiners get the last sample),
as rmw_zenoh does. The session is the caller's: several nodes may share one.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from typing import Any

from plantnbv.common.ros2 import types as rt
from plantnbv.common.ros2 import wire
from plantnbv.common.ros2.errors import Ros2Error
from plantnbv.common.session import undeclare_all
from plantnbv.common.timeutil import now_ns

log = logging.getLogger(__name__)
_node_ids = itertools.count()  # node / entity ids are unique per process (one per session suffices)
_entity_ids = itertools.count(10)


class Ros2Publisher:
    """A publisher of one ROS 2 topic (see :meth:`Ros2Node.publisher`)."""

    def __init__(self, node: Ros2Node, topic: str, type_name: str, qos: wire.QoS) -> None:
        import zenoh

        self.topic = wire.check_topic(topic)
        self.type_name = type_name
        self.qos = qos
        self.key = wire.data_key(node.domain, self.topic, type_name)
        self.token_key = node.entity_token("MP", self.topic, type_name, qos)
        self.gid = wire.gid_of(self.token_key)
        self.seq = 0
        self._lock = threading.Lock()
        reliability = (
            zenoh.Reliability.RELIABLE
            if qos.reliability == wire.RELIABLE
            else zenoh.Reliability.BEST_EFFORT
        )
        block = qos.reliability == wire.RELIABLE and qos.history == wire.KEEP_ALL
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if qos.latched:
            import zenoh.ext as zx

            self._pub = zx.declare_advanced_publisher(
                node.session,
                self.key,
                congestion_control=congestion,
                reliability=reliability,
                cache=zx.CacheConfig(max_samples=max(1, qos.depth)),
                # sequence numbers (not timestamps) order the cache: no 'timestamping' needed
                sample_miss_detection=zx.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=None
                ),
                publisher_detection=True,
            )
        else:
            self._pub = node.session.declare_publisher(
                self.key, congestion_control=congestion, reliability=reliability
            )
        self._token = node.session.liveliness().declare_token(self.token_key)

    def publish(self, msg: Any, source_timestamp_ns: int | None = None) -> None:
        """Serialize a rosbags message of this topic's type and put it with its attachment."""
        if getattr(msg, "__msgtype__", None) != self.type_name:
            raise Ros2Error(
                f"{self.topic} carries {self.type_name}, got {getattr(msg, '__msgtype__', msg)!r}"
            )
        self.publish_cdr(rt.serialize(msg), source_timestamp_ns)

    def publish_cdr(self, payload: bytes, source_timestamp_ns: int | None = None) -> None:
        """Put already serialized CDR bytes (header included)."""
        with self._lock:
            self.seq += 1
            att = wire.pack_attachment(
                self.seq, now_ns() if source_timestamp_ns is None else source_timestamp_ns, self.gid
            )
            self._pub.put(payload, attachment=att)

    def close(self) -> None:
        undeclare_all(self._token, self._pub)


class Ros2Subscription:
    """A subscription to one ROS 2 topic (see :meth:`Ros2Node.subscribe`).

    Attributes:
        received: samples decoded and handed to the callback.
        rejected: samples dropped (no or bad attachment, undecodable CDR).
    """

    def __init__(
        self,
        node: Ros2Node,
        topic: str,
        type_name: str,
        callback: Callable[[Any, wire.Attachment], None],
        qos: wire.QoS,
    ) -> None:
        self.topic = wire.check_topic(topic)
        self.type_name = type_name
        self.key = wire.data_key(node.domain, self.topic, type_name)
        self.callback = callback
        self.received = 0
        self.rejected = 0
        self.last_error = ""
        token_key = node.entity_token("MS", self.topic, type_name, qos)
        if qos.latched:
            import zenoh.ext as zx

            self._sub = zx.declare_advanced_subscriber(
                node.session,
                self.key,
                self._on_sample,
                history=zx.HistoryConfig(
                    detect_late_publishers=True, max_samples=max(1, qos.depth)
                ),
            )
        else:
            self._sub = node.session.declare_subscriber(self.key, self._on_sample)
        self._token = node.session.liveliness().declare_token(token_key)

    def _on_sample(self, sample) -> None:
        try:
            att = sample.attachment
            meta = wire.unpack_attachment(None if att is None else att.to_bytes())
            msg = rt.deserialize(sample.payload.to_bytes(), self.type_name)
        except Ros2Error as exc:
            self.rejected += 1
            self.last_error = str(exc)
            return
        self.received += 1
        try:
            self.callback(msg, meta)
        except Exception:  # a subscriber's bug must not kill zenoh's thread
            log.exception("callback of %s failed", self.topic)

    def close(self) -> None:
        undeclare_all(self._token, self._sub)


class Ros2Node:
    """A ROS 2 node on a Zenoh session (the session stays the caller's).

    Args:
        session: an open ``zenoh.Session``.
        name: node name (``ros2 node list`` shows ``<namespace>/<name>``).
        namespace: absolute namespace, e.g. ``/plantnbv/default`` (``/``: none).
        domain: ROS domain (None: ``$ROS_DOMAIN_ID``, else 0).
        enclave: security enclave (``/``: none).
    """

    def __init__(
        self,
        session,
        name: str,
        namespace: str = "/",
        domain: int | None = None,
        enclave: str = "/",
    ) -> None:
        if not name or "/" in name:
            raise Ros2Error(f"ROS 2 node name {name!r} must be a non-empty name without '/'")
        self.session = session
        self.name = name
        self.namespace = "/" if namespace in ("", "/") else wire.check_topic(namespace)
        self.domain = wire.domain_id(domain)
        self.enclave = enclave
        self.zid = str(session.zid())
        self.node_id = next(_node_ids)
        self.token_key = wire.node_token(
            self.domain, self.zid, self.node_id, self.namespace, name, enclave
        )
        self._token = session.liveliness().declare_token(self.token_key)
        self._entities: list[Any] = []

    def entity_token(self, kind: str, topic: str, type_name: str, qos: wire.QoS) -> str:
        """The liveliness key of a new publisher (``MP``) or subscription (``MS``) of this node."""
        return wire.entity_token(
            kind,
            self.domain,
            self.zid,
            self.node_id,
            next(_entity_ids),
            self.namespace,
            self.name,
            topic,
            type_name,
            qos,
            self.enclave,
        )

    def resolve(self, topic: str) -> str:
        """A topic name made absolute: ``~/x`` → ``<ns>/<node>/x``, ``x`` → ``<ns>/x``."""
        ns = "" if self.namespace == "/" else self.namespace
        if topic.startswith("~/"):
            return f"{ns}/{self.name}/{topic[2:]}"
        if topic.startswith("/"):
            return topic
        return f"{ns}/{topic}"

    def publisher(
        self, topic: str, type_name: str, qos: wire.QoS = wire.DEFAULT_QOS
    ) -> Ros2Publisher:
        """Declare a publisher (and its ``MP`` token) of ``type_name`` on ``topic``."""
        pub = Ros2Publisher(self, self.resolve(topic), type_name, qos)
        self._entities.append(pub)
        return pub

    def subscribe(
        self,
        topic: str,
        type_name: str,
        callback: Callable[[Any, wire.Attachment], None],
        qos: wire.QoS = wire.DEFAULT_QOS,
    ) -> Ros2Subscription:
        """Subscribe; ``callback(message, attachment)`` runs on zenoh's thread."""
        sub = Ros2Subscription(self, self.resolve(topic), type_name, callback, qos)
        self._entities.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare every entity and the node token (the session stays open)."""
        for e in reversed(self._entities):
            e.close()
        self._entities.clear()
        undeclare_all(self._token)
