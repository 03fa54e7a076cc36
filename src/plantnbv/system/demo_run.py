"""The demo's orchestration: a router session, the roles as processes, a monitor of the loop.

:class:`Demo` opens a Zenoh router session on the demo's endpoint (``tcp/127.0.0.1:7447`` by
default, the one-host endpoint other tools connect to; a free port when it is taken) and starts,
as separate processes connecting to it, one recorder for the whole demo and, per scene, the arm
bridge at the scene's start view, the edge and the planner (``--stop-when-done``). A scene ends
when the planner's stop rule holds (it exits) or at the scene timeout. :class:`Monitor` prints a
line per planned view, goal and arm status change from the messages on the demo's session, and
keeps what the checks (:mod:`plantnbv.system.demo_checks`) and figures
(:mod:`plantnbv.system.demo_figures`) need.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common import codec
from plantnbv.common.errors import ConfigError
from plantnbv.common.keys import Keys
from plantnbv.common.messages import ArmState, ArmStatus, Frame, NBVGoal, Segmentation, Status
from plantnbv.common.session import SessionConfig, free_tcp_port, open_session
from plantnbv.system.demo_checks import Check, SceneLog, check_recording, check_scene
from plantnbv.system.demo_figures import save_views, scene_views
from plantnbv.system.deploy.process import ChildProcess
from plantnbv.system.errors import ComponentMissingError, DemoError
from plantnbv.system.loop import PlantWorld
from plantnbv.system.rounds import write_reports

SCENES = ("occlusion", "ambiguity")
SCRIPTS = {
    "edge": "plantnbv-edge",
    "planner": "plantnbv-planner",
    "arm": "plantnbv-arm",
    "record": "plantnbv-record",
}
ROLES = tuple(SCRIPTS)
CHILD_ENV = {"PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
FRAMES_KEPT = 90  # the frames a Segmentation may refer to (3 s at 30 Hz)
FIGURE_TITLES = {
    "occlusion": "Occlusion (paper Fig. 6): the hidden leaf and the next view",
    "ambiguity": "Ambiguity (paper Fig. 7): merged leaves before, split after",
}


def console_script(name: str) -> str:
    """Path of an installed console script next to the running interpreter."""
    p = Path(sys.executable).parent / name
    if p.exists():
        return str(p)
    raise ComponentMissingError(
        f"console script {name!r} not found next to {sys.executable}; install the package "
        "that provides it (make dev)"
    )


class Monitor:
    """Subscribes to the loop's messages on the demo's session and prints progress."""

    def __init__(self, session: Any, keys: Keys, printer: Callable[[str], None] = print) -> None:
        self.print = printer
        self.lock = threading.Lock()
        self.frames: collections.OrderedDict[int, Frame] = collections.OrderedDict()
        self.status: dict[str, Status] = {}
        self.scene: SceneLog | None = None
        self._arm_last: tuple[str, int] = ("", -2)
        self._arm_seen: set[tuple[str, int]] = set()
        self._goal_t0: dict[int, float] = {}
        self.n_frames = 0
        self.subs = [
            session.declare_subscriber(keys.frame, self._decoding(Frame, self._on_frame)),
            session.declare_subscriber(
                keys.segmentation, self._decoding(Segmentation, self._on_seg)
            ),
            session.declare_subscriber(keys.goal, self._decoding(NBVGoal, self._on_goal)),
            session.declare_subscriber(keys.arm_state, self._decoding(ArmState, self._on_arm)),
            session.declare_subscriber(keys.all_status, self._decoding(Status, self._on_status)),
        ]

    @staticmethod
    def _decoding(cls: type, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                msg: Any = codec.decode(sample.payload.to_bytes(), cls)
            except Exception:  # a bad message is not the demo's to crash on
                return
            handler(msg)

        return on_sample

    def _on_frame(self, f: Frame) -> None:
        with self.lock:
            self.n_frames += 1
            self.frames[f.seq] = f
            while len(self.frames) > FRAMES_KEPT:
                self.frames.popitem(last=False)

    def _on_seg(self, s: Segmentation) -> None:
        with self.lock:
            sc = self.scene
            if sc is None:
                return
            sc.segs.append((s, self.frames.get(s.frame_seq)))
            k = len(sc.segs) - 1
        kinds = collections.Counter(str(r.kind) for r in s.regions)
        regions = ", ".join(f"{k_} ×{n}" for k_, n in kinds.items()) or "none"
        self.print(
            f"[{sc.scene}] view {k} (frame {s.frame_seq}): {len(s.leaves)} leaves, "
            f"jump-edge regions: {regions}, plan {s.plan_time_s * 1e3:.1f} ms — {s.reason}"
        )

    def _on_goal(self, g: NBVGoal) -> None:
        with self.lock:
            if self.scene is not None:
                self.scene.goals.append(g)
            self._goal_t0[g.seq] = time.monotonic()
        self.print(
            f"    goal {g.seq}: rotate {np.degrees(g.angle_rad):+.0f}° about "
            f"{np.round(g.axis, 2).tolist()} through pivot {np.round(g.pivot_m, 3).tolist()} m"
        )

    def _on_arm(self, a: ArmState) -> None:
        key = (a.status, a.goal_seq)
        if key == self._arm_last:
            return
        self._arm_last = key
        if key in self._arm_seen:  # a state flickering back (printed once per goal and status)
            return
        self._arm_seen.add(key)
        with self.lock:
            if self.scene is not None:
                self.scene.arm_events.append((time.monotonic(), a.status, a.goal_seq, a.message))
        if a.goal_seq < 0 and a.status == ArmStatus.IDLE:
            return
        extra = ""
        if a.status == ArmStatus.REACHED and a.goal_seq in self._goal_t0:
            extra = f" in {time.monotonic() - self._goal_t0[a.goal_seq]:.1f} s"
        code = f" [{a.reason_code}]" if a.reason_code else ""
        msg = f" ({a.message})" if a.message else ""
        self.print(f"    arm: {a.status} goal {a.goal_seq}{extra}{code}{msg}")

    def _on_status(self, st: Status) -> None:
        with self.lock:
            self.status[st.node] = st
            if self.scene is not None and st.node == "planner":
                self.scene.planner_status = dict(st.counters)

    def seen(self, node: str) -> bool:
        """Whether ``node`` has reported itself up (``ok`` or ``degraded``)."""
        with self.lock:
            st = self.status.get(node)
        return st is not None and st.state in ("ok", "degraded")

    def forget(self, *nodes: str) -> None:
        with self.lock:
            for n in nodes:
                self.status.pop(n, None)
            self.frames.clear()

    def close(self) -> None:
        for s in self.subs:
            with contextlib.suppress(Exception):  # closing anyway
                s.undeclare()


def open_router(listen: str) -> tuple[Any, str]:
    """The demo's router session on ``listen`` ("auto": a free port); a free port when taken."""
    if listen != "auto":
        try:
            return open_session(SessionConfig(mode="router", listen=(listen,))), listen
        except ConfigError:
            pass  # taken (another demo or launch): fall back to a free port
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    return open_session(SessionConfig(mode="router", listen=(ep,))), ep


