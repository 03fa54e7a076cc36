"""TLS, user/password authentication and access control through the router (issue 8).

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


def test_shipped_acl_covers_every_user_but_the_allowed_one():
    """The deny lists must name every other identity: a user missing there would be allowed."""
    import re

    text = ROUTER_CFG.read_text()
    example = (REPO / "deploy/zenoh/users.txt.example").read_text().split()
    users = {line.split(":")[0] for line in example}
    for subject, allowed in (("not-planner", "planner"), ("not-arm", "arm")):
        m = re.search(rf'id: "{subject}", usernames: \[([^\]]*)\]', text)
        assert m, subject
        listed = set(re.findall(r'"([^"]+)"', m.group(1)))
        assert listed == users - {allowed}, (subject, listed)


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
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append(codec.decode(sample.payload.to_bytes()))

    def seqs(self) -> list[int]:
        with self.lock:
            return [m.seq for m in self.items]


@pytest.mark.parametrize(
    ("key", "make", "allowed", "denied"),
    [
        (KEYS.goal, goal, "planner", ["edge", "arm", "wam", "record", "viewer"]),
        (KEYS.arm_command, command, "arm", ["planner", "edge", "record", "viewer"]),
    ],
)
def test_access_control_only_the_allowed_identity_publishes(
    pki, secure_router, key, make, allowed, denied
):
    inbox = Inbox()
    listener = "wam" if key == KEYS.arm_command else "arm"
    with open_session(client(pki, secure_router, listener)) as s_listen:
        sub = s_listen.declare_subscriber(key, inbox)
        sessions = {u: open_session(client(pki, secure_router, u)) for u in [allowed, *denied]}
        try:
            time.sleep(1.0)  # let the subscription propagate through the router
            for round_ in range(3):
                for i, u in enumerate([allowed, *denied]):
                    sessions[u].put(key, codec.encode(make(100 * i + round_)))
            deadline = time.monotonic() + 3
            while len(inbox.seqs()) < 3 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)  # anything denied would have arrived by now too
        finally:
            for s in sessions.values():
                s.close()
        sub.undeclare()
    assert sorted(inbox.seqs()) == [0, 1, 2], f"{allowed} only; got {inbox.seqs()}"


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

            with open_session(client(pki, secure_router, "edge")) as intruder:
                time.sleep(1.0)
                for _ in range(3):
                    intruder.put(KEYS.goal, goal_at(4242))
                    time.sleep(0.2)
                time.sleep(2.0)
            assert all(st.goal_seq != 4242 for st in states), "the intruder's goal was executed"
            assert all(st.status != "moving" for st in states[-50:])
            with open_session(client(pki, secure_router, "planner")) as planner:
                time.sleep(1.0)
                planner.put(KEYS.goal, goal_at(7))
                deadline = time.monotonic() + 20
                while time.monotonic() < deadline and not any(
                    st.goal_seq == 7 and st.status == "reached" for st in states
                ):
                    time.sleep(0.1)
            assert any(st.goal_seq == 7 and st.status == "reached" for st in states), (
                "the planner's (authorised) goal was not executed: "
                f"{[(s.goal_seq, s.status, s.message) for s in states[-3:]]}"
            )
    finally:
        group.stop_all()
