"""IK: success on FK-of-random targets, nearest solution from the seed, failure carries residual."""

from __future__ import annotations

import numpy as np
import pytest

from plantnbv.arm_bridge.analytic_ik import forward_flange, swivel_solutions
from plantnbv.arm_bridge.errors import IKError
from plantnbv.arm_bridge.ik import IKConfig, solve_ik, solve_ik_world
from plantnbv.arm_bridge.kinematics import frame_pose, pose_error
from plantnbv.arm_bridge.model import ArmModelConfig, WamModel


@pytest.fixture(scope="module")
def wam():
    return WamModel()


@pytest.mark.parametrize("frame", ["flange", "camera"])
def test_ik_success_rate_on_random_reachable_targets(wam, frame):
    rng = np.random.default_rng(1234)
    n, ok = 200, 0
    # Bounded by restarts, not wall-clock time, so the result does not depend on machine load.
    cfg = IKConfig(time_budget_s=10.0, max_restarts=30)
    for _ in range(n):
        q_true = wam.random_q(rng)
        T = frame_pose(wam, q_true, frame)
        seed = wam.random_q(rng)  # cold start
        try:
            r = solve_ik(wam, T, seed, cfg, frame, rng)
        except IKError:
            continue
        ok += 1
        assert wam.within_limits(r.q)
        ep, er = pose_error(frame_pose(wam, r.q, frame), T)
        assert ep < cfg.tol_position_m * 1.01 and er < cfg.tol_rotation_rad * 1.01
    assert ok / n >= 0.99, f"IK success {ok}/{n}"


def test_ik_seeded_near_answer_returns_that_solution(wam):
    # A redundant arm has many solutions; from a seed close to one, the solver must find that one.
    rng = np.random.default_rng(5)
    for _ in range(50):
        q_true = wam.random_q(rng, margin_rad=0.2)
        T = frame_pose(wam, q_true, "flange")
        seed = wam.clamp_to_limits(q_true + rng.normal(0.0, 0.05, 7))
        r = solve_ik(wam, T, seed, frame="flange", rng=rng)
        assert r.attempts == 1
        assert np.max(np.abs(r.q - q_true)) < 0.2


def test_ik_already_at_target_does_not_move(wam):
    q = np.array([0.2, 0.5, -0.3, 1.8, 0.1, 0.3, -0.4])
    r = solve_ik(wam, frame_pose(wam, q, "camera"), q)
    np.testing.assert_allclose(r.q, q, atol=1e-12)
    assert r.iterations == 1


def test_ik_world_frame_target():
    T_wb = np.eye(4)
    T_wb[:3, 3] = [0.2, -0.1, 0.05]
    wam = WamModel(ArmModelConfig(T_world_base=T_wb.tolist()))
    q = np.array([0.1, 0.6, 0.2, 1.9, -0.2, 0.4, 0.3])
    T_world = T_wb @ frame_pose(wam, q, "camera")
    r = solve_ik_world(wam, T_world, q + 0.05, rng=np.random.default_rng(0))
    ep, er = pose_error(T_wb @ frame_pose(wam, r.q, "camera"), T_world)
    assert ep < 1e-5 and er < 1e-4


def test_unreachable_target_raises_with_residual(wam):
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.0, 0.5]  # 2 m away: beyond the ~1 m reach
    with pytest.raises(IKError) as info:
        solve_ik(wam, T, np.zeros(7), IKConfig(time_budget_s=0.02), rng=np.random.default_rng(0))
    err = info.value
    assert err.position_error_m > 0.5
    assert err.attempts >= 1
    assert err.q_best is not None and wam.within_limits(err.q_best)
    assert "best residual" in str(err)


def test_bad_target_raises(wam):
    with pytest.raises(IKError, match="finite 4x4"):
        solve_ik(wam, np.full((4, 4), np.nan), np.zeros(7))
    with pytest.raises(IKError, match="rotation"):
        solve_ik(wam, np.diag([2.0, 1.0, 1.0, 1.0]), np.zeros(7))


