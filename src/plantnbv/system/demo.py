"""``plantnbv demo``: the whole pipeline as separate processes on loopback Zenoh.

The demo opens a Zenoh *router* session listening on ``tcp/127.0.0.1:<free port>`` (multicast
scouting off) and starts, as separate processes (their console scripts next to
``sys.executable``), connecting to it:

* ``plantnbv-record`` — records every ``plantnbv/**`` sample to ``DIR/session.mcap`` (one
  recorder for the whole demo);
* per scene (``occlusion``, then ``ambiguity``): ``plantnbv-arm run --arm sim`` started at the
  scene's start view, ``plantnbv-edge run --camera sim --scene NAME``, and
  ``plantnbv-planner run --stop-when-done``. The loop runs until the planner's stop rule holds
  (the planner exits) or a timeout; then edge and arm are stopped.

It prints a progress line per planned view (from the Segmentation, NBVGoal and ArmState messages
it subscribes to), and checks the outcome against the simulator's ground truth, re-rendered in
this process at the poses of the frames the planner planned from:

* occlusion: the hidden leaf's observed area (union of its visible surface samples over the
  planned views) grew by at least ``--min-gain`` (relative);
* ambiguity: the two leaves the start view merged were split — in some planned view each has its
  own dominant label (:func:`plantnbv.system.metrics.pair_resolved`).

It writes ``DIR/session.mcap``, ``DIR/report.json`` / ``DIR/report.csv`` (per plant: leaf count,
each leaf's area, normal, centroid; views used), ``DIR/fig-<scene>.png`` (before/after like the
paper's Fig. 6/7) and ``DIR/logs/``; stops every process (SIGTERM, wait, then SIGKILL) and exits 0
only if every check passed. A role that does not come up fails the demo with its log's tail.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plantnbv.system.errors import ComponentMissingError, DemoError, LoopError

SCENES = ("occlusion", "ambiguity")
ROLES = ("edge", "planner", "arm", "record")
SCRIPTS = {
    "edge": "plantnbv-edge",
    "planner": "plantnbv-planner",
    "arm": "plantnbv-arm",
    "record": "plantnbv-record",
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


class Child:
    """A child process with its output in a log file."""

    def __init__(self, role: str, args: list[str], log_path: Path) -> None:
        self.role = role
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
        self.popen = subprocess.Popen(
            args, stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, n: int = 15) -> str:
        try:
            if not self._log.closed:
                self._log.flush()
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    | " + ln for ln in lines[-n:])

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, wait, then SIGKILL. Returns the exit code."""
        if self.popen.poll() is None:
            try:
                self.popen.send_signal(signal.SIGTERM)
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        if not self._log.closed:
            self._log.close()
        return self.popen.returncode


@dataclass
class SceneLog:
    """What the demo saw of one scene."""

    scene: str
    segs: list = field(default_factory=list)  # (Segmentation, Frame | None)
    goals: list = field(default_factory=list)
    arm_events: list = field(default_factory=list)
    planner_status: dict = field(default_factory=dict)


