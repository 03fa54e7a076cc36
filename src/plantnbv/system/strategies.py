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
``ours``           the planner's default NBV (its scored candidates), reachability asked of the
                   arm bridge.
``random45``       45° about a random axis ⟂ the view direction, through the same pivot as
                   ``ours`` (the planner's goal pivot).
``orbit``          45° steps about the world's vertical axis through the same pivot (a fixed
                   orbit around the plant).
``best_of_n``      the best of N rotations by ground truth (45° about N axes ⟂ the view
                   direction, evenly spaced, through the same pivot): on ``plant`` scenes the
                   one that adds most plant surface, elsewhere most new surface of the target
                   leaves. An upper bound of the random move, not a method.
``broken``         deliberately wrong: turns the camera 70° away about its own centre. Used by a
                   test to show the metrics tell a bad strategy from a good one.
=================  ==========================================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from plantnbv.common.geometry import rotate_pose_about
from plantnbv.planner.config import NBVParams, PlannerParams
from plantnbv.planner.core import Planner
from plantnbv.system.errors import LoopConfigError


@dataclass(frozen=True, eq=False)
class Choice:
    """The next camera pose a strategy chose, and the pivot it turned about (for safety)."""

    T_world_camera: np.ndarray
    pivot_m: np.ndarray | None
    note: str = ""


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


def perpendicular_fan(direction: np.ndarray, n: int, phase_rad: float) -> np.ndarray:
    """(n, 3) unit axes ⟂ ``direction``, evenly spaced by 2π/n, starting at ``phase_rad``."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    t = phase_rad + 2.0 * np.pi * np.arange(n) / n
    return np.cos(t)[:, None] * u + np.sin(t)[:, None] * v


# The planner's NBV settings behind each planner-driven strategy: the one place that maps a
# strategy name to the planner. Once the planner's NBVParams has a ``strategy`` field, the name
# is passed through; until then the paper's rules are spelled out with the older fields.
_PLANNER_HAS_STRATEGY = "strategy" in {f.name for f in dataclasses.fields(NBVParams)}
PAPER_NBV = {
    "angle_deg": 45.0,
    "sign_rule": "paper",
    "fallback_angles_deg": (),
    "keep_working_distance": False,
}
PLANNER_RULES: dict[str, dict[str, Any]] = (
    {
        "ours": {"strategy": "ours"},
        "paper45": {"strategy": "paper45"},
        "incr10": {"strategy": "incr10"},
    }
    if _PLANNER_HAS_STRATEGY
    else {"ours": {}, "paper45": dict(PAPER_NBV), "incr10": {**PAPER_NBV, "angle_deg": 10.0}}
)


@dataclass(eq=False)
class Strategy:
    """Base: a named choice of the next view, with the planner settings it perceives with.

    Attributes:
        name: the strategy's key (tables, CLI).
        title: a short description for the report.
        nbv: overrides of the planner's ``NBVParams`` (without the ``nbv.`` prefix).
        use_reachability: give the planner the arm bridge's reachability check.
        teleport: move the camera without the arm.
        perception: overrides of the other planner parameters, dotted keys
            (``segmentation.split_on_evidence``), for the ablations of perception.
    """

    name: str
    title: str
    nbv: dict[str, Any] = field(default_factory=dict)
    use_reachability: bool = False
    teleport: bool = False
    perception: dict[str, Any] = field(default_factory=dict)

    def make_planner(self, reachable=None, max_views: int = 4) -> Planner:
        """A fresh planner (empty fused model) for one plant."""
        overrides = {**self.perception, **{f"nbv.{k}": v for k, v in self.nbv.items()}}
        overrides.setdefault("nbv.max_views", max(0, max_views - 1))
        params = PlannerParams().with_overrides(overrides)
        return Planner(params, reachable=reachable if self.use_reachability else None)

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        """The next pose, or None to stop. ``attempt`` > 0 after the arm refused a choice."""
        raise NotImplementedError

    def stop_reason(self, view) -> str:
        return f"planner: {view.reason}" if view.reason else "planner stopped"

    def stop_cause(self, view) -> str:
        """The typed form of :meth:`stop_reason`, for grouping runs (no text parsing)."""
        return f"planner: {view.stop_code}" if view.stop_code else "planner stopped"


@dataclass(eq=False)
class NoMove(Strategy):
    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        return None

    def stop_reason(self, view) -> str:
        return "no move (baseline)"

    def stop_cause(self, view) -> str:
        return "no move (baseline)"


@dataclass(eq=False)
class PlannerGoal(Strategy):
    """Go where the planner says."""

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None or attempt > 0:
            return None
        return Choice(view.goal.T_world_camera, view.goal.pivot_world_m, "planner goal")


@dataclass(eq=False)
class PivotRotation(Strategy):
    """Base: a rotation by ``angle_deg`` through the planner's goal pivot about ``axis()``."""

    angle_deg: float = 45.0
    note = ""

    def axis(self, view, rng, attempt: int) -> tuple[np.ndarray, float]:
        """(rotation axis, sign ±1) of this attempt."""
        raise NotImplementedError

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None:
            return None
        pivot = view.goal.pivot_world_m
        axis, sign = self.axis(view, rng, attempt)
        T = rotate_pose_about(view.T_world_camera, axis, sign * np.radians(self.angle_deg), pivot)
        return Choice(T, pivot, self.note)


@dataclass(eq=False)
class RandomMove(PivotRotation):
    """A rotation by ``angle_deg`` about a random axis ⟂ the view direction through the pivot."""

    note = "random axis"

    def axis(self, view, rng, attempt: int) -> tuple[np.ndarray, float]:
        return random_perpendicular(view.goal.pivot_world_m - view.T_world_camera[:3, 3], rng), 1.0


