"""Safety rules, planning of NBV-like goals, and the simulated WAM (tracking + heartbeat)."""

from __future__ import annotations

import ast
import contextlib
import subprocess
import sys
import time

import numpy as np
import pytest

from plantnbv.arm_bridge.errors import ArmConfigError, ArmDriverError, SafetyError
from plantnbv.arm_bridge.ik import IKConfig
from plantnbv.arm_bridge.kinematics import camera_pose_world, camera_positions_world
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
from plantnbv.arm_bridge.planning import (
    ARC_STEP_RAD,
    PlanCache,
    arc_waypoints,
    check_reachability,
    plan_goal,
)
from plantnbv.arm_bridge.safety import SafetyConfig, check_camera_positions, check_goal
from plantnbv.arm_bridge.sim_wam import SimWAM, SimWAMConfig
from plantnbv.arm_bridge.trajectory import TrajectoryLimits, plan_joint_trajectory
from plantnbv.common.geometry import look_at, rotate_pose_about, rotation_about_axis

Q0 = np.array(DEFAULT_START_Q_RAD)


@pytest.fixture(scope="module")
def wam():
    return WamModel()


def test_goal_field_rules():
    cfg = SafetyConfig(allowed_planners=("planner-a",), goal_timeout_s=1.0)
    T = np.eye(4)
    check_goal(cfg, T, np.zeros(3), "planner-a", 10**9, 10**9 + 5 * 10**8)
    bad = T.copy()
    bad[0, 3] = np.nan
    cases = [
        ((bad, np.zeros(3), "planner-a", 0, 0), "non_finite"),
        ((T, np.array([np.inf, 0, 0]), "planner-a", 0, 0), "non_finite"),
        ((T, np.zeros(3), "planner-a", 0, 2 * 10**9), "stale"),
        ((T, np.zeros(3), "intruder", 0, 0), "unknown_sender"),
        ((np.diag([1.0, 1.0, -1.0, 1.0]), np.zeros(3), "planner-a", 0, 0), "bad_goal"),
    ]
    for args, reason in cases:
        with pytest.raises(SafetyError) as info:
            check_goal(cfg, *args)
        assert info.value.reason == reason
    # Default: any sender.
    check_goal(SafetyConfig(), T, None, "anyone", 0, 0)


def test_workspace_and_plant_distance_rules():
    cfg = SafetyConfig()
    pivot = np.array([0.55, 0.0, 0.2])
    ok = np.array([[0.55, 0.0, 0.40], [0.55, 0.1, 0.38]])
    check_camera_positions(cfg, ok, pivot)
    with pytest.raises(SafetyError) as info:
        check_camera_positions(cfg, np.array([[0.55, 0, 0.4], [0.55, 0, -0.1]]), pivot)
    assert info.value.reason == "workspace"
    with pytest.raises(SafetyError) as info:
        check_camera_positions(
            cfg, np.array([[0.55, 0, 0.4], [0.55, 0, 0.3], [0.55, 0, 0.4]]), pivot
        )
    assert info.value.reason == "plant_distance" and "path sample 1" in str(info.value)
    # A start already closer than the minimum may move, but not closer still.
    check_camera_positions(cfg, np.array([[0.55, 0, 0.32], [0.55, 0, 0.33]]), pivot)
    boxed = SafetyConfig(plant_box_min_m=(0.4, -0.1, 0.0), plant_box_max_m=(0.7, 0.1, 0.2))
    with pytest.raises(SafetyError, match="plant_distance"):
        check_camera_positions(boxed, np.array([[0.55, 0, 0.5], [0.55, 0, 0.3]]), None)


