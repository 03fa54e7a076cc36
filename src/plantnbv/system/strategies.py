"""Where the camera goes next: the paper's NBV, our choices, and the baselines (same scenes).

Every strategy runs the same perception — the planner's segmentation, regions and fused model —
and the same stop rule (the planner's: no candidate region left, target seen enough, budget
spent); strategies differ only in *where the camera goes* when the planner wants another view.
So a comparison measures the choice of view, nothing else.

=================  ==========================================================================
``none``           no move: the start view only.
``paper45``        the paper's NBV exactly (Sec. 2.3): rotate 45° about n × m̂ through the median
                   jump-edge point, sign as written, no reachability question, no fallbacks.
``incr10``         the same at 10° (the paper's advice: "incremental NBV is more adaptive").
``ours``           the planner's defaults: the sign that reveals the hidden side, the degenerate
                   axis fallback, working distance kept, reachability asked of the arm bridge
                   with the alternatives (other sign, smaller angle).
``random45``       45° about a random axis ⟂ the view direction, through the same pivot.
``orbit``          45° steps about the world's vertical axis through the same pivot (a fixed
                   orbit around the plant).
``best_of_n``      the best of N sampled views by ground truth (45° about N random axes ⟂ the
                   view direction through the pivot, the one that reveals most new surface of
                   the target leaves): an upper bound, not a method.
``broken``         deliberately wrong: turns the camera 70° away about its own centre. Used by a
                   test to show the metrics tell a bad strategy from a good one.
=================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.common.geometry import rotation_about_axis
from plantnbv.system.errors import LoopConfigError
from plantnbv.system.loop import _attr, import_planner


@dataclass(frozen=True, eq=False)
class Choice:
    """The next camera pose a strategy chose, and the pivot it turned about (for safety)."""

    T_world_camera: np.ndarray
    pivot_m: np.ndarray | None
    note: str = ""


def rotate_pose_about(T_world_camera: np.ndarray, axis, angle_rad: float, pivot_m) -> np.ndarray:
    """Rotate a camera pose by ``angle_rad`` about ``axis`` through ``pivot_m`` (world frame)."""
    R = rotation_about_axis(np.asarray(axis, dtype=np.float64), float(angle_rad))
    p = np.asarray(pivot_m, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = R @ T_world_camera[:3, :3]
    T[:3, 3] = R @ (T_world_camera[:3, 3] - p) + p
    return T


def random_perpendicular(direction: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random unit vector perpendicular to ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    while True:
        u = rng.normal(size=3)
        u -= (u @ d) * d
        n = np.linalg.norm(u)
        if n > 1e-6:
            return u / n


def goal_pose(goal) -> np.ndarray:
    return np.asarray(_attr(goal, "T_world_camera", "T_world_camera_goal"), dtype=np.float64)


def goal_pivot(goal) -> np.ndarray:
    return np.asarray(_attr(goal, "pivot_world_m", "pivot_m"), dtype=np.float64)


@dataclass(eq=False)
class Strategy:
    """Base: a named choice of the next view, with the planner settings it perceives with.

    Attributes:
        name: the strategy's key (tables, CLI).
        title: a short description for the report.
        nbv: overrides of the planner's ``NBVParams`` (without the ``nbv.`` prefix).
        use_reachability: give the planner the arm bridge's reachability check.
        teleport: move the camera without the arm.
    """

    name: str
    title: str
    nbv: dict[str, Any] = field(default_factory=dict)
    use_reachability: bool = False
    teleport: bool = False

    def make_planner(self, reachable=None, max_views: int = 4):
        """A fresh planner (empty fused model) for one plant."""
        Planner, PlannerParams = import_planner()
        overrides = {f"nbv.{k}": v for k, v in self.nbv.items()}
        overrides.setdefault("nbv.max_views", max(0, max_views - 1))
        params = PlannerParams().with_overrides(overrides)
        return Planner(params, reachable=reachable if self.use_reachability else None)

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        """The next pose, or None to stop. ``attempt`` > 0 after the arm refused a choice."""
        raise NotImplementedError

    def stop_reason(self, view) -> str:
        return f"planner: {view.reason}" if view.reason else "planner stopped"


@dataclass(eq=False)
class NoMove(Strategy):
    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        return None

    def stop_reason(self, view) -> str:
        return "no move (baseline)"


@dataclass(eq=False)
class PlannerGoal(Strategy):
    """Go where the planner says."""

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None or attempt > 0:
            return None
        return Choice(goal_pose(view.goal), goal_pivot(view.goal), "planner goal")


@dataclass(eq=False)
class RandomMove(Strategy):
    """A rotation by ``angle_deg`` about a random axis ⟂ the view direction through the pivot."""

    angle_deg: float = 45.0

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None:
            return None
        pivot = goal_pivot(view.goal)
        m = pivot - view.T_world_camera[:3, 3]
        axis = random_perpendicular(m, rng)
        T = rotate_pose_about(view.T_world_camera, axis, np.radians(self.angle_deg), pivot)
        return Choice(T, pivot, "random axis")


@dataclass(eq=False)
class Orbit(Strategy):
    """Fixed steps about the world's vertical axis through the pivot, always the same way."""

    angle_deg: float = 45.0

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None:
            return None
        pivot = goal_pivot(view.goal)
        sign = 1.0 if attempt == 0 else -1.0  # the other way round if the arm refuses
        T = rotate_pose_about(
            view.T_world_camera, [0.0, 0.0, 1.0], sign * np.radians(self.angle_deg), pivot
        )
        return Choice(T, pivot, "orbit step")


