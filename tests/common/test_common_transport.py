"""Two real Zenoh sessions on loopback TCP (multicast scouting off) exchange frames."""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np
import pytest
import zenoh

from helpers import record_synthetic as synthetic
from plantnbv.common import codec
from plantnbv.common.cli_util import add_common_args
from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import Frame
from plantnbv.common.session import LOCAL_ENDPOINT, SessionConfig, open_session


def make_frame(size: int = 200, seed: int = 0):
    """A synthetic size×size frame (NaN holes, jump-edge flags) of a given seed."""
    return synthetic.frame(seed, 1_700_000_000_000_000_000, np.random.default_rng(seed), size=size)


def wait_matching(pub, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            pytest.fail("subscriber never matched the publisher")
        time.sleep(0.01)


@pytest.fixture
def pair(free_port):
    a = open_session(SessionConfig.loopback(free_port, listen=True))
    b = open_session(SessionConfig.loopback(free_port))
    yield a, b
    b.close()
    a.close()


def test_frame_sized_message_and_burst_arrive_intact(pair):
    a, b = pair
    key = Keys("t").frame
    got: list[bytes] = []
    done = threading.Event()

    def on_sample(sample):
        got.append(sample.payload.to_bytes())
        if len(got) == 101:
            done.set()

    sub = b.declare_subscriber(key, on_sample)
    pub = a.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matching(pub)
    big = codec.encode(make_frame())
    assert len(big) > 350_000
    pub.put(big)
    for i in range(100):
        pub.put(codec.encode(make_frame(8, seed=i)))
    assert done.wait(10), f"only {len(got)} of 101 messages arrived"
    assert got[0] == big
    frames = [codec.decode(x, Frame) for x in got]
    assert np.array_equal(frames[0].depth_m, make_frame().depth_m, equal_nan=True)
    assert [f.amplitude.tobytes() for f in frames[1:]] == [
        make_frame(8, seed=i).amplitude.tobytes() for i in range(100)
    ]
    sub.undeclare()


def test_session_config_builds_and_rejects():
    cfg = SessionConfig(
        mode="client", connect=("tcp/127.0.0.1:7447",), overrides=("timestamping/enabled:true",)
    )
    cfg.to_zenoh()
    assert SessionConfig.from_args(
        __import__("argparse").Namespace(
            mode="client",
            connect=["tcp/127.0.0.1:1"],
            listen=None,
            multicast_scouting=False,
            shm=False,
            zenoh_config=None,
            cfg=None,
        )
    ).to_args() == ["--mode", "client", "--connect", "tcp/127.0.0.1:1", "--no-shm"]
    with pytest.raises(ConfigError, match="mode"):
        SessionConfig(mode="mesh")
    with pytest.raises(ConfigError, match="endpoint"):
        SessionConfig(connect=("localhost",))
    with pytest.raises(ConfigError, match="KEY:VALUE"):
        SessionConfig(overrides=("nocolon",))
    with pytest.raises(ConfigError, match="invalid zenoh configuration"):
        SessionConfig(overrides=("mode:[[[",)).to_zenoh()
    with pytest.raises(ConfigError, match="does not exist"):
        SessionConfig(config_file="/nonexistent.json5").to_zenoh()


def test_keys_have_cell_prefix_and_validate():
    k = Keys("cell-2")
    assert k.frame == "plantnbv/cell-2/camera/frame"
    assert k.goal == "plantnbv/cell-2/planner/goal"
    assert k.status("arm") == "plantnbv/cell-2/arm/status"
    assert k.alive("edge") == "plantnbv/cell-2/alive/edge"
    from plantnbv.common.keys import cell_of, remap_cell

    assert cell_of(k.arm_state) == "cell-2"
    assert remap_cell(k.arm_state, "b") == "plantnbv/b/arm/state"
    for bad in ("", "a/b", "*", "x y"):
        with pytest.raises(ConfigError):
            Keys(bad)


def test_wire_doc_is_current():
    from pathlib import Path

    from plantnbv.common.wire_doc import render

    doc = Path(__file__).resolve().parents[2] / "docs" / "wire.md"
    assert doc.read_text() == render(), "run: python -m plantnbv.common.wire_doc > docs/wire.md"


def test_client_started_before_its_peer_waits_for_it(free_port):
    """A process started before its router retries instead of dying (``connect_retry_s``)."""
    import threading

    result: dict = {}

    def connect() -> None:
        t0 = time.monotonic()
        s = open_session(SessionConfig(mode="client", connect=(f"tcp/127.0.0.1:{free_port}",)))
        result["waited_s"] = time.monotonic() - t0
        s.close()

    th = threading.Thread(target=connect)
    th.start()
    time.sleep(1.0)
    router = open_session(SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{free_port}",)))
    th.join(15)
    router.close()
    assert result.get("waited_s", 0) >= 0.9
    with pytest.raises(ConfigError, match="could not open zenoh session"):
        open_session(
            SessionConfig(
                mode="client", connect=(f"tcp/127.0.0.1:{free_port}",), connect_retry_s=0.3
            )
        )


def test_tools_without_endpoints_connect_to_the_local_one_host_endpoint():
    p = argparse.ArgumentParser()
    add_common_args(p)
    cfg = SessionConfig.from_args_or_local(p.parse_args([]))
    assert cfg.connect == (LOCAL_ENDPOINT,) and cfg.mode == "peer"
    given = SessionConfig.from_args_or_local(p.parse_args(["--connect", "tcp/10.0.0.1:1"]))
    assert given.connect == ("tcp/10.0.0.1:1",)
    listening = SessionConfig.from_args_or_local(p.parse_args(["--listen", "tcp/0.0.0.0:9"]))
    assert listening.connect == ()