def test_a_path_may_not_cut_in_towards_the_pivot_of_a_far_turn():
    cfg = SafetyConfig()
    pivot = np.array([0.55, 0.0, 0.2])

    def path(*dist_m):  # camera samples straight above the pivot at these distances
        return np.array([[0.55, 0.0, 0.2 + d] for d in dist_m])

    # A turn about the plant's middle from 0.32 m: cutting in to 0.22 m sweeps the plant, though
    # it stays beyond min_plant_distance_m; 4 cm nearer than the ends is within the margin.
    with pytest.raises(SafetyError) as info:
        check_camera_positions(cfg, path(0.32, 0.22, 0.32), pivot)
    assert info.value.reason == "plant_distance" and "nearer than a turn" in str(info.value)
    check_camera_positions(cfg, path(0.32, 0.28, 0.32), pivot)
    # A turn that moves out from 0.20 to 0.35 m: its middle is at 0.275 m, so a path through
    # 0.16 m cuts in 11.5 cm (it was judged against the nearer end, 4 cm, before stop 27).
    with pytest.raises(SafetyError, match="nearer than a turn"):
        check_camera_positions(cfg, path(0.20, 0.16, 0.35), pivot)
    check_camera_positions(cfg, path(0.20, 0.24, 0.35), pivot)
    # A turn about a leaf at the working distance: the minimum distance rule alone, as before.
    check_camera_positions(cfg, path(0.20, 0.151, 0.18), pivot)
    # The goal pose alone (two samples) and a configuration without the pivot rule.
    check_camera_positions(cfg, path(0.32, 0.22), pivot)
    check_camera_positions(SafetyConfig(pivot_path_margin_m=1.0), path(0.32, 0.22, 0.32), pivot)
    with pytest.raises(ArmConfigError, match="pivot_path_margin_m"):
        SafetyConfig(pivot_path_margin_m=-0.1)


def _nbv_goal(rng, wam):
    """A start view looking down at a leaf and its 45° rotation about a horizontal axis."""
    p = np.array([rng.uniform(0.45, 0.65), rng.uniform(-0.2, 0.2), rng.uniform(0.10, 0.30)])
    tilt, az, dist = (
        np.radians(rng.uniform(0, 30)),
        rng.uniform(0, 2 * np.pi),
        rng.uniform(0.15, 0.2),
    )
    view_dir = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    T0 = look_at(p - dist * view_dir, p, up_world=(1.0, 0.0, 0.0))
    th = rng.uniform(0, 2 * np.pi)
    R = rotation_about_axis([np.cos(th), np.sin(th), 0.0], np.radians(45) * rng.choice([-1, 1]))
    G = np.eye(4)
    G[:3, :3] = R @ T0[:3, :3]
    G[:3, 3] = p + R @ (T0[:3, 3] - p)
    return T0, G, p


def test_planned_nbv_paths_pass_every_rule(wam):
    rng = np.random.default_rng(7)
    cfg, lim, ik = SafetyConfig(), TrajectoryLimits(), IKConfig()
    planned = 0
    for _ in range(25):
        T0, G, p = _nbv_goal(rng, wam)
        r0 = check_reachability(wam, Q0, T0, ik, cfg, rng)
        if not r0.reachable:
            continue
        try:
            plan = plan_goal(wam, r0.q_rad, np.zeros(7), G, p, ik, lim, cfg, rng)
        except SafetyError as exc:
            assert exc.reason in ("unreachable", "plant_distance", "workspace")
            continue
        planned += 1
        pos = camera_positions_world(wam, plan.trajectory.q_rad)
        d = np.linalg.norm(pos - p, axis=1)
        assert np.all(d[1:] >= min(0.15, d[0]) - cfg.distance_tolerance_m)
        assert np.all(pos >= np.array(cfg.workspace_min_m)) and np.all(pos <= cfg.workspace_max_m)
        T_end = camera_pose_world(wam, plan.trajectory.q_end)
        np.testing.assert_allclose(T_end, G, atol=1e-4)
    assert planned >= 12  # most such goals are plannable (measured ~80 % in bench)


def test_reachability_reports_joint_distance_and_reasons(wam):
    T = camera_pose_world(wam, Q0 + 0.1)
    r = check_reachability(wam, Q0, T, IKConfig(), SafetyConfig(), np.random.default_rng(0))
    assert r.reachable and r.joint_distance_rad == pytest.approx(np.max(np.abs(r.q_rad - Q0)))
    far = np.eye(4)
    far[:3, 3] = [0.9, 0.0, 1.1]
    r = check_reachability(wam, Q0, far, IKConfig(time_budget_s=0.02), SafetyConfig())
    assert not r.reachable and r.reason.startswith("unreachable")
    low = T.copy()
    low[2, 3] = -0.3
    r = check_reachability(wam, Q0, low, IKConfig(), SafetyConfig())
    assert not r.reachable and "workspace" in r.reason


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _drive(sim, clock, traj, rate_hz=100.0, stop_after_s=None, extra_s=0.5):
    dt = 1.0 / sim.config.rate_hz
    next_cmd = 0.0
    while clock.t < traj.duration_s + extra_s:
        if clock.t >= next_cmd and (stop_after_s is None or clock.t < stop_after_s):
            if clock.t <= traj.duration_s + 0.05:
                sim.command(*traj.sample(clock.t), goal_seq=1)
            next_cmd += 1.0 / rate_hz
        clock.t += dt
        sim.step(dt)


