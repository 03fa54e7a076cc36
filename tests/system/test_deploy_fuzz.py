"""Bad input on the wire: random and mutated messages on every key the nodes subscribe to.

The nodes run as separate processes (their console scripts) through one router on loopback;
hypothesis generates payloads — random bytes, bit flips and truncations of valid messages,
wrong schema names/versions, wrong dtypes/shapes, NaN poses — and publishes them. Afterwards no
node has crashed, each still publishes its status, and each counted at least as many bad
messages as it was sent (the payloads are checked undecodable here first).
"""

from __future__ import annotations

import threading
import time
import warnings

import msgpack
import numpy as np
import pytest
import zenoh
from deploy_netns import BIN, PROBE, ProcGroup, role_missing
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import messages
from helpers.collector import Collector
from plantnbv.common import codec
from plantnbv.common.errors import MessageError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import (
    ArmState,
    Frame,
    JointCommand,
    JointState,
    NBVGoal,
    ReasonCode,
    Status,
)
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session
from plantnbv.common.timeutil import now_ns

pytestmark = pytest.mark.slow

CELL, CELL2 = "fz", "fz2"  # fz2: the arm bridge in zenoh mode + a separate wam-sim
K, K2 = Keys(CELL), Keys(CELL2)
BAD_WORDS = ("bad", "refused", "rejected", "invalid")


def pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.4, 0.1, 0.6]
    return T


def valid_samples() -> dict[str, bytes]:
    """One valid message per subscribed message type (the seeds of the mutations)."""
    from deploy_probe import make_frame

    q = np.zeros(7)
    return {
        "Frame": codec.encode(make_frame(1, "fuzz", np.random.default_rng(1))),
        "ArmState": codec.encode(messages.arm_state(1, stamp_ns=now_ns(), T_world_camera=pose())),
        "NBVGoal": codec.encode(
            messages.nbv_goal(
                pose(), planner_id="fz", reason="fuzz", angle_rad=0.1, pivot_m=np.zeros(3)
            )
        ),
        "JointCommand": codec.encode(
            JointCommand(seq=1, stamp_ns=now_ns(), goal_seq=-1, q_rad=q, dq_rad_s=q)
        ),
        "JointState": codec.encode(
            JointState(seq=1, stamp_ns=now_ns(), q_rad=q, dq_rad_s=q, status="idle")
        ),
    }


def _body_mutation(body: dict, how: str, rng: np.random.Generator) -> dict:
    body = dict(body)
    if how == "schema":
        body["schema"] = rng.choice(["plantnbv.Nope", "plantnbv.Status", "", "x" * 300])
    elif how == "version":
        body["version"] = int(rng.choice([0, 2, 99, -1]))
    elif how == "nan_pose":
        for k, v in body.items():
            if isinstance(v, dict) and v.get("shape") == [4, 4]:
                a = np.frombuffer(v["data"], "<f8").copy()
                a[int(rng.integers(0, 16))] = np.nan
                body[k] = {**v, "data": a.tobytes()}
    elif how == "dtype":
        for k, v in body.items():
            if isinstance(v, dict) and "dtype" in v:
                body[k] = {**v, "dtype": "float16"}
                break
    elif how == "shape":
        for k, v in body.items():
            if isinstance(v, dict) and "shape" in v:
                body[k] = {**v, "shape": [*v["shape"], 2]}
                break
    elif how == "drop_field":
        victims = [k for k in body if k not in ("schema", "version")]
        body.pop(victims[int(rng.integers(0, len(victims)))])
    elif how == "wrong_type":
        victims = [k for k in body if k not in ("schema", "version")]
        body[victims[int(rng.integers(0, len(victims)))]] = "not a number"
    return body


MUTATIONS = ("bitflip", "truncate", "schema", "version", "nan_pose", "dtype", "shape",
             "drop_field", "wrong_type", "random")  # fmt: skip


def mutate(seed: bytes, how: str, n: int, rng: np.random.Generator) -> bytes:
    if how == "random":
        return rng.bytes(n % 3000)
    if how == "bitflip":
        b = bytearray(seed)
        for _ in range(1 + n % 8):
            i = int(rng.integers(0, len(b)))
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if how == "truncate":
        return seed[: n % len(seed)]
    body = msgpack.unpackb(seed, raw=False)
    return msgpack.packb(_body_mutation(body, how, rng), use_bin_type=True)


def is_bad(payload: bytes, expected) -> bool:
    try:
        codec.decode(payload, expected)
    except MessageError:
        return True
    return False