def test_an_iteration_budget_gives_the_same_answer_however_slow_the_clock(wam, monkeypatch):
    """With ``max_total_iters`` the solver stops after a fixed amount of work: the same starts,
    the same answer, on a machine 50× slower (a clock that runs 1 ms per call). A wall-clock
    budget alone stops early there and gives up on a target the fast run reaches."""
    import time

    from plantnbv.arm_bridge import ik as ik_mod

    rng = np.random.default_rng(4)
    targets = [frame_pose(wam, wam.random_q(rng), "camera") for _ in range(6)]
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]  # out of reach: every restart runs until the budget ends
    # random restarts only: the closed-form sweep would refuse the far target at once
    cfg = IKConfig(time_budget_s=5.0, max_total_iters=600, analytic_restarts=False)

    def run():
        out = []
        for k, T in enumerate([*targets, far]):
            try:
                r = solve_ik(wam, T, np.zeros(7), cfg, rng=np.random.default_rng(k))
                out.append((r.q.round(12).tolist(), r.iterations, r.attempts))
            except IKError as exc:
                out.append(("refused", exc.attempts))
        return out

    fast = run()
    real = time.perf_counter
    ticks = [0]

    def slow_clock():
        ticks[0] += 1
        return real() + 1e-3 * ticks[0]

    monkeypatch.setattr(ik_mod.time, "perf_counter", slow_clock)
    assert run() == fast
    assert fast[-1][0] == "refused" and fast[-1][1] > 1  # the far target used restarts
    # the wall-clock budget alone on the slow clock: fewer restarts on the far target
    with pytest.raises(IKError) as info:
        solve_ik(
            wam, far, np.zeros(7), IKConfig(time_budget_s=0.05, analytic_restarts=False),
            rng=np.random.default_rng(6),
        )  # fmt: skip
    assert info.value.attempts < fast[-1][1]


def test_closed_form_chain_is_the_pinocchio_model(wam):
    rng = np.random.default_rng(11)
    q = np.array([wam.random_q(rng) for _ in range(50)])
    T = forward_flange(q)
    for qi, Ti in zip(q, T, strict=True):
        np.testing.assert_allclose(Ti, frame_pose(wam, qi, "flange"), atol=1e-12)