class Monitor:
    """Subscribes to the loop's messages on the demo's session and prints progress."""

    def __init__(self, session, keys, printer=print) -> None:
        from plantnbv.common import codec
        from plantnbv.common.messages import ArmState, Frame, NBVGoal, Segmentation, Status

        self.codec = codec
        self.types = (ArmState, Frame, NBVGoal, Segmentation, Status)
        self.print = printer
        self.lock = threading.Lock()
        self.frames: collections.OrderedDict[int, object] = collections.OrderedDict()
        self.status: dict[str, object] = {}
        self.scene: SceneLog | None = None
        self._arm_last = ("", -2)
        self._arm_seen: set[tuple[str, int]] = set()
        self._goal_t0: dict[int, float] = {}
        self.n_frames = 0
        self.subs = [
            session.declare_subscriber(keys.frame, self._on_frame),
            session.declare_subscriber(keys.segmentation, self._on_seg),
            session.declare_subscriber(keys.goal, self._on_goal),
            session.declare_subscriber(keys.arm_state, self._on_arm),
            session.declare_subscriber(keys.all_status, self._on_status),
        ]

    def _decode(self, sample, t):
        try:
            return self.codec.decode(sample.payload.to_bytes(), t)
        except Exception:  # a bad message is not the demo's to crash on
            return None

    def _on_frame(self, sample) -> None:
        f = self._decode(sample, self.types[1])
        if f is None:
            return
        with self.lock:
            self.n_frames += 1
            self.frames[f.seq] = f
            while len(self.frames) > 90:
                self.frames.popitem(last=False)

    def _on_seg(self, sample) -> None:
        s = self._decode(sample, self.types[3])
        if s is None:
            return
        with self.lock:
            sc = self.scene
            if sc is None:
                return
            frame = self.frames.get(s.frame_seq)
            sc.segs.append((s, frame))
            k = len(sc.segs) - 1
        kinds = collections.Counter(r.kind for r in s.regions)
        regions = ", ".join(f"{k_} ×{n}" for k_, n in kinds.items()) or "none"
        self.print(
            f"[{sc.scene}] view {k} (frame {s.frame_seq}): {len(s.leaves)} leaves, "
            f"jump-edge regions: {regions}, plan {s.plan_time_s * 1e3:.1f} ms — {s.reason}"
        )

    def _on_goal(self, sample) -> None:
        g = self._decode(sample, self.types[2])
        if g is None:
            return
        with self.lock:
            if self.scene is not None:
                self.scene.goals.append(g)
            self._goal_t0[g.seq] = time.monotonic()
        self.print(
            f"    goal {g.seq}: rotate {np.degrees(g.angle_rad):+.0f}° about "
            f"{np.round(g.axis, 2).tolist()} through pivot {np.round(g.pivot_m, 3).tolist()} m"
        )

    def _on_arm(self, sample) -> None:
        a = self._decode(sample, self.types[0])
        if a is None:
            return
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
        if a.goal_seq < 0 and a.status in ("idle",):
            return
        extra = ""
        if a.status == "reached" and a.goal_seq in self._goal_t0:
            extra = f" in {time.monotonic() - self._goal_t0[a.goal_seq]:.1f} s"
        msg = f" ({a.message})" if a.message else ""
        self.print(f"    arm: {a.status} goal {a.goal_seq}{extra}{msg}")

    def _on_status(self, sample) -> None:
        st = self._decode(sample, self.types[4])
        if st is None:
            return
        with self.lock:
            self.status[st.node] = st
            if self.scene is not None and st.node == "planner":
                self.scene.planner_status = dict(st.counters)

    def seen(self, node: str) -> bool:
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


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


def _gt_world(scene: str, seed: int):
    from plantnbv.system.loop import PlantWorld

    return PlantWorld.make(scene, seed)