class StatusBoard:
    """The latest Status per (cell, node), from ``plantnbv/**`` status keys."""

    def __init__(self, session) -> None:
        self.latest: dict[tuple[str, str], Status] = {}
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber("plantnbv/*/*/status", self._on)

    def _on(self, sample) -> None:
        try:
            st_ = codec.decode(sample.payload.to_bytes(), Status)
        except MessageError:
            return
        cell = str(sample.key_expr).split("/")[1]
        with self.lock:
            self.latest[(cell, st_.node)] = st_

    def get(self, cell: str, node: str) -> Status | None:
        with self.lock:
            return self.latest.get((cell, node))

    def bad_count(self, cell: str, node: str) -> float:
        s = self.get(cell, node)
        if s is None:
            return 0.0
        return sum(v for k, v in s.counters.items() if any(w in k for w in BAD_WORDS))

    def wait(self, cell: str, node: str, pred, timeout_s: float) -> Status:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = self.get(cell, node)
            if s is not None and pred(s):
                return s
            time.sleep(0.1)
        raise AssertionError(
            f"{cell}/{node}: status condition not met; last {self.get(cell, node)}"
        )


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """Router + every available role + a probe subscriber, all clients of the router."""
    port = free_tcp_port()
    group = ProcGroup(tmp_path_factory.mktemp("fuzz-logs"))
    sess = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"]
    group.start([str(BIN / "plantnbv-router"), "--listen", f"tcp/127.0.0.1:{port}"], "router")
    time.sleep(0.5)
    # (cell, node) → (process, [(key, expected type)])
    targets: dict[tuple[str, str], tuple] = {}
    py = [str(BIN / "python"), PROBE]
    p = group.start([*py, "sub", "--name", "probe_sub", *sess, "--cell", CELL], "probe_sub")
    targets[(CELL, "probe_sub")] = (p, [(K.frame, Frame)])
    skipped: list[str] = []
    if (why := role_missing("edge")) is None:
        p = group.start(
            [str(BIN / "plantnbv-edge"), "run", "--camera", "sim", "--scene", "occlusion",
             "--rate", "5", *sess, "--cell", CELL],
            "edge",
        )  # fmt: skip
        targets[(CELL, "edge")] = (p, [(K.arm_state, ArmState)])
    else:
        skipped.append(f"edge: {why}")
    if (why := role_missing("arm")) is None:
        p = group.start(
            [str(BIN / "plantnbv-arm"), "run", "--arm", "sim", *sess, "--cell", CELL], "arm"
        )
        targets[(CELL, "arm")] = (p, [(K.goal, NBVGoal)])
        p = group.start([str(BIN / "plantnbv-arm"), "wam-sim", *sess, "--cell", CELL2], "wam")
        targets[(CELL2, "wam_sim")] = (p, [(K2.arm_command, JointCommand)])
        time.sleep(1.0)
        p = group.start(
            [str(BIN / "plantnbv-arm"), "run", "--arm", "zenoh", *sess, "--cell", CELL2], "arm2"
        )
        targets[(CELL2, "arm")] = (p, [(K2.joint_state, JointState), (K2.goal, NBVGoal)])
    else:
        skipped.append(f"arm: {why}")
    if (why := role_missing("planner")) is None:
        p = group.start([str(BIN / "plantnbv-planner"), "run", *sess, "--cell", CELL], "planner")
        # frames: a RingChannel(1) (latest only): bad frames overwritten unread are never seen
        targets[(CELL, "planner")] = (p, [(K.frame, Frame, True), (K.arm_state, ArmState)])
    else:
        skipped.append(f"planner: {why}")
    with open_session(SessionConfig.loopback(port, mode="client")) as s:
        board = StatusBoard(s)
        for cell, node in targets:
            board.wait(cell, node, lambda _s: True, 60)
        yield {"session": s, "board": board, "targets": targets, "skipped": skipped}
    group.stop_all()


