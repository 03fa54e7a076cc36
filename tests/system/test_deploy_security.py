"""TLS, user/password authentication and access control through the router (docs/deploy.md).

The router runs the shipped ``deploy/zenoh/router-secure.json5`` and clients the shipped
``deploy/zenoh/client-secure.json5``; only the certificate/user-file paths, the port and the
identities are overridden. Certificates are made here with ``openssl`` (a test CA, a router
certificate whose subjectAltName holds ``localhost`` and ``127.0.0.1``).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from deploy_netns import BIN, REPO, ProcGroup, role_missing

from plantnbv.common import codec
from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, JointCommand, NBVGoal
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session
from plantnbv.common.timeutil import now_ns

ROUTER_CFG = REPO / "deploy/zenoh/router-secure.json5"
CLIENT_CFG = REPO / "deploy/zenoh/client-secure.json5"
USERS = {
    "planner": "pw-planner-1",
    "arm": "pw-arm-2",
    "edge": "pw-edge-3",
    "wam": "pw-wam-4",
    "record": "pw-record-5",
    "viewer": "pw-viewer-6",
    "operator": "pw-operator-7",
}
KEYS = Keys("default")


def _openssl(*args: str, cwd: Path) -> None:
    r = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: cannot make test certificates")
    d = tmp_path_factory.mktemp("pki")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key",
             "-out", "ca.pem", "-days", "2", "-subj", "/CN=plantnbv-test-ca", cwd=d)  # fmt: skip
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router.key",
             "-out", "router.csr", "-subj", "/CN=router", cwd=d)  # fmt: skip
    (d / "san.cnf").write_text("subjectAltName = DNS:localhost, IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "router.pem", "-days", "2", "-extfile", "san.cnf",
             cwd=d)  # fmt: skip
    (d / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    return d


@pytest.fixture(scope="module")
def secure_router(pki, tmp_path_factory):
    port = free_tcp_port()
    group = ProcGroup(tmp_path_factory.mktemp("router-logs"))
    argv = [
        str(BIN / "plantnbv-router"),
        "--zenoh-config", str(ROUTER_CFG),
        "--listen", f"tls/127.0.0.1:{port}",
        "--cfg", f'transport/link/tls/root_ca_certificate:"{pki / "ca.pem"}"',
        "--cfg", f'transport/link/tls/listen_private_key:"{pki / "router.key"}"',
        "--cfg", f'transport/link/tls/listen_certificate:"{pki / "router.pem"}"',
        "--cfg", f'transport/auth/usrpwd/dictionary_file:"{pki / "users.txt"}"',
        "--cfg", 'transport/auth/usrpwd/password:"pw-router"',
    ]  # fmt: skip
    router = group.start(argv, "router")
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:  # wait until the TLS listener accepts an identity
        try:
            with open_session(client(pki, port, "viewer")):
                break
        except ConfigError:
            assert router.alive(), router.stderr_tail()
            time.sleep(0.3)
    else:
        pytest.fail(f"secure router did not come up: {router.stderr_tail()}")
    yield port
    assert router.stop() == 0
    group.stop_all()


def client(pki: Path, port: int, user: str | None, password: str | None = None, ep=None):
    """A client session config; refusals must show at once, so no start-up retries."""
    ov = [f'transport/link/tls/root_ca_certificate:"{pki / "ca.pem"}"']
    if user is not None:
        ov += [
            f"transport/auth/usrpwd/user:{json.dumps(user)}",
            f"transport/auth/usrpwd/password:{json.dumps(password or USERS[user])}",
        ]
    else:  # no credentials at all
        ov += ["transport/auth/usrpwd:{}"]
    return SessionConfig(
        mode="client",
        connect=(ep or f"tls/localhost:{port}",),
        config_file=str(CLIENT_CFG),
        overrides=tuple(ov),
        connect_retry_s=0.0,
    )


def goal(seq: int) -> NBVGoal:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.5]
    return NBVGoal(
        seq=seq, stamp_ns=now_ns(), frame_seq=0, planner_id="test", reason="acl test",
        target_leaf=-1, T_world_camera_goal=T, axis=np.array([0.0, 0.0, 1.0]),
        angle_rad=0.0, pivot_m=T[:3, 3] + 0.2 * T[:3, 2],  # the plant 20 cm in front
    )  # fmt: skip


def command(seq: int) -> JointCommand:
    return JointCommand(
        seq=seq, stamp_ns=now_ns(), goal_seq=-1, q_rad=np.zeros(7), dq_rad_s=np.zeros(7)
    )


def _acl() -> dict:
    return json.loads(zenoh.Config.from_file(str(ROUTER_CFG)).get_json("access_control"))


def _put_allows(acl: dict) -> dict[str, list[str]]:
    """username -> the key expressions it may put on (ingress)."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s.get("usernames", []) for s in acl["subjects"]}
    out: dict[str, list[str]] = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and "ingress" in r["flows"] and "put" in r["messages"]:
                for sid in pol["subjects"]:
                    for user in subjects[sid]:
                        out.setdefault(user, []).extend(r["key_exprs"])
    return out