def connect_endpoint(listen: str) -> str:
    """The endpoint a local client connects to for a router listening on ``listen``."""
    return listen.replace("0.0.0.0", "127.0.0.1")


class Demo:
    """One demo run (see the module docstring)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.out = Path(args.out).resolve()
        self.logs = self.out / "logs"
        self.children: list[ChildProcess] = []
        self.current: dict[str, ChildProcess] = {}
        self._print_lock = threading.Lock()

    def print(self, line: str) -> None:
        """One whole line to stdout: zenoh's callback threads print concurrently."""
        with self._print_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def spawn(self, role: str, args: list[str], tag: str) -> ChildProcess | None:
        if role in self.args.without:
            self.print(f"  ({role} not started: --without {role})")
            return None
        c = ChildProcess(
            [console_script(SCRIPTS[role]), *args],
            role,
            env=CHILD_ENV,
            log_path=self.logs / f"{role}-{tag}.log",
        )
        self.children.append(c)
        self.current[role] = c
        return c

    def wait_up(self, mon: Monitor, roles: list[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            missing = [r for r in roles if not mon.seen(r)]
            if not missing:
                return
            for r in missing:
                c = self.current.get(r)
                if c is not None and not c.alive():
                    raise DemoError(
                        f"{c.name} exited with code {c.returncode} before coming up; "
                        f"log {c.log_path}:\n{c.tail()}"
                    )
            time.sleep(0.1)
        missing = [r for r in roles if not mon.seen(r)]
        hints = []
        for r in missing:
            c = self.current.get(r)
            hints.append(
                f"{r}: " + ("not started" if c is None else f"log {c.log_path}\n{c.tail()}")
            )
        raise DemoError(
            f"{', '.join(missing)} did not come up within {timeout_s:.0f} s (no status on "
            "Zenoh):\n" + "\n".join(hints)
        )

    def run_scene(self, mon: Monitor, scene: str, session_args: list[str]) -> SceneLog:
        T0 = PlantWorld.make(scene, self.args.seed).start_pose
        log = SceneLog(scene)
        mon.forget("edge", "planner", "arm")
        with mon.lock:
            mon.scene = log
        self.print(f"[{scene}] starting arm bridge, edge and planner (seed {self.args.seed})")
        arm = self.spawn(
            "arm",
            ["run", "--arm", "sim", "--start-camera-pose", json.dumps(T0.tolist()), *session_args],
            scene,
        )
        edge = self.spawn(
            "edge",
            ["run", "--camera", "sim", "--scene", scene, "--seed", str(self.args.seed),
             "--rate", str(self.args.rate), *session_args],
            scene,
        )  # fmt: skip
        planner = self.spawn(
            "planner",
            ["run", "--stop-when-done", "--max-views", str(self.args.max_views - 1),
             *session_args],
            scene,
        )  # fmt: skip
        try:
            self.wait_up(mon, ["arm", "edge", "planner"], self.args.startup_timeout)
            deadline = time.monotonic() + self.args.scene_timeout
            while time.monotonic() < deadline:
                if planner is not None and not planner.alive():
                    break  # the planner's stop rule held (--stop-when-done)
                for c in (arm, edge):
                    if c is not None and not c.alive():
                        raise DemoError(
                            f"[{scene}] {c.name} died (code {c.returncode}); log "
                            f"{c.log_path}:\n{c.tail()}"
                        )
                time.sleep(0.1)
            else:
                self.print(f"[{scene}] timeout after {self.args.scene_timeout:.0f} s: stopping")
            time.sleep(0.3)  # the last Segmentation/Status in flight
        finally:
            for c in (planner, edge, arm):
                if c is not None:
                    code = c.stop()
                    if code not in (0, -signal.SIGTERM, 143):
                        self.print(f"  {c.name} exited with code {code} (log {c.log_path})")
            with mon.lock:
                mon.scene = None
        return log

    def _figure(self, log: SceneLog, split_view: int | None) -> Path | None:
        after = split_view if log.scene == "ambiguity" else None
        views = scene_views(log.segs, log.goals, after_view=after)
        if not views:
            return None
        title = FIGURE_TITLES.get(log.scene, log.scene)
        return save_views(self.out / f"fig-{log.scene}.png", views, title)

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        t_start = time.monotonic()
        session, listen = open_router(self.args.listen)
        child_args = SessionConfig(connect=(connect_endpoint(listen),)).to_args()
        self.print(f"plantnbv demo: Zenoh router on {listen}; output in {self.out}")
        mon = None
        checks: list[Check] = []
        reports: list[dict[str, Any]] = []
        figures = []
        mcap = self.out / "session.mcap"
        try:
            mon = Monitor(session, Keys(), self.print)
            rec = self.spawn(
                "record",
                ["-o", str(mcap), "--view-max-rate", "2", "--metadata", f"scenes={','.join(self.args.scenes)}",
                 "--metadata", f"seed={self.args.seed}", *child_args],
                "session",
            )  # fmt: skip
            if rec is not None:
                self.wait_up(mon, ["record"], self.args.startup_timeout)
            for scene in self.args.scenes:
                try:
                    log = self.run_scene(mon, scene, child_args)
                except DemoError as exc:
                    self.print(f"[{scene}] FAILED: {exc}")
                    checks.append(Check(f"{scene}: pipeline ran", False, str(exc).splitlines()[0]))
                    continue
                outcome = check_scene(log, self.args.seed, self.args.min_gain)
                checks += outcome.checks
                if outcome.report:
                    reports.append(outcome.report)
                try:
                    fig = self._figure(log, outcome.split_view)
                    if fig is not None:
                        figures.append(fig)
                except Exception as exc:  # noqa: BLE001 - a figure must not hide the result
                    self.print(f"[{scene}] figure failed: {exc}")
        finally:
            if mon is not None:
                mon.close()
            for c in reversed(self.children):
                c.stop()
            session.close()
        if reports:
            jp, cp = write_reports(reports, self.out, "report")
            self.print(f"report: {jp}, {cp}")
        for f in figures:
            self.print(f"figure: {f}")
        if "record" not in self.args.without:
            checks.append(check_recording(mcap))
        self.print("")
        for check in checks:
            self.print(f"{'PASS' if check.ok else 'FAIL'}  {check.name}: {check.detail}")
        ok = bool(checks) and all(ch.ok for ch in checks) and not self.args.without
        elapsed = time.monotonic() - t_start
        self.print(f"demo {'succeeded' if ok else 'FAILED'} in {elapsed:.0f} s")
        return 0 if ok else 1