def test_sim_tracks_and_reaches():
    clock = _Clock()
    sim = SimWAM(Q0, threaded=False, clock=clock)
    assert sim.state().status == "idle"
    q1 = Q0 + np.array([0.3, -0.2, 0.5, -0.4, 0.1, 0.2, -1.0])
    traj = plan_joint_trajectory(Q0, q1, TrajectoryLimits())
    _drive(sim, clock, traj)
    s = sim.state()
    assert s.status == "reached"
    np.testing.assert_allclose(s.q_rad, q1, atol=1e-5)
    assert np.max(np.abs(s.dq_rad_s)) < 1e-3


def test_sim_heartbeat_fault_stops_the_arm():
    clock = _Clock()
    cfg = SimWAMConfig()
    sim = SimWAM(Q0, cfg, threaded=False, clock=clock)
    q1 = Q0.copy()
    q1[0] += 1.0
    traj = plan_joint_trajectory(Q0, q1, TrajectoryLimits())
    _drive(sim, clock, traj, stop_after_s=1.0, extra_s=0.0)
    s = sim.state()
    assert s.status == "fault" and "heartbeat" in s.message
    assert np.max(np.abs(s.dq_rad_s)) == 0.0  # braked to rest
    assert 0.0 < s.q_rad[0] - Q0[0] < 0.5  # stopped part-way, well short of the goal
    with pytest.raises(ArmDriverError, match="fault"):
        sim.command(q1, np.zeros(7))
    sim.clear_fault()
    sim.command(q1, np.zeros(7))
    assert sim.state().status == "moving"


def test_sim_no_fault_when_idle_without_setpoints():
    clock = _Clock()
    sim = SimWAM(Q0, threaded=False, clock=clock)
    sim.command(Q0, np.zeros(7))
    for _ in range(500):
        clock.t += 0.004
        sim.step(0.004)
    assert sim.state().status == "reached"  # at rest: silence is fine


def test_sim_rejects_bad_setpoints():
    sim = SimWAM(Q0, threaded=False)
    with pytest.raises(ArmDriverError, match="joint limits"):
        sim.command(np.full(7, 3.5), np.zeros(7))
    with pytest.raises(ArmDriverError, match="non-finite"):
        sim.command(np.full(7, np.nan), np.zeros(7))
    with pytest.raises(ArmDriverError, match="velocity"):
        sim.command(Q0, np.full(7, 5.0))


def test_sim_threaded_rate():

    sim = SimWAM(Q0, threaded=True)
    with sim:
        time.sleep(0.5)
        steps = sim.steps
    assert steps >= 50  # ≥ 100 Hz even on a loaded 2-core machine (nominal 250 Hz)


def test_reachability_with_the_pivot_answers_what_the_bridge_will_do(wam):
    """Given the goal's pivot, "reachable" means the bridge plans the move (path included)."""
    rng = np.random.default_rng(11)
    # IK's budget is wall-clock time: a generous one keeps the answers independent of the load.
    cfg, lim, ik = SafetyConfig(), TrajectoryLimits(), IKConfig(time_budget_s=1.0)
    pose_only_ok_path_refused = agreed = rescued_by_arc = 0
    for i in range(60):
        T0, G, p = _nbv_goal(rng, wam)
        r0 = check_reachability(wam, Q0, T0, ik, cfg, np.random.default_rng(0))
        if not r0.reachable:
            continue
        pose = check_reachability(wam, r0.q_rad, G, ik, cfg, np.random.default_rng(i))
        for arc in (0.0, ARC_STEP_RAD):  # without the arc path, and with it (the default)
            full = check_reachability(
                wam, r0.q_rad, G, ik, cfg, np.random.default_rng(i), pivot_m=p, limits=lim,
                arc_step_rad=arc,
            )  # fmt: skip
            try:
                plan = plan_goal(
                    wam, r0.q_rad, np.zeros(7), G, p, ik, lim, cfg, np.random.default_rng(i),
                    arc_step_rad=arc,
                )  # fmt: skip
                planned = True
                assert arc > 0.0 or plan.via != "arc"
            except SafetyError:
                planned = False
            assert full.reachable == planned, (i, arc, full.reason)
            agreed += 1
            if pose.reachable and not full.reachable:
                assert "plant_distance" in full.reason, full.reason
                pose_only_ok_path_refused += arc == 0.0
            if full.reachable:
                assert pose.reachable
                rescued_by_arc += arc > 0.0 and plan.via == "arc"
    assert agreed >= 60
    assert pose_only_ok_path_refused >= 1  # the path check changes the answer for some goals
    assert rescued_by_arc >= 1  # and the arc about the pivot plans some of those
    # a NaN pivot means "the pose only"
    T0, G, p = _nbv_goal(np.random.default_rng(3), wam)
    a = check_reachability(wam, Q0, G, ik, cfg, np.random.default_rng(0))
    b = check_reachability(
        wam, Q0, G, ik, cfg, np.random.default_rng(0), pivot_m=np.full(3, np.nan)
    )
    assert a.reachable == b.reachable and a.reason == b.reason