def test_shipped_acl_denies_by_default_and_only_the_owner_may_put_on_goal_and_command():
    """Zenoh lets a put through when an allow rule's key expression includes the put's; so no
    allowed expression of another identity may include (or be) the goal or the command key,
    and none may include a wildcard form that covers them."""
    acl = _acl()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    allows = _put_allows(acl)
    example = (REPO / "deploy/zenoh/users.txt.example").read_text().split()
    users = {line.split(":")[0] for line in example}
    everyone = next(s for s in acl["subjects"] if s["id"] == "everyone")["usernames"]
    assert users <= set(everyone), "a dictionary user missing from 'everyone' cannot subscribe"
    for key, owner in ((KEYS.goal, "planner"), (KEYS.arm_command, "arm"), (KEYS.arm_state, "arm")):
        for user, exprs in allows.items():
            for form in (key, *wildcard_forms(key)):
                hit = [e for e in exprs if zenoh.KeyExpr(e).includes(zenoh.KeyExpr(form))]
                if user != owner:
                    assert not hit, (user, form, hit)
                elif form == key:
                    assert hit, (user, key)
                elif form.endswith("**"):  # not even the owner puts on a whole subtree
                    assert not hit, (user, form, hit)


def wildcard_forms(key: str) -> list[str]:
    """Every wildcard key expression that covers ``key`` an attacker would try."""
    parts = key.split("/")  # plantnbv/<cell>/<group>/<name>
    return [
        f"{parts[0]}/{parts[1]}/{parts[2]}/*",
        f"{parts[0]}/{parts[1]}/{parts[2]}/{parts[3][:3]}$*",
        f"{parts[0]}/{parts[1]}/{parts[2]}/**",
        f"{parts[0]}/*/{parts[2]}/{parts[3]}",
        f"{parts[0]}/{parts[1]}/**",
        f"{parts[0]}/**",
        "**",
    ]


@pytest.mark.parametrize(
    ("user", "password", "ep"),
    [
        ("planner", "wrong-password", None),
        ("intruder", "whatever", None),
        (None, None, None),  # no credentials
    ],
)
def test_sessions_without_valid_credentials_cannot_join(pki, secure_router, user, password, ep):
    cfg = client(pki, secure_router, user, password or "x", ep)
    with pytest.raises(ConfigError, match="Unable to connect"):
        open_session(cfg).close()


def test_plain_tcp_to_the_tls_port_is_refused(secure_router):
    cfg = SessionConfig(
        mode="client", connect=(f"tcp/127.0.0.1:{secure_router}",), connect_retry_s=0.0
    )
    with pytest.raises(ConfigError, match="Unable to connect"):
        open_session(cfg).close()