def check_scene(log: SceneLog, seed: int, min_gain: float) -> tuple[list[Check], dict]:
    """Ground-truth checks of one scene from what the planner planned on; and its report."""
    from plantnbv.system.metrics import pair_resolved
    from plantnbv.system.rounds import plant_report

    checks: list[Check] = []
    if not log.segs:
        return [Check(f"{log.scene}: planner planned", False, "no Segmentation received")], {}
    world = _gt_world(log.scene, seed)
    poses = [np.asarray(s.T_world_camera) for s, _ in log.segs]
    tgt = world.target_leaf_id
    vis = [world.visible(T) for T in poses]
    areas = []
    if tgt >= 0:
        union = None
        for v in vis:
            union = v[tgt].copy() if union is None else (union | v[tgt])
            areas.append(float(union.sum()) * world.sample_area_m2(tgt))
    moves = len({g.seq for g in log.goals})
    if log.scene == "occlusion":
        a0, a1 = areas[0], areas[-1]
        gain = (a1 - a0) / a0 if a0 > 0 else 0.0
        checks.append(
            Check(
                "occlusion: hidden leaf's observed area grew",
                len(poses) > 1 and gain >= min_gain,
                f"leaf {tgt}: {a0 * 1e4:.2f} cm² at the start view → {a1 * 1e4:.2f} cm² after "
                f"{len(poses) - 1} move(s) ({100 * gain:+.0f} %, need ≥ {100 * min_gain:.0f} %; "
                "ground truth)",
            )
        )
    if log.scene == "ambiguity":
        pair = world.merged_leaf_ids
        split_at = None
        merged_at_start = None
        for k, (s, _frame) in enumerate(log.segs):
            rr = world.renderer.render(poses[k], seed=0, noise=False)
            ok = pair_resolved(rr.gt_leaf_id, np.asarray(s.labels), pair)
            if k == 0:
                merged_at_start = not ok
            if ok and split_at is None:
                split_at = k
        checks.append(
            Check(
                "ambiguity: merged leaves were split",
                split_at is not None and split_at > 0 and bool(merged_at_start),
                f"leaves {list(pair)}: merged at the start view: {merged_at_start}; "
                + (f"split in view {split_at}" if split_at is not None else "never split")
                + f" ({len(poses)} views; ground-truth leaf ids vs the planner's labels)",
            )
        )
    last = log.segs[-1][0]
    fused = [
        {
            "track_id": lf.track_id if lf.track_id >= 0 else lf.id,
            "area_m2": lf.area_m2,
            "normal": lf.normal.tolist(),
            "centroid_m": lf.centroid_m.tolist(),
            "views": [len(log.segs) - 1],
        }
        for lf in last.leaves
    ]
    truth = {
        "leaves_in_plant": len(world.leaf_ids),
        "target_leaf": tgt,
        "target_area_cm2_per_view": [round(a * 1e4, 3) for a in areas],
    }
    rep = plant_report(log.scene, seed, 0, len(poses), fused, last.reason, truth, 0.0)
    rep["leaf_count_fused"] = int(log.planner_status.get("leaves_fused", len(fused)))
    rep["goals"] = moves
    rep["leaves_source"] = "last Segmentation (world frame); leaf = fused track id"
    return checks, rep


def save_figure(log: SceneLog, path: Path) -> Path | None:
    """Before/after panels (paper Fig. 6/7) from the first and last planned frames."""
    from plantnbv.common.geometry import pixel_rays
    from plantnbv.planner.core import Planner
    from plantnbv.planner.figures import FigureRow, save_rows

    pairs = [(s, f) for s, f in log.segs if f is not None]
    if not pairs:
        return None
    chosen = [pairs[0]] if len(pairs) == 1 else [pairs[0], pairs[-1]]
    rows = []
    for i, (s, f) in enumerate(chosen):
        rays = pixel_rays(f.K, f.distortion, f.height, f.width)
        pts = f.depth_m.astype(np.float64)[..., None] * rays
        regions = Planner().plan(f.depth_m, f.flags, f.K, f.T_world_camera, f.distortion).regions
        title = "before" if i == 0 else f"after {len(pairs) - 1} move(s)"
        rows.append(
            FigureRow(f.amplitude, f.flags, np.asarray(s.labels), pts, tuple(regions), title)
        )
    return save_rows(path, rows)