def test_plan_cache_reuses_the_queried_plan_only_for_the_same_move(wam):
    rng = np.random.default_rng(5)
    cfg, lim, ik = SafetyConfig(), TrajectoryLimits(), IKConfig()
    for _ in range(40):
        T0, G, p = _nbv_goal(rng, wam)
        r0 = check_reachability(wam, Q0, T0, ik, cfg, rng)
        if not r0.reachable:
            continue
        cache = PlanCache(max_age_s=5.0)
        r = check_reachability(wam, r0.q_rad, G, ik, cfg, rng, pivot_m=p, limits=lim, cache=cache)
        if r.reachable:
            break
    else:
        pytest.fail("no reachable NBV goal among 40")
    q = r0.q_rad
    plan = plan_goal(wam, q, np.zeros(7), G, p, ik, lim, cfg, rng, reuse=cache)
    assert plan is cache.get(q, np.zeros(7), G, p) and cache.hits == 2  # the queried plan
    # the same question again is answered from the kept plan, not planned anew
    again = check_reachability(wam, q, G, ik, cfg, rng, pivot_m=p, limits=lim, cache=cache)
    assert cache.hits == 3 and again.reachable
    np.testing.assert_array_equal(again.q_rad, r.q_rad)
    assert again.joint_distance_rad == r.joint_distance_rad
    np.testing.assert_allclose(plan.trajectory.q_rad[0], q, atol=1e-12)  # starts where we are
    np.testing.assert_allclose(camera_pose_world(wam, plan.trajectory.q_end), G, atol=1e-4)
    # any difference in the move means a fresh plan
    assert cache.get(q + 1e-3, np.zeros(7), G, p) is None  # the arm has moved
    assert cache.get(q, np.full(7, 0.01), G, p) is None  # the arm is moving
    G2 = G.copy()
    G2[0, 3] += 1e-4
    assert cache.get(q, np.zeros(7), G2, p) is None  # another pose
    assert cache.get(q, np.zeros(7), G, p + 1e-4) is None  # another pivot
    assert cache.get(q, np.zeros(7), G, None) is None  # no pivot: not the queried move
    now = [0.0]
    aging = PlanCache(max_age_s=1.0, clock=lambda: now[0])
    aging.put(q, G, p, plan)
    now[0] = 1.0
    assert aging.get(q, np.zeros(7), G, p) is plan  # still valid at its age limit
    now[0] = 1.001
    assert aging.get(q, np.zeros(7), G, p) is None  # too old
    assert cache.hits == 3


def test_the_arc_path_follows_a_turn_about_the_pivot():
    """Waypoints of a turn about an axis through the pivot lie on that turn: each keeps its
    distance from the pivot (interpolated between the ends), looks where the turn points it, and
    no step exceeds the spacing."""
    pivot = np.array([0.6, 0.1, 0.3])
    T0 = np.eye(4)
    T0[:3, 3] = pivot + np.array([-0.25, 0.0, 0.0])
    T0[:3, :3] = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # z towards +x
    axis = np.array([0.0, 0.0, 1.0])
    for turn_deg, dist_m in ((120.0, 0.25), (70.0, 0.35)):
        G = rotate_pose_about(T0, axis, np.radians(turn_deg), pivot)
        G[:3, 3] = pivot + dist_m * (G[:3, 3] - pivot) / np.linalg.norm(G[:3, 3] - pivot)
        way = arc_waypoints(T0, G, pivot, ARC_STEP_RAD)
        n = int(np.ceil(np.radians(turn_deg) / ARC_STEP_RAD))
        assert len(way) == n - 1
        poses = [T0, *way, G]
        for k, T in enumerate(poses):
            f = k / n
            want = rotate_pose_about(T0, axis, f * np.radians(turn_deg), pivot)
            np.testing.assert_allclose(T[:3, :3], want[:3, :3], atol=1e-9)
            d = np.linalg.norm(T[:3, 3] - pivot)
            assert abs(d - (0.25 + f * (dist_m - 0.25))) < 1e-9
            # still looking at the pivot, as the turn keeps it
            ray = (pivot - T[:3, 3]) / d
            assert ray @ T[:3, 2] > np.cos(np.radians(1e-6)) - 1e-9
        steps = [
            np.arccos(np.clip(((a[:3, :3].T @ b[:3, :3]).trace() - 1) / 2, -1, 1))
            for a, b in zip(poses, poses[1:], strict=False)
        ]
        assert max(steps) <= ARC_STEP_RAD + 1e-9
    assert arc_waypoints(T0, T0, pivot, ARC_STEP_RAD) == []