def test_swivel_sweep_solves_random_reachable_poses(wam):
    """Every returned configuration lies in the limits and reproduces the pose (pinocchio FK);
    a configuration drawn in the limits is found again up to the swivel step."""
    rng = np.random.default_rng(12)
    nearest = []
    for _ in range(100):
        q_true = wam.random_q(rng)
        T = frame_pose(wam, q_true, "flange")
        sols = swivel_solutions(wam, T)
        assert len(sols) > 0
        assert all(wam.within_limits(s) for s in sols)
        for s in sols[:: max(1, len(sols) // 8)]:
            ep, er = pose_error(frame_pose(wam, s, "flange"), T)
            assert ep < 1e-9 and er < 1e-7  # log of a near-identity rotation: ~√ε
        nearest.append(np.abs(sols - q_true).max(axis=1).min())
    assert np.median(nearest) < 0.02


def test_swivel_sweep_is_empty_out_of_reach_and_beyond_the_limits(wam):
    far = np.eye(4)
    far[:3, 3] = [0.95, 0.0, 0.346]  # wrist centre 0.89 m from the shoulder: reach is 0.855
    assert len(swivel_solutions(wam, far)) == 0
    near = np.eye(4)
    near[:3, 3] = [0.05, 0.0, 0.346 + 0.06]  # wrist centre at the shoulder
    assert len(swivel_solutions(wam, near)) == 0
    # in reach, but only with the elbow bent past its limit: narrow the limit and the pose goes
    q = np.array([0.3, 0.8, -0.2, 2.6, 0.4, 0.5, 0.1])
    T = frame_pose(wam, q, "flange")
    assert len(swivel_solutions(wam, T)) > 0
    upper = list(wam.upper_rad)
    upper[3] = 1.5
    narrow = WamModel(ArmModelConfig(upper_rad=tuple(upper)))
    assert len(swivel_solutions(narrow, T)) == 0
    assert swivel_solutions(wam, np.full((4, 4), np.nan)).shape == (0, 7)


def test_unreachable_pose_is_refused_without_random_restarts(wam):
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]
    with pytest.raises(IKError, match="closed-form sweep") as info:
        solve_ik(wam, far, np.zeros(7), IKConfig(time_budget_s=5.0), rng=np.random.default_rng(0))
    assert info.value.attempts == 1
    assert info.value.position_error_m > 0.5


def test_closed_form_starts_rescue_a_cold_seed(wam):
    """From a random seed, one closed-form restart reaches what the DLS start alone misses."""
    rng = np.random.default_rng(13)
    one = IKConfig(time_budget_s=10.0, max_restarts=1)
    plain = IKConfig(time_budget_s=10.0, max_restarts=1, analytic_restarts=False)
    ok = {"closed_form": 0, "random": 0}
    for _ in range(100):
        T = frame_pose(wam, wam.random_q(rng), "camera")
        seed = wam.random_q(rng)
        for name, cfg in (("closed_form", one), ("random", plain)):
            try:
                r = solve_ik(wam, T, seed, cfg, "camera", np.random.default_rng(0))
            except IKError:
                continue
            ok[name] += 1
            ep, er = pose_error(frame_pose(wam, r.q, "camera"), T)
            assert ep < 1e-5 and er < 1e-4 and wam.within_limits(r.q)
    assert ok["closed_form"] == 100
    assert ok["random"] < ok["closed_form"]


def test_the_early_sweep_refuses_sooner_and_changes_no_answer(wam):
    """The closed-form sweep runs when the seeded start has not converged after
    ``sweep_after_iters`` iterations: an empty sweep refuses the pose there instead of after the
    stall, and a non-empty one lets the seeded start go on exactly as before (probe off = the
    sweep after the stall, as it was)."""
    rng = np.random.default_rng(21)
    early, late = (
        IKConfig(time_budget_s=10.0),
        IKConfig(time_budget_s=10.0, sweep_after_iters=10**6),
    )
    slow = 0
    for _ in range(40):
        q_true = wam.random_q(rng)
        T = frame_pose(wam, q_true, "camera")
        for seed in (q_true + rng.normal(0.0, 0.3, 7), wam.random_q(rng)):  # warm and cold
            a = solve_ik(wam, T, seed, early, "camera", np.random.default_rng(0))
            b = solve_ik(wam, T, seed, late, "camera", np.random.default_rng(0))
            np.testing.assert_array_equal(a.q, b.q)
            assert (a.iterations, a.attempts) == (b.iterations, b.attempts)
            slow += a.iterations > early.sweep_after_iters
    assert slow >= 5  # the probe fired on these, and the seeded start went on
    # in reach of the elbow but not of its (narrowed) limit: refused after the probe's iterations
    upper = list(wam.upper_rad)
    upper[3] = 1.5
    narrow = WamModel(ArmModelConfig(upper_rad=tuple(upper)))
    T = frame_pose(wam, np.array([0.3, 0.8, -0.2, 2.6, 0.4, 0.5, 0.1]), "flange")
    seed = np.array([0.3, 0.8, -0.2, 1.4, 0.4, 0.5, 0.1])
    refusals = []
    for cfg in (early, late):
        with pytest.raises(IKError, match="closed-form sweep") as info:
            solve_ik(narrow, T, seed, cfg, "flange", np.random.default_rng(0))
        refusals.append(info.value)
    assert refusals[0].attempts == refusals[1].attempts == 1
    assert refusals[0].iterations == early.sweep_after_iters
    assert refusals[1].iterations > early.sweep_after_iters  # the stall takes longer
    with pytest.raises(Exception, match="sweep_after_iters"):
        IKConfig(sweep_after_iters=0)