class Demo:
    """One demo run (see the module docstring)."""

    def __init__(self, args) -> None:
        self.args = args
        self.out = Path(args.out).resolve()
        self.logs = self.out / "logs"
        self.children: list[Child] = []
        self.current: dict[str, Child] = {}
        self._print_lock = threading.Lock()

    def print(self, line: str) -> None:
        """One whole line to stdout: zenoh's callback threads print concurrently."""
        with self._print_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def spawn(self, role: str, args: list[str], tag: str) -> Child | None:
        if role in self.args.without:
            self.print(f"  ({role} not started: --without {role})")
            return None
        c = Child(role, [console_script(SCRIPTS[role]), *args], self.logs / f"{role}-{tag}.log")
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
                        f"{c.role} exited with code {c.popen.returncode} before coming up; "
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
        world = _gt_world(scene, self.args.seed)
        T0 = world.start_pose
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
                            f"[{scene}] {c.role} died (code {c.popen.returncode}); log "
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
                        self.print(f"  {c.role} exited with code {code} (log {c.log_path})")
            with mon.lock:
                mon.scene = None
        return log

    def run(self) -> int:
        from plantnbv.common.keys import Keys
        from plantnbv.common.session import SessionConfig, free_tcp_port, open_session

        self.out.mkdir(parents=True, exist_ok=True)
        port = free_tcp_port()
        router = SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",))
        child_args = SessionConfig.loopback(port).to_args()
        t_start = time.monotonic()
        self.print(f"plantnbv demo: Zenoh router on tcp/127.0.0.1:{port}; output in {self.out}")
        session = open_session(router)
        mon = None
        checks: list[Check] = []
        reports: list[dict] = []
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
                c, rep = check_scene(log, self.args.seed, self.args.min_gain)
                checks += c
                if rep:
                    reports.append(rep)
                try:
                    fig = save_figure(log, self.out / f"fig-{scene}.png")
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
            from plantnbv.system.rounds import write_reports

            jp, cp = write_reports(reports, self.out, "report")
            self.print(f"report: {jp}, {cp}")
        for f in figures:
            self.print(f"figure: {f}")
        if "record" not in self.args.without:
            checks.append(self.check_recording(mcap))
        self.print("")
        for c in checks:
            self.print(f"{'PASS' if c.ok else 'FAIL'}  {c.name}: {c.detail}")
        ok = bool(checks) and all(c.ok for c in checks) and not self.args.without
        elapsed = time.monotonic() - t_start
        self.print(f"demo {'succeeded' if ok else 'FAILED'} in {elapsed:.0f} s")
        return 0 if ok else 1

    def check_recording(self, mcap: Path) -> Check:
        if not mcap.exists() or mcap.stat().st_size == 0:
            return Check("recording written", False, f"{mcap} missing or empty")
        try:
            from plantnbv.common.record.info import session_info

            info = session_info(mcap)
        except Exception as exc:  # noqa: BLE001 - report, do not crash
            return Check("recording written", False, f"{mcap}: unreadable: {exc}")
        counts = {ch["topic"]: int(ch["count"]) for ch in info.get("channels", [])}
        n = int(info.get("message_count", 0))
        have_goal = any(k.endswith("planner/goal") and v for k, v in counts.items())
        have_seg = any(k.endswith("planner/segmentation") and v for k, v in counts.items())
        return Check(
            "recording written",
            n > 0 and have_seg and bool(info.get("complete", False)),
            f"{mcap.name}: {mcap.stat().st_size / 1e6:.1f} MB, {n} messages, "
            f"complete: {info.get('complete')}, segmentations: {have_seg}, goals: {have_goal}",
        )


def fill_demo_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="plantnbv-demo", help="output directory (./plantnbv-demo)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (0: the canonical scenes)")
    p.add_argument(
        "--scenes", default=",".join(SCENES), help="comma-separated scenes (occlusion,ambiguity)"
    )
    p.add_argument("--max-views", type=int, default=3, help="views per scene incl. start (3)")
    p.add_argument("--rate", type=float, default=15.0, help="simulated camera rate [Hz] (15)")
    p.add_argument("--min-gain", type=float, default=0.1, help="required relative area gain (0.1)")
    p.add_argument("--scene-timeout", type=float, default=60.0, help="per scene [s] (60)")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="per role [s] (30)")
    p.add_argument(
        "--without",
        action="append",
        default=[],
        choices=ROLES,
        help="do not start this role (to show that the demo then fails); repeatable",
    )


def add_demo_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``demo`` to the umbrella CLI's subparsers (``plantnbv demo``)."""
    p = subparsers.add_parser(
        "demo",
        help="run the occlusion and ambiguity scenes through the whole pipeline (processes)",
        description=__doc__.splitlines()[0],
    )
    fill_demo_parser(p)
    return p


def run_demo(args) -> int:
    """The ``plantnbv demo`` command. Returns the exit code."""
    args.scenes = [s for s in str(args.scenes).split(",") if s]
    bad = [s for s in args.scenes if s not in SCENES]
    if bad or not args.scenes:
        print(f"plantnbv demo: unknown scenes {bad}: expected some of {SCENES}", file=sys.stderr)
        return 2
    if args.max_views < 2:
        print("plantnbv demo: --max-views must be >= 2 (a start view and a move)", file=sys.stderr)
        return 2
    try:
        return Demo(args).run()
    except (LoopError, DemoError) as exc:
        print(f"plantnbv demo: {exc}", file=sys.stderr)
        return 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="plantnbv demo", description=__doc__.splitlines()[0])
    fill_demo_parser(p)
    return run_demo(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