@dataclass(eq=False)
class Orbit(PivotRotation):
    """Fixed steps about the world's vertical axis through the pivot, always the same way."""

    note = "orbit step"

    def axis(self, view, rng, attempt: int) -> tuple[np.ndarray, float]:
        # The other way round if the arm refuses.
        return np.array([0.0, 0.0, 1.0]), 1.0 if attempt == 0 else -1.0


@dataclass(eq=False)
class BestOfN(Strategy):
    """The rotation through the pivot that reveals the most new ground-truth surface.

    ``by_coverage`` kinds rank by the plant's new surface; the others by the target leaves'
    (the merged pair and the hidden leaf), ties broken by the plant's.
    """

    n_samples: int = 24
    angle_deg: float = 45.0
    by_coverage: tuple[str, ...] = ("plant",)
    rank_stride: int = 4  # candidates are ranked on every 4th surface sample (cheap casts)

    def targets(self, run) -> list[int]:
        ids = list(run.merged_leaf_ids)
        if run.target_leaf_id >= 0 and run.target_leaf_id not in ids:
            ids.append(run.target_leaf_id)
        return ids

    def choose(self, *, view, run, world, arm, rng, attempt: int) -> Choice | None:
        if view.goal is None or attempt > 0:
            return None
        pivot = view.goal.pivot_world_m
        axes = perpendicular_fan(
            pivot - view.T_world_camera[:3, 3], self.n_samples, rng.uniform(0, 2 * np.pi)
        )
        targets = [] if run.scene_kind in self.by_coverage else self.targets(run)
        seen = {lid: run.seen_mask(lid) for lid in run.leaf_ids}
        cands = []
        for axis in axes:
            T = rotate_pose_about(view.T_world_camera, axis, np.radians(self.angle_deg), pivot)
            new = {
                lid: float((s & ~seen[lid]).sum() if seen[lid] is not None else s.sum())
                * run.sample_area_m2.get(lid, 0.0)
                for lid, s in world.visible(T, stride=self.rank_stride).items()
            }
            cands.append((sum(new.get(i, 0.0) for i in targets), sum(new.values()), T))
        cands.sort(key=lambda c: (-c[0], -c[1]))
        for _gain, _cov, T in cands:
            if arm.reachable(T, pivot):
                return Choice(T, pivot, "best rotation (ground truth)")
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


STRATEGY_NAMES = ("none", "paper45", "incr10", "ours", "random45", "orbit", "best_of_n", "broken")


def all_strategies(best_of_n: int = 24, ablations: bool = False) -> dict[str, Strategy]:
    """Every strategy of the evaluation, by name (``STRATEGY_NAMES``, in that order).

    With ``ablations``, also the ablations of ``ours`` (``ABLATIONS``: each term of its score
    off) and, for every strategy but ``broken``, its ``<name>_no_split`` twin that perceives
    without the split on evidence (``NO_SPLIT``: merged leaves are told apart only by moving,
    the paper's setting of Fig. 7); they run only when asked by name.

    The baselines perceive with the planner's defaults, as ``ours`` does, so that they turn
    about the same pivot; they ignore its goal pose.
    """
    ours = PLANNER_RULES["ours"]
    strategies: list[Strategy] = [
        NoMove("none", "no move", dict(ours)),
        PlannerGoal("paper45", "paper's NBV, 45°", dict(PLANNER_RULES["paper45"])),
        PlannerGoal("incr10", "paper's NBV, 10° steps", dict(PLANNER_RULES["incr10"])),
        PlannerGoal("ours", "ours: the planner's scored NBV, reachability asked", dict(ours), True),
        RandomMove("random45", "random 45° rotation through the same pivot", dict(ours)),
        Orbit("orbit", "fixed orbit, 45° steps about the vertical", dict(ours)),
        BestOfN(
            "best_of_n",
            f"best of {best_of_n} 45° rotations through the pivot by ground truth (upper bound)",
            dict(ours),
            n_samples=best_of_n,
        ),
        LookAway("broken", "broken: looks away (sanity check)", dict(ours)),
    ]
    # Ablations of ``ours`` (docs/planner.md, "Ablation"): each term of the score off.
    strategies += (
        []
        if not ablations
        else [
            PlannerGoal(name, f"ours, {what}", {**ours, **nbv}, True)
            for name, what, nbv in ABLATIONS
        ]
    )
    if ablations:
        strategies += [
            replace(
                s,
                name=f"{s.name}_no_split",
                title=f"{s.title}; no split on evidence",
                perception={**s.perception, **NO_SPLIT},
            )
            for s in strategies[: len(STRATEGY_NAMES) - 1]
        ]
    return {s.name: s for s in strategies}


NO_SPLIT: dict[str, Any] = {"segmentation.split_on_evidence": False}


ABLATIONS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ours_no_target", "target term off", {"weight_target": 0.0}),
    ("ours_no_frontier", "frontier term off", {"weight_frontier": 0.0}),
    ("ours_prior", "frontier weighted by the volume's surface prior", {"frontier_prior": True}),
    ("ours_scored_ambiguity", "ambiguity regions scored too", {"ambiguity_move": "scored"}),
)


def get_strategies(names, best_of_n: int = 24) -> list[Strategy]:
    """Strategies by name, in the order given."""
    table = all_strategies(best_of_n, ablations=True)
    out = []
    for n in names:
        if n not in table:
            raise LoopConfigError(f"unknown strategy {n!r}: expected one of {sorted(table)}")
        out.append(table[n])
    return out