@pytest.fixture(scope="module")
def fuzzed(system):
    """Run the hypothesis fuzzer once against every target; returns what was sent."""
    s, board, targets = system["session"], system["board"], system["targets"]
    seeds = valid_samples()
    by_key: dict[str, type] = {}
    for _proc, subs in targets.values():
        for key, typ, *_ in subs:
            by_key[key] = typ
    keys = sorted(by_key)
    before = {t: board.bad_count(*t) for t in targets}
    seq_before = {t: board.get(*t).seq for t in targets}
    sent_bad: dict[str, int] = dict.fromkeys(keys, 0)
    # BLOCK: under load a DROP publisher may drop a fuzz sample locally, and the count below is exact
    pubs = {
        k: s.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in keys
    }
    time.sleep(0.5)

    @settings(
        max_examples=160,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        key=st.sampled_from(keys),
        how=st.sampled_from(MUTATIONS),
        n=st.integers(0, 10_000),
        seed=st.integers(0, 2**32 - 1),
    )
    def fuzz(key, how, n, seed):
        typ = by_key[key]
        payload = mutate(seeds[typ.__name__], how, n, np.random.default_rng(seed))
        if not is_bad(payload, typ):
            return  # a mutation that still decodes is a valid message, not bad input
        pubs[key].put(payload)
        sent_bad[key] += 1
        time.sleep(0.003)

    fuzz()
    time.sleep(2.5)  # two status periods: counters published after the last bad message
    return {"sent_bad": sent_bad, "before": before, "seq_before": seq_before}


def test_fuzzed_messages_never_crash_a_node(system, fuzzed):
    board, targets = system["board"], system["targets"]
    assert sum(fuzzed["sent_bad"].values()) > 100
    for (cell, node), (proc, _subs) in targets.items():
        assert proc.alive(), f"{cell}/{node} crashed: {proc.stderr_tail()}"
        st_ = board.get(cell, node)
        assert st_.seq > fuzzed["seq_before"][(cell, node)] + 1, f"{cell}/{node} went silent"
        assert st_.state != "error", st_
    if system["skipped"]:
        warnings.warn(
            f"fuzzed {sorted(n for _c, n in targets)} only; not built yet: {system['skipped']}",
            stacklevel=1,
        )


def test_each_node_counts_the_bad_messages_in_its_status(system, fuzzed):
    board, targets = system["board"], system["targets"]
    short = []
    for (cell, node), (_proc, subs) in targets.items():
        expected = 0
        for key, _typ, *latest_only in subs:
            sent = fuzzed["sent_bad"][key]
            assert sent > 0, key
            expected += min(sent, 1) if latest_only else sent
        before = fuzzed["before"][(cell, node)]
        deadline = time.monotonic() + 8.0  # statuses are periodic (1 Hz): wait for the last one
        while board.bad_count(cell, node) - before < expected and time.monotonic() < deadline:
            time.sleep(0.2)
        got = board.bad_count(cell, node) - before
        if got < expected:
            counters = board.get(cell, node).counters
            short.append(
                f"{cell}/{node}: sent ≥ {expected} bad messages on {[s[0] for s in subs]}, "
                f"its status counts {got:g} (counters {counters})"
            )
    assert not short, "\n".join(short)


def _goal_bytes(seq: int, xyz, nan: bool = False) -> bytes:
    T = pose()
    T[:3, 3] = xyz
    raw = codec.encode(
        messages.nbv_goal(T, seq=seq, planner_id="fz", angle_rad=0.1, pivot_m=np.zeros(3))
    )
    if not nan:
        return raw
    body = msgpack.unpackb(raw, raw=False)
    a = np.frombuffer(body["T_world_camera_goal"]["data"], "<f8").copy()
    a[3] = np.nan  # x of the translation
    body["T_world_camera_goal"]["data"] = a.tobytes()
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize(
    ("seq", "xyz", "nan", "code"),
    [
        (9001, [5.0, 5.0, 5.0], False, ReasonCode.WORKSPACE),
        (9002, [0.5, 0.0, 0.5], True, ReasonCode.NON_FINITE),
    ],
)
def test_goal_outside_workspace_or_nan_is_refused(system, seq, xyz, nan, code):
    if (CELL, "arm") not in system["targets"]:
        pytest.skip(f"role arm: {role_missing('arm')}")
    s = system["session"]
    col = Collector(s, states=(K.arm_state, ArmState))
    pub = s.declare_publisher(K.goal)
    try:
        assert col.wait(lambda: pub.matching_status.matching, 10), "no goal subscriber"
        pub.put(_goal_bytes(seq, xyz, nan))

        def refusal():
            return next(
                (
                    x
                    for x in col["states"]
                    if x.refused_goal_seq == seq and x.refused_planner_id == "fz"
                ),
                None,
            )

        assert col.wait(lambda: refusal() is not None, 10), f"goal {seq} was not refused"
        refused = refusal()
        assert refused.reason_code == code, (refused.reason_code, refused.message)
        # the negative check waits on the bridge's own state stream: 20 more states after the
        # refusal, none of them executing the goal
        assert col.wait(lambda: col.last("states").seq >= refused.seq + 20, 30)
        states = col["states"]
    finally:
        col.close()
        pub.undeclare()
    assert not any(x.goal_seq == seq and x.status in ("moving", "reached") for x in states)