def test_the_backed_off_start_is_solved_once_per_start(wam, monkeypatch):
    """Goals planned from one start share its backed-off IK through the cache; the plans are the
    ones made without it, and a new start (or a moving arm) solves it anew."""
    calls = []

    def solver(q):
        def solve():
            calls.append(1)
            return None if q is None else np.array(q, dtype=float)

        return solve

    memo = PlanCache()
    q = np.arange(7.0)
    a = memo.backed_off_start(q, 0.08, solver(q + 1))
    b = memo.backed_off_start(q, 0.08, solver(q + 2))  # kept: the solver is not asked
    np.testing.assert_array_equal(a, q + 1)
    np.testing.assert_array_equal(b, q + 1)
    a[0] = 99.0  # a copy: the kept answer does not change
    np.testing.assert_array_equal(memo.backed_off_start(q, 0.08, solver(None)), q + 1)
    assert memo.backed_off_start(q, 0.16, solver(None)) is None  # another distance: solved
    assert memo.backed_off_start(q, 0.16, solver(q)) is None  # "out of reach" is kept too
    np.testing.assert_array_equal(memo.backed_off_start(q + 1e-9, 0.08, solver(q)), q)  # new start
    assert len(calls) == 3
    # plans through the back-off: the same with the cache as without it, with fewer IK solves
    from plantnbv.arm_bridge import planning

    solves = {"start": 0, "without": 0, "with": 0}
    mode = ["start"]
    real_solve = planning.solve_ik_world

    def counting(*args, **kwargs):
        solves[mode[0]] += 1
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(planning, "solve_ik_world", counting)
    rng = np.random.default_rng(2)
    cfg, lim, ik = SafetyConfig(), TrajectoryLimits(), IKConfig(time_budget_s=1.0)
    vias = []
    for _ in range(80):
        T0, G, p = _nbv_goal(rng, wam)
        mode[0] = "start"
        r0 = check_reachability(wam, Q0, T0, ik, cfg, np.random.default_rng(0))
        if not r0.reachable:
            continue
        cache = PlanCache()
        for k in range(3):  # three goals from that start: the second and third reuse its IK
            Gk = G.copy()
            Gk[:3, 3] += 0.01 * k * T0[:3, 0]
            plans = []
            for mode[0], reuse in (("without", None), ("with", cache)):
                try:
                    plans.append(
                        plan_goal(
                            wam,
                            r0.q_rad,
                            np.zeros(7),
                            Gk,
                            p,
                            ik,
                            lim,
                            cfg,
                            np.random.default_rng(k),
                            reuse=reuse,
                        )  # fmt: skip
                    )
                except SafetyError as exc:
                    plans.append(exc.code)
            if not all(hasattr(x, "via") for x in plans):
                assert plans[0] == plans[1]  # both refused, for the same reason
                continue
            assert plans[0].via == plans[1].via
            np.testing.assert_array_equal(plans[0].trajectory.q_rad, plans[1].trajectory.q_rad)
            vias.append(plans[0].via)
        if vias.count("retreat") + vias.count("arc") >= 4:
            break
    assert vias.count("retreat") + vias.count("arc") >= 4, vias
    assert solves["with"] < solves["without"], (solves, vias)