class Inbox:
    def __init__(self) -> None:
        self.items: list = []
        self.markers: set[str] = set()
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append(codec.decode(sample.payload.to_bytes()))
            self.changed.notify_all()

    def marker(self, sample) -> None:
        try:  # the router's own Status (msgpack) shares the status keys: not a marker
            text = sample.payload.to_bytes().decode()
        except UnicodeDecodeError:
            return
        with self.lock:
            self.markers.add(text)
            self.changed.notify_all()

    def wait(self, pred, timeout_s: float) -> bool:
        with self.lock:
            return self.changed.wait_for(pred, timeout_s)

    def seqs(self) -> list[int]:
        with self.lock:
            return [m.seq for m in self.items]


#: the status key each identity may put on: put after its attack on the same session, its
#: arrival at the listener proves the attack's puts went through the router before it
MARKER = {
    "planner": KEYS.status("planner"),
    "arm": KEYS.status("arm"),
    "wam": KEYS.status("wam_sim"),
    "edge": KEYS.status("edge"),
    "record": KEYS.status("record"),
    "viewer": KEYS.status("viewer"),
}


def publish_until_seen(session, key: str, text: str, inbox: Inbox, timeout_s: float = 60) -> None:
    """Put ``text`` on ``key`` until ``inbox`` has it: the subscriptions are in place."""
    deadline = time.monotonic() + timeout_s
    while not inbox.wait(lambda: text in inbox.markers, 0.2):
        assert time.monotonic() < deadline, f"{text!r} on {key} never reached the listener"
        session.put(key, text)


@pytest.mark.parametrize(
    ("key", "make", "allowed", "denied", "listener"),
    [
        (KEYS.goal, goal, "planner", ["edge", "arm", "wam", "record", "viewer"], "arm"),
        (KEYS.arm_command, command, "arm", ["planner", "edge", "wam", "record", "viewer"], "wam"),
        (KEYS.arm_state, command, "arm", ["planner", "edge", "wam", "record", "viewer"], "edge"),
    ],
)
def test_access_control_only_the_allowed_identity_publishes_whatever_key_expression(
    pki, secure_router, key, make, allowed, denied, listener
):
    """Every identity but the owner puts on the key and on every wildcard form covering it;
    only the owner's puts reach a subscriber of the key."""
    inbox = Inbox()
    forms = [key, *wildcard_forms(key)]
    with open_session(client(pki, secure_router, listener)) as s_listen:
        subs = [
            s_listen.declare_subscriber(key, inbox),
            s_listen.declare_subscriber(KEYS.all_status, inbox.marker),
        ]
        sessions = {u: open_session(client(pki, secure_router, u)) for u in [allowed, *denied]}
        try:
            # the subscriptions have reached the router once a marker gets through
            probe = sessions[allowed].declare_publisher(MARKER[allowed])
            assert inbox.wait(lambda: probe.put("ready") or "ready" in inbox.markers, 30), (
                "no marker reached the listener"
            )
            for i, u in enumerate(denied, start=1):
                for j, form in enumerate(forms):
                    sessions[u].put(form, codec.encode(make(100 * i + j)))
                sessions[u].put(MARKER[u], f"done-{u}")
            sessions[allowed].put(key, codec.encode(make(1)))
            sessions[allowed].put(MARKER[allowed], f"done-{allowed}")
            want = {f"done-{u}" for u in [allowed, *denied]}
            assert inbox.wait(lambda: want <= inbox.markers, 60), inbox.markers
        finally:
            for s in sessions.values():
                s.close()
        for sub in subs:
            sub.undeclare()
    assert inbox.seqs() == [1], f"{allowed} only; got {inbox.seqs()}"