@dataclass(eq=False)
class BestOfN(Strategy):
    """The sampled view that reveals the most new ground-truth surface of the target leaves."""

    n_samples: int = 24
    angle_deg: float = 45.0

    def targets(self, run) -> list[int]:
        ids = list(run.merged_leaf_ids)
        if run.target_leaf_id >= 0 and run.target_leaf_id not in ids:
            ids.append(run.target_leaf_id)
        return ids or list(run.leaf_ids)

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None or attempt > 0:
            return None
        pivot = goal_pivot(view.goal)
        m = pivot - view.T_world_camera[:3, 3]
        targets = self.targets(run)
        seen = {}
        for lid in targets:
            for v in run.views:
                s = v.visible.get(lid)
                if s is not None:
                    seen[lid] = s.copy() if lid not in seen else (seen[lid] | s)
        cands = []
        for _ in range(self.n_samples):
            axis = random_perpendicular(m, rng)
            T = rotate_pose_about(view.T_world_camera, axis, np.radians(self.angle_deg), pivot)
            vis = world.visible(T)
            gain = 0.0
            for lid in targets:
                s = vis.get(lid)
                if s is None:
                    continue
                new = s & ~seen[lid] if lid in seen else s
                gain += float(new.sum()) * run.sample_area_m2.get(lid, 0.0)
            cands.append((gain, T))
        cands.sort(key=lambda c: -c[0])
        for _gain, T in cands:
            if arm.reachable(T):
                return Choice(T, pivot, "best sampled view (ground truth)")
        return None


@dataclass(eq=False)
class LookAway(Strategy):
    """Deliberately broken: turn the camera away from the plant about its own centre."""

    angle_deg: float = 70.0

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None or attempt > 1:
            return None
        T0 = view.T_world_camera
        sign = 1.0 if attempt == 0 else -1.0
        axis = T0[:3, 1]  # the camera's own y axis (image down): a pan
        T = rotate_pose_about(T0, axis, sign * np.radians(self.angle_deg), T0[:3, 3])
        return Choice(T, None, "look away (broken)")


PAPER_NBV = {
    "angle_deg": 45.0,
    "sign_rule": "paper",
    "fallback_angles_deg": (),
    "keep_working_distance": False,
}


def all_strategies(best_of_n: int = 24) -> dict[str, Strategy]:
    """Every strategy of the evaluation, by name."""
    strategies: list[Strategy] = [
        NoMove("none", "no move"),
        PlannerGoal("paper45", "paper's NBV, 45°", dict(PAPER_NBV)),
        PlannerGoal("incr10", "paper's NBV, 10° steps", {**PAPER_NBV, "angle_deg": 10.0}),
        PlannerGoal("ours", "ours: sign, degenerate axis, distance, reachability", {}, True),
        RandomMove("random45", "random 45° move", dict(PAPER_NBV)),
        Orbit("orbit", "fixed orbit, 45° steps", dict(PAPER_NBV)),
        BestOfN(
            "best_of_n",
            f"best of {best_of_n} sampled views by ground truth (upper bound)",
            dict(PAPER_NBV),
            n_samples=best_of_n,
        ),
        LookAway("broken", "broken: looks away (sanity check)", dict(PAPER_NBV)),
    ]
    return {s.name: s for s in strategies}


def get_strategies(names, best_of_n: int = 24) -> list[Strategy]:
    """Strategies by name, in the order given."""
    table = all_strategies(best_of_n)
    out = []
    for n in names:
        if n not in table:
            raise LoopConfigError(f"unknown strategy {n!r}: expected one of {sorted(table)}")
        out.append(table[n])
    return out
