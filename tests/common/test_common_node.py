"""The node base: status, liveliness, bad-message counting, latest-only slots."""

from __future__ import annotations

import threading
import time

from conftest import wait_for
from plantnbv.common import codec
from plantnbv.common.messages import Status
from plantnbv.common.node import LatestSlot, Node
from plantnbv.common.session import SessionConfig


def test_latest_slot_skips_instead_of_queueing():
    slot = LatestSlot()
    for i in range(10):
        slot.put(i)
    assert slot.take(0.1) == 9
    assert slot.skipped == 9
    assert slot.take(0.05) is None
    threading.Timer(0.05, slot.put, args=(42,)).start()
    assert slot.take(2.0) == 42


def test_node_status_liveliness_and_bad_messages(free_port):
    a = Node(
        "edge", SessionConfig.loopback(free_port, listen=True), cell="c", config={"rate_hz": 30}
    )
    b = Node("watch", SessionConfig.loopback(free_port), cell="c")
    try:
        statuses: list[Status] = []
        b.subscribe(b.keys.status("edge"), Status, lambda m, _s: statuses.append(m))
        alive = b.session.liveliness().get(b.keys.all_alive, timeout=2.0)
        tokens = {str(r.ok.key_expr) for r in alive if r.ok is not None}
        assert "plantnbv/c/alive/edge" in tokens
        assert wait_for(lambda: (a.publish_status(), len(statuses))[1] > 0, 5)
        assert statuses[-1].node == "edge" and statuses[-1].config == {"rate_hz": 30}
        # garbage and a wrong type on a typed subscription are counted, not raised
        a.session.put(b.keys.status("edge"), b"\x00\x01garbage")
        a.publish(
            a.keys.status("edge"),
            __import__("test_common_codec").EXAMPLES[
                __import__("plantnbv.common.messages", fromlist=["Leaf"]).Leaf
            ],
        )
        assert wait_for(lambda: b.counters["bad_messages"] >= 2, 5)
        assert "bad message" in b.message
    finally:
        a.close()
        b.close()


def test_spin_stops_on_event_and_publishes_status(free_port):
    a = Node("edge", SessionConfig.loopback(free_port, listen=True))
    calls = []
    t0 = time.monotonic()
    threading.Timer(0.3, a.stop_event.set).start()
    a.spin(step=lambda: (calls.append(1), time.sleep(0.01)))
    a.close()
    assert 0.25 < time.monotonic() - t0 < 2.0
    assert len(calls) > 5
    assert a.state == "stopping"


def test_exact_subscription_drops_puts_on_wildcard_key_expressions(free_port):
    """Second line behind the router's access control: a put on ``plantnbv/**`` or
    ``.../goa$*`` reaches an exact subscriber in Zenoh, the node base drops it."""
    a = Node("arm", SessionConfig.loopback(free_port, listen=True), cell="c")
    b = Node("intruder", SessionConfig.loopback(free_port), cell="c")
    try:
        got: list[Status] = []
        a.subscribe(a.keys.status("x"), Status, lambda m, _s: got.append(m))
        status = Status(seq=0, stamp_ns=1, node="x", state="ok")
        assert wait_for(lambda: (b.publish(b.keys.status("x"), status), len(got))[1] > 0, 10)
        n_exact = len(got)
        for form in ("plantnbv/**", "plantnbv/c/**", "plantnbv/c/x/*", "plantnbv/c/x/sta$*"):
            b.session.put(form, codec.encode(status))
        assert wait_for(lambda: a.counters.get("wildcard_puts", 0) == 4, 30), a.counters
        # an exact put after them arrives (the node lives) and nothing else got through
        b.publish(b.keys.status("x"), status)
        assert wait_for(lambda: len(got) > n_exact, 30)
        assert all(m.node == "x" for m in got) and a.counters["bad_messages"] >= 4
    finally:
        b.close()
        a.close()