def test_unauthorised_goal_is_not_executed_by_the_arm_bridge(pki, secure_router, tmp_path):
    why = role_missing("arm")
    if why:
        pytest.skip(f"role arm: {why}")
    group = ProcGroup(tmp_path)
    arm_cfg = client(pki, secure_router, "arm")
    arm = group.start([str(BIN / "plantnbv-arm"), "run", "--arm", "sim", *arm_cfg.to_args()], "arm")
    try:
        states: list[ArmState] = []
        with open_session(client(pki, secure_router, "viewer")) as viewer:
            viewer.declare_subscriber(
                KEYS.arm_state, lambda smp: states.append(codec.decode(smp.payload.to_bytes()))
            )
            deadline = time.monotonic() + 30
            while not states and time.monotonic() < deadline:
                assert arm.alive(), arm.stderr_tail()
                time.sleep(0.2)
            assert states, "no ArmState from the arm bridge"
            T = states[-1].T_world_camera.copy()
            T[:3, 3] += [0.0, 0.0, 0.03]  # a small, reachable move

            pivot = T[:3, 3] + 0.2 * T[:3, 2]  # the plant 20 cm in front of the camera

            def goal_at(seq: int) -> bytes:
                g = goal(seq)
                fields = {"T_world_camera_goal": T, "planner_id": "planner", "pivot_m": pivot}
                return codec.encode(NBVGoal(**{**g.__dict__, **fields}))

            markers = Inbox()
            viewer.declare_subscriber(KEYS.all_status, markers.marker)
            for user in ("edge", "viewer"):
                with open_session(client(pki, secure_router, user)) as intruder:
                    publish_until_seen(intruder, MARKER[user], "ready", markers)
                    for form in (KEYS.goal, *wildcard_forms(KEYS.goal)):
                        intruder.put(form, goal_at(4242))
                    # the router handles one session's messages in order: once the marker is
                    # through, the goals were forwarded to the bridge (or dropped) before it
                    intruder.put(MARKER[user], f"done-{user}")
                    assert markers.wait(lambda u=user: f"done-{u}" in markers.markers, 60)
            with open_session(client(pki, secure_router, "planner")) as planner:
                time.sleep(1.0)
                planner.put(KEYS.goal, goal_at(7))
                deadline = time.monotonic() + 20
                while time.monotonic() < deadline and not any(
                    st.goal_seq == 7 and st.status == "reached" for st in states
                ):
                    time.sleep(0.1)
            # the intruders' goals reached the router before the planner's; none was executed
            assert all(st.goal_seq != 4242 for st in states), "the intruder's goal was executed"
            assert any(st.goal_seq == 7 and st.status == "reached" for st in states), (
                "the planner's (authorised) goal was not executed: "
                f"{[(s.goal_seq, s.status, s.message) for s in states[-3:]]}"
            )
    finally:
        group.stop_all()


@pytest.mark.parametrize("form", ["exact", "plantnbv/**", "cell/**", "arm/*"])
def test_only_the_operator_may_clear_an_arm_fault(pki, secure_router, form):
    """The clear-fault queryable of the arm bridge answers the operator; a viewer's or an edge's
    query never reaches it, whatever key expression it asks on."""
    port = secure_router
    key = KEYS.arm_clear_fault
    asked = {
        "exact": key,
        "plantnbv/**": "plantnbv/**",
        "cell/**": "plantnbv/default/**",
        "arm/*": "plantnbv/default/arm/*",
    }[form]
    reached: list[str] = []
    with open_session(client(pki, port, "arm")) as arm:

        def on_query(query) -> None:
            reached.append(str(query.selector))
            query.reply(key, b"cleared")

        q = arm.declare_queryable(key, on_query)
        try:
            with open_session(client(pki, port, "operator")) as op:
                deadline = time.monotonic() + 30
                answers: list[bytes] = []
                while not answers and time.monotonic() < deadline:  # routes settle first
                    answers = [r.ok.payload.to_bytes() for r in op.get(key, timeout=2.0) if r.ok]
                assert answers == [b"cleared"], "the operator's clear did not reach the arm"
            n_operator = len(reached)
            for intruder in ("viewer", "edge", "planner"):
                with open_session(client(pki, port, intruder)) as other:
                    got = [r for r in other.get(asked, timeout=2.0) if r.ok is not None]
                assert got == [], (intruder, asked)
            assert len(reached) == n_operator, reached
        finally:
            q.undeclare()