def test_a_turn_whose_chord_cuts_in_takes_the_arc_first(wam, monkeypatch):
    """The arc is tried before the back-off paths exactly when the straight chord between the
    two views would break the pivot rule (a wide turn about the pivot); other moves keep the
    back-off paths first."""
    from plantnbv.arm_bridge import planning

    cfg = SafetyConfig()
    pivot = np.array([0.55, 0.0, 0.15])
    T0 = look_at(pivot + np.array([0.0, 0.0, 0.25]), pivot, up_world=(1.0, 0.0, 0.0))
    wide, narrow = (rotate_pose_about(T0, [1.0, 0.0, 0.0], np.radians(a), pivot) for a in (100, 30))
    assert planning._chord_cuts_in(T0, wide, pivot, cfg)
    assert not planning._chord_cuts_in(T0, narrow, pivot, cfg)
    assert not planning._chord_cuts_in(T0, wide, None, cfg)
    # the order the planner follows: record which path is tried first
    tried: list[str] = []
    real_arc = planning._arc_plan

    def arc_spy(*args, **kwargs):
        tried.append("arc")
        return real_arc(*args, **kwargs)

    real_solve = planning.solve_ik_world

    def solve_spy(w, T, *args, **kwargs):
        if not any(np.allclose(T, G) for G in goals):
            tried.append("ik")  # a back-off pose (or an arc waypoint)
        return real_solve(w, T, *args, **kwargs)

    monkeypatch.setattr(planning, "_arc_plan", arc_spy)
    monkeypatch.setattr(planning, "solve_ik_world", solve_spy)
    lim, ik = TrajectoryLimits(), IKConfig(time_budget_s=1.0)
    rng = np.random.default_rng(8)
    firsts = {True: set(), False: set()}
    for _ in range(60):
        T_start, G, p = _nbv_goal(rng, wam)
        th = rng.uniform(0.0, 2.0 * np.pi)
        for angle_deg in (45.0, 110.0):
            Gk = rotate_pose_about(T_start, [np.cos(th), np.sin(th), 0.0], np.radians(angle_deg), p)
            goals = [Gk]
            r0 = check_reachability(wam, Q0, T_start, ik, cfg, np.random.default_rng(0))
            if not r0.reachable:
                continue
            T_held = camera_pose_world(wam, r0.q_rad)
            tried.clear()
            with contextlib.suppress(SafetyError):
                plan_goal(wam, r0.q_rad, np.zeros(7), Gk, p, ik, lim, cfg, np.random.default_rng(0))
            if not tried:
                continue  # direct path, or refused before any other path
            firsts[planning._chord_cuts_in(T_held, Gk, p, cfg)].add(tried[0])
    assert firsts[True] == {"arc"}
    assert firsts[False] == {"ik"}


def test_warm_kernels_compiles_what_planning_uses():
    """After ``warm_kernels``, planning a move compiles (or loads) nothing more: the node's
    first query does not wait for the compiler. In a fresh process, where no kernel has a
    signature yet."""
    code = """
import numpy as np
from plantnbv.arm_bridge import analytic_ik, kinematics, planning
from plantnbv.arm_bridge.ik import IKConfig
from plantnbv.arm_bridge.model import DEFAULT_START_Q_RAD, WamModel
from plantnbv.arm_bridge.safety import SafetyConfig
from plantnbv.arm_bridge.trajectory import TrajectoryLimits
from plantnbv.common.geometry import look_at, rotate_pose_about

kernels = (kinematics._serial_chain, analytic_ik._sweep)
print([len(k.signatures) for k in kernels])
wam = WamModel()
planning.warm_kernels(wam)
before = [len(k.signatures) for k in kernels]
pivot = np.array([0.55, 0.0, 0.15])
T0 = look_at(pivot + [0.0, 0.0, 0.2], pivot, up_world=(1.0, 0.0, 0.0))
q0 = np.array(DEFAULT_START_Q_RAD)
cfg, lim, ik = SafetyConfig(), TrajectoryLimits(), IKConfig(time_budget_s=1.0)
for angle_deg in (30.0, 60.0, 110.0, 170.0):  # reached and refused, by every path
    G = rotate_pose_about(T0, [0.0, 1.0, 0.0], np.radians(angle_deg), pivot)
    planning.check_reachability(wam, q0, G, ik, cfg, pivot_m=pivot, limits=lim)
    planning.check_reachability(wam, q0, G, ik, cfg)
print(before)
print([len(k.signatures) for k in kernels])
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    ).stdout.split("\n")
    fresh, warmed, after = (ast.literal_eval(line) for line in out[:3])
    assert fresh == [0, 0]  # nothing compiled before
    assert all(n >= 1 for n in warmed)
    assert after == warmed
