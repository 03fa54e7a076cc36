"""The closed monitoring loop, in process: render → flags → plan → move → render … (pure core).

This is the loop the nodes run over Zenoh (edge → planner → arm bridge → simulated WAM → edge),
without the transport, so that hundreds of scenes can be evaluated in minutes and every view can
be scored against the simulator's ground truth:

1. the simulator renders a ToF frame from the camera pose (:class:`plantnbv.edge.sim.Renderer`);
2. the edge's pure core flags it (:func:`plantnbv.edge.filters.compute_flags`, with the plant's
   bounding box);
3. the planner's core segments it, updates its fused model of the plant and proposes a goal or
   stops (:class:`plantnbv.planner.core.Planner`), asking the arm bridge's IK whether candidate
   poses are reachable when the strategy allows it;
4. a *strategy* (:mod:`plantnbv.system.strategies`) decides where the camera goes next — the
   planner's goal, or a baseline's choice — and the arm bridge's pure planning core
   (:func:`plantnbv.arm_bridge.planning.plan_goal`: IK, joint trajectory, safety) moves the
   simulated arm there; the new camera pose is the forward kinematics of the reached
   configuration, so the arm's residuals are part of the loop.

Every view records what the metrics need: the pose, the ground-truth visible surface samples of
each leaf (for the union of observed area), the planner's labels, leaves, regions, its fused leaf
count and the time each stage took.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.arm_bridge.errors import ArmBridgeError, IKError, SafetyError
from plantnbv.arm_bridge.ik import IKConfig, solve_ik_world
from plantnbv.arm_bridge.kinematics import camera_pose_world
from plantnbv.arm_bridge.model import WamModel
from plantnbv.arm_bridge.planning import (
    ARC_STEP_RAD,
    PlanCache,
    camera_positions_world,
    check_reachability,
    plan_goal,
    warm_kernels,
)
from plantnbv.arm_bridge.safety import SafetyConfig
from plantnbv.arm_bridge.trajectory import TrajectoryLimits
from plantnbv.edge.filters import FilterParams, compute_flags
from plantnbv.edge.sim import CameraModel, LeafTruth, Renderer, make_scene
from plantnbv.edge.sim.plant import leaf_type_of
from plantnbv.edge.sim.scenes import ambiguity_family
from plantnbv.planner.core import Planner, WorldLeaf, WorldRegion
from plantnbv.planner.nbv import NBVGoalPose
from plantnbv.system.errors import LoopConfigError, LoopError


@dataclass
class PlantWorld:
    """One plant of a simulated scene, with the renderer that sees it.

    Attributes:
        scene_kind: the scene's name (``plant``, ``occlusion``, ``ambiguity``, ``random``,
            ``tray``, ...).
        seed: the scene seed.
        scene: the simulator scene.
        renderer: its renderer.
        plant_index: which plant of the scene.
        family: the scene's sub-family (``ambiguity``: ``offset`` or ``stacked`` pairs;
            ``plant``: the plant's leaf type, :func:`plantnbv.edge.sim.plant.leaf_type_of`;
            otherwise "").
    """

    scene_kind: str
    seed: int
    scene: Any
    renderer: Renderer
    plant_index: int = 0
    family: str = ""
    _foliage_m: np.ndarray | None = field(default=None, repr=False, compare=False)
    _frames: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def make(
        cls, kind: str, seed: int, plant_index: int = 0, camera: CameraModel | None = None, **params
    ) -> PlantWorld:
        """Build the scene ``kind`` with ``seed`` (and generator ``params``) and its renderer.

        The camera is the CamCube 3.0 model unless ``camera`` is given.
        """
        scene = make_scene(kind, seed, **params)
        cam = camera if camera is not None else CameraModel.camcube3()
        world = cls(kind, int(seed), scene, Renderer(scene, cam), 0)
        world = world.with_plant(plant_index)
        if kind == "ambiguity":
            world = dataclasses.replace(
                world, family=ambiguity_family(int(seed), params.get("family"))
            )
        return world

    def with_plant(self, plant_index: int) -> PlantWorld:
        """The same scene and renderer, another plant."""
        n = len(self.scene.plants)
        if not 0 <= plant_index < n:
            raise LoopConfigError(f"plant_index {plant_index} out of range: the scene has {n}")
        family = self.family
        if self.scene_kind == "plant":
            ids = set(self.scene.plants[plant_index].leaf_ids)
            family = leaf_type_of(leaf for leaf in self.scene.leaves if leaf.id in ids)
        return dataclasses.replace(self, plant_index=int(plant_index), family=family)

    @property
    def plant(self):
        return self.scene.plants[self.plant_index]

    @property
    def start_pose(self) -> np.ndarray:
        return np.asarray(self.plant.start_pose_world_camera, dtype=np.float64)

    @property
    def box_world(self) -> np.ndarray:
        """(2, 3) min and max corners of the plant's box in the world [m]."""
        return np.asarray(self.plant.box_world, dtype=np.float64).reshape(2, 3)

    @property
    def leaf_ids(self) -> list[int]:
        return [int(i) for i in self.plant.leaf_ids]

    @property
    def target_leaf_id(self) -> int:
        t = self.plant.target_leaf_id
        return -1 if t is None else int(t)

    @property
    def merged_leaf_ids(self) -> tuple[int, ...]:
        return tuple(int(i) for i in (self.plant.merged_leaf_ids or ()))

    def visible(self, T_world_camera: np.ndarray, stride: int = 1) -> dict[int, np.ndarray]:
        """Ground truth: per leaf of this plant, which of its fixed surface samples are visible.

        ``stride`` > 1 tests every stride-th sample only (the others read not visible): a cheap
        estimate for ranking candidate poses, not a metric.
        """
        T = np.asarray(T_world_camera, dtype=np.float64)
        vis = self.renderer.visible_samples(T, stride=stride)
        ids = set(self.leaf_ids)
        return {int(k): np.asarray(v, dtype=bool) for k, v in vis.items() if int(k) in ids}

    def sample_area_m2(self, leaf_id: int) -> float:
        return float(self.renderer.sample_area_m2(int(leaf_id)))

    def leaf_samples_m(self, leaf_id: int) -> np.ndarray:
        """(N, 3) the fixed surface samples of a leaf, world frame [m] (the ``visible`` order)."""
        return np.asarray(self.renderer.leaf_samples(int(leaf_id)), dtype=np.float64)

    def foliage_points_m(self) -> np.ndarray:
        """(N, 3) surface samples of every leaf of the scene (every plant), world frame [m]."""
        if self._foliage_m is None:
            ids = [int(leaf.id) for leaf in self.scene.leaves]
            pts = [self.leaf_samples_m(i) for i in ids]
            self._foliage_m = np.concatenate(pts) if pts else np.zeros((0, 3))
        return self._foliage_m

    def observe(
        self, T_world_camera: np.ndarray, seed: int, noise: bool, fparams: FilterParams
    ) -> tuple[Any, np.ndarray, dict[int, np.ndarray], float, float]:
        """Render a frame, flag it with the edge's filters and cast the ground-truth visibility.

        Every strategy starts from the same view with the same noise seed, so the last few
        observations are kept and served again (the frame, flags and masks are not modified
        by the loop).

        Returns:
            ``(render result, flags, visible, render time [s], filter time [s])``; the times are
            those measured when the frame was first made.
        """
        T = np.asarray(T_world_camera, dtype=np.float64)
        key = (T.tobytes(), int(seed), bool(noise), fparams)
        hit = self._frames.get(key)
        if hit is not None:
            return hit
        t0 = time.perf_counter()
        rr = self.renderer.render(T, seed=seed, noise=noise)
        t1 = time.perf_counter()
        flags = compute_flags(
            rr.depth_m, rr.amplitude, rr.K, rr.distortion, T, fparams, rr.saturated
        )
        t2 = time.perf_counter()
        visible = self.visible(T)
        for a in (rr.depth_m, rr.amplitude, flags, *visible.values()):
            a.setflags(write=False)  # shared between runs: an in-place change must fail loudly
        out = (rr, flags, visible, t1 - t0, t2 - t1)
        if len(self._frames) >= 4:
            self._frames.pop(next(iter(self._frames)))
        self._frames[key] = out
        return out

    def truth(self) -> dict[int, LeafTruth]:
        """Per-leaf ground truth of the plant (``renderer.leaf_truth()``), keyed by leaf id."""
        ids = set(self.leaf_ids)
        return {int(k): v for k, v in self.renderer.leaf_truth().items() if int(k) in ids}


# --- the arm ---------------------------------------------------------------------------------


class MoveRefusedError(LoopError):
    """The arm bridge refused or could not plan a move (unreachable, unsafe)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = str(reason)


@dataclass(frozen=True, eq=False)
class Move:
    """A move the arm executed.

    Attributes:
        q_start_rad, q_goal_rad: configurations before and after [rad].
        T_world_camera: FK of the reached configuration.
        joint_travel_rad: Σ_j |Δq_j| along the trajectory.
        duration_s: trajectory duration (0 when teleported).
        plan_time_s: IK + trajectory + checks.
        path_camera_m: (N, 3) camera centre along the executed trajectory, world [m] (the goal
            included; start and goal only when teleported).
        T_world_camera_goal: the pose that was asked for.
    """

    q_start_rad: np.ndarray
    q_goal_rad: np.ndarray
    T_world_camera: np.ndarray
    joint_travel_rad: float
    duration_s: float
    plan_time_s: float
    path_camera_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    T_world_camera_goal: np.ndarray | None = None


PATH_SAMPLES = 40  # camera positions kept along an executed trajectory (clearance metric)
# IK iterations the loop allows per second of its IK budget: about the rate of this project's
# reference machine (2 cores, ~75 µs per damped least-squares iteration). The loop bounds IK by
# iterations, not by the wall clock, so that a seeded run gives the same moves on any machine
# and under any load; the wall clock only caps a pathological case (10× the budget).
IK_ITERATIONS_PER_S = 13_000


def loop_ik_config(budget_s: float) -> IKConfig:
    """The loop's IK settings for a budget of ``budget_s`` (see ``IK_ITERATIONS_PER_S``)."""
    return IKConfig(
        time_budget_s=max(1.0, 10.0 * budget_s),
        max_total_iters=max(1, round(budget_s * IK_ITERATIONS_PER_S)),
    )


class InProcessArm:
    """The arm bridge's pure cores (IK, trajectories, safety) driving a simulated WAM in process.

    ``teleport=True`` skips the arm altogether: the camera jumps to the goal (for strategies
    that must not be limited by the arm).
    """

    def __init__(
        self,
        teleport: bool = False,
        seed: int = 0,
        ik_budget_s: float = 0.03,
        arc_step_rad: float = ARC_STEP_RAD,
    ) -> None:
        self.teleport = teleport
        self.arc_step_rad = arc_step_rad
        self.rng = np.random.default_rng(seed)
        self.q: np.ndarray | None = None
        self.T_world_camera: np.ndarray | None = None
        if teleport:
            return
        self.wam = WamModel()
        self.ik_config = loop_ik_config(ik_budget_s)
        self.start_ik_config = loop_ik_config(max(0.2, ik_budget_s))
        self.limits = TrajectoryLimits()
        self.safety = SafetyConfig()
        self.plan_cache = PlanCache(max_age_s=float("inf"))  # the loop has no wall-clock goals
        warm_kernels(self.wam)

    def start_at(self, T_world_camera: np.ndarray) -> np.ndarray:
        """Put the arm at a configuration that holds the camera at ``T_world_camera``.

        Returns:
            The camera pose actually held (FK of the solution).

        Raises:
            MoveRefusedError: no IK solution for the start view.
        """
        T = np.asarray(T_world_camera, dtype=np.float64)
        if self.teleport:
            self.T_world_camera = T.copy()
            return self.T_world_camera
        seed = 0.5 * (self.wam.lower_rad + self.wam.upper_rad)
        try:
            res = solve_ik_world(self.wam, T, seed, self.start_ik_config, "camera", self.rng)
        except IKError as exc:
            raise MoveRefusedError("start_unreachable", str(exc)) from None
        self.q = res.q
        self.T_world_camera = camera_pose_world(self.wam, res.q)
        return self.T_world_camera

    def reachable(self, T_world_camera: np.ndarray, pivot_m: np.ndarray | None = None) -> bool:
        """Whether the camera can be brought to ``T_world_camera`` (the arm bridge's check; with
        the goal's pivot, the whole move is planned and its path checked, as the bridge does)."""
        if self.teleport:
            return True
        r = check_reachability(
            self.wam, self.q, T_world_camera, self.ik_config, self.safety, self.rng,
            pivot_m=pivot_m, limits=self.limits, cache=self.plan_cache,
            arc_step_rad=self.arc_step_rad,
        )  # fmt: skip
        return bool(r.reachable)

    def move_to(self, T_world_camera_goal: np.ndarray, pivot_m=None) -> Move:
        """Plan and execute a checked trajectory to the goal; the arm ends at its last sample."""
        T_goal = np.asarray(T_world_camera_goal, dtype=np.float64)
        t0 = time.perf_counter()
        if self.teleport:
            q0 = np.zeros(7)
            path = np.vstack([self.T_world_camera[:3, 3], T_goal[:3, 3]])
            self.T_world_camera = T_goal.copy()
            dt = time.perf_counter() - t0
            return Move(q0, q0, T_goal.copy(), 0.0, 0.0, dt, path, T_goal.copy())
        pivot = None if pivot_m is None else np.asarray(pivot_m, dtype=np.float64)
        try:
            plan = plan_goal(
                self.wam, self.q, np.zeros(7), T_goal, pivot, self.ik_config, self.limits,
                self.safety, self.rng,
                reuse=self.plan_cache,  # the reachability check of this goal planned it already
                arc_step_rad=self.arc_step_rad,
            )  # fmt: skip
        except SafetyError as exc:
            raise MoveRefusedError(exc.reason, str(exc)) from None
        except ArmBridgeError as exc:
            raise MoveRefusedError("arm_error", str(exc)) from None
        dt = time.perf_counter() - t0
        traj = plan.trajectory
        q_path = np.asarray(traj.q_rad, dtype=np.float64)
        travel = float(np.abs(np.diff(q_path, axis=0)).sum())
        pick = np.unique(np.linspace(0, len(q_path) - 1, PATH_SAMPLES).round().astype(int))
        path = camera_positions_world(self.wam, q_path[pick])
        q0 = self.q
        self.q = np.asarray(traj.q_end, dtype=np.float64)
        self.T_world_camera = camera_pose_world(self.wam, self.q)
        return Move(
            q0, self.q.copy(), self.T_world_camera.copy(), travel, traj.duration_s, dt,
            path, T_goal.copy(),
        )  # fmt: skip


# --- records ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Attempt:
    """One pose a strategy asked for, and what the arm made of it.

    Attributes:
        T_world_camera_goal: the asked-for camera pose.
        pivot_m: the pivot it turns about (None: none).
        reachable: the arm bridge's reachability answer before the move.
        executed: the move was planned and executed.
        reason: the refusal's reason ("" when executed).
    """

    T_world_camera_goal: np.ndarray
    pivot_m: np.ndarray | None
    reachable: bool
    executed: bool
    reason: str = ""


@dataclass(eq=False)
class ViewRecord:
    """Everything the metrics need about one view of the loop.

    Attributes:
        index: 0 for the start view.
        T_world_camera: pose the frame was rendered from.
        visible: ground truth, per leaf of the plant, the visible surface samples (bool arrays).
        gt_leaf_id: (H, W) ground-truth leaf id per pixel.
        gt_mixed: (H, W) ground-truth mixed-pixel mask.
        labels: (H, W) planner labels.
        leaves: the planner's leaves of this view, world frame.
        regions: the planner's jump-edge regions, world frame.
        fused: the planner's fused leaves after this view (``FusedModel.summary()`` dicts).
        n_fused: the fused model's leaf count after this view.
        label_to_track: this view's label → fused leaf id.
        goal: the planner's goal (or None).
        reason: the planner's reason for its goal / stop.
        stop_code: the planner's typed stop cause (``StopCode``; empty with a goal).
        render_time_s, filter_time_s, plan_time_s: stage times [s].
        planner_timings_s: the planner's own stage times [s].
        move: the move that led from this view to the next (None for the last view).
        move_time_s: strategy choice + arm planning of that move [s].
        attempts: the poses asked for after this view, in order, with the arm's answers.
        images: depth, amplitude and flags when the loop keeps images (figures).
    """

    index: int
    T_world_camera: np.ndarray
    visible: dict[int, np.ndarray]
    gt_leaf_id: np.ndarray
    gt_mixed: np.ndarray
    labels: np.ndarray
    leaves: list[WorldLeaf]
    regions: list[WorldRegion]
    fused: list[dict]
    n_fused: int
    label_to_track: dict[int, int]
    goal: NBVGoalPose | None
    reason: str
    render_time_s: float
    filter_time_s: float
    plan_time_s: float
    planner_timings_s: dict[str, float] = field(default_factory=dict)
    stop_code: str = ""
    move: Move | None = None
    move_time_s: float = 0.0
    attempts: list[Attempt] = field(default_factory=list)
    images: dict[str, np.ndarray] | None = None


@dataclass(eq=False)
class LoopRun:
    """One plant through the loop with one strategy.

    ``foliage_m`` holds the surface samples of every leaf of the scene (for goal clearance) and
    ``leaf_samples_m`` those of the plant's leaves, in the order of ``ViewRecord.visible``.
    """

    scene_kind: str
    seed: int
    plant_index: int
    strategy: str
    views: list[ViewRecord] = field(default_factory=list)
    stop_reason: str = ""
    stop_cause: str = ""
    truth: dict[int, LeafTruth] = field(default_factory=dict)
    leaf_ids: list[int] = field(default_factory=list)
    target_leaf_id: int = -1
    merged_leaf_ids: tuple[int, ...] = ()
    sample_area_m2: dict[int, float] = field(default_factory=dict)
    refused_moves: int = 0
    family: str = ""
    foliage_m: np.ndarray | None = field(default=None, repr=False)
    leaf_samples_m: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def n_views(self) -> int:
        return len(self.views)

    def seen_mask(self, leaf_id: int, upto_view: int | None = None) -> np.ndarray | None:
        """Union of ``leaf_id``'s visible samples over views 0..upto_view (None: never cast)."""
        views = self.views if upto_view is None else self.views[: upto_view + 1]
        union = None
        for v in views:
            s = v.visible.get(int(leaf_id))
            if s is None:
                continue
            union = s.copy() if union is None else (union | s)
        return union

    def observed_area_m2(self, leaf_id: int, upto_view: int | None = None) -> float:
        """Ground truth: area of the union of ``leaf_id``'s surface seen in views 0..upto_view."""
        union = self.seen_mask(leaf_id, upto_view)
        if union is None:
            return 0.0
        return float(union.sum()) * self.sample_area_m2.get(int(leaf_id), 0.0)

    def observed_points_m(self, upto_view: int | None = None) -> np.ndarray:
        """(N, 3) the plant's surface samples seen in views 0..upto_view, world frame [m]."""
        pts = []
        for lid, samples in self.leaf_samples_m.items():
            m = self.seen_mask(lid, upto_view)
            if m is not None and m.any():
                pts.append(samples[m])
        return np.concatenate(pts) if pts else np.zeros((0, 3))


# --- the loop --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopConfig:
    """Settings of one loop run.

    Attributes:
        max_views: frames per plant including the start view (the view budget).
        noise: render with the simulator's phase noise.
        teleport: move the camera without the arm (no IK, no joint travel).
        keep_images: keep depth, amplitude and flags of every view (for figures).
        box_margin_m: margin added around the plant's box for the edge's box filter [m].
        ik_budget_s: IK budget per query [s], as iterations (``loop_ik_config``), so that a
            seeded loop is deterministic.
        max_attempts: poses a strategy may ask for after one view when the arm refuses.
        arc_step_rad: the arm bridge's arc path about a goal's pivot, its waypoint spacing
            [rad] (0: no arc path, only the direct and back-off joint paths, as before stop 27).
    """

    max_views: int = 4
    noise: bool = True
    teleport: bool = False
    keep_images: bool = False
    box_margin_m: float = 0.01
    ik_budget_s: float = 0.03
    max_attempts: int = 3
    arc_step_rad: float = ARC_STEP_RAD

    def __post_init__(self) -> None:
        if not (isinstance(self.max_views, int) and 1 <= self.max_views <= 50):
            raise LoopConfigError(f"max_views={self.max_views!r}: expected an int in 1..50")
        if not (0.0 <= self.box_margin_m <= 0.5):
            raise LoopConfigError(f"box_margin_m={self.box_margin_m!r}: expected 0..0.5 m")
        if not (0.0 < self.ik_budget_s <= 1.0):
            raise LoopConfigError(f"ik_budget_s={self.ik_budget_s!r}: expected 0..1 s")
        if not (isinstance(self.max_attempts, int) and 1 <= self.max_attempts <= 10):
            raise LoopConfigError(f"max_attempts={self.max_attempts!r}: expected an int in 1..10")
        if not (0.0 <= self.arc_step_rad <= np.pi / 2):
            raise LoopConfigError(f"arc_step_rad={self.arc_step_rad!r}: expected 0..pi/2 rad")


def filter_params_for(world: PlantWorld, margin_m: float) -> FilterParams:
    """The edge filter parameters with the plant's box (world frame) and the camera's limits."""
    box = world.box_world
    return FilterParams(
        box_min_m=tuple((box[0] - margin_m).tolist()),
        box_max_m=tuple((box[1] + margin_m).tolist()),
        box_frame="world",
        min_amplitude=float(world.renderer.camera.low_amplitude_threshold),
    )


def run_loop(
    world: PlantWorld, strategy, config: LoopConfig | None = None, seed: int = 0
) -> LoopRun:
    """Run one plant through the closed loop with one strategy.

    Args:
        world: the plant and its renderer.
        strategy: a :class:`plantnbv.system.strategies.Strategy`.
        config: loop settings.
        seed: base of the render-noise seeds, the arm's IK restarts and the strategy's draws.

    Returns:
        :class:`LoopRun` with one :class:`ViewRecord` per view.
    """
    cfg = config or LoopConfig()
    fparams = filter_params_for(world, cfg.box_margin_m)
    arm = InProcessArm(
        teleport=cfg.teleport or strategy.teleport,
        seed=seed,
        ik_budget_s=cfg.ik_budget_s,
        arc_step_rad=cfg.arc_step_rad,
    )
    run = LoopRun(
        world.scene_kind,
        world.seed,
        world.plant_index,
        strategy.name,
        truth=world.truth(),
        leaf_ids=world.leaf_ids,
        target_leaf_id=world.target_leaf_id,
        merged_leaf_ids=world.merged_leaf_ids,
        family=world.family,
        foliage_m=world.foliage_points_m(),
    )
    run.sample_area_m2 = {lid: world.sample_area_m2(lid) for lid in run.leaf_ids}
    run.leaf_samples_m = {lid: world.leaf_samples_m(lid) for lid in run.leaf_ids}
    try:
        T = arm.start_at(world.start_pose)
    except MoveRefusedError as exc:
        run.stop_reason = f"start view unreachable: {exc}"
        run.stop_cause = f"start view unreachable: {exc.reason}"
        return run
    planner: Planner = strategy.make_planner(reachable=arm.reachable, max_views=cfg.max_views)
    rng = np.random.default_rng(seed + 7919)
    for k in range(cfg.max_views):
        noise_seed = (world.seed * 1_000_003 + seed * 101 + k) % (2**31)
        rr, flags, visible, render_s, filter_s = world.observe(T, noise_seed, cfg.noise, fparams)
        t2 = time.perf_counter()
        res = planner.plan(
            rr.depth_m, flags, rr.K, T, distortion=rr.distortion, box_world_m=world.box_world
        )
        t3 = time.perf_counter()
        view = ViewRecord(
            index=k,
            T_world_camera=T.copy(),
            visible=visible,
            gt_leaf_id=np.asarray(rr.gt_leaf_id),
            gt_mixed=np.asarray(rr.gt_mixed, dtype=bool),
            labels=np.asarray(res.labels),
            leaves=list(res.leaves_world),
            regions=list(res.regions_world),
            fused=planner.fused.summary(),
            n_fused=int(planner.fused.leaf_count),
            label_to_track={int(a): int(b) for a, b in res.track_ids.items()},
            goal=res.goal,
            reason=str(res.reason),
            render_time_s=render_s,
            filter_time_s=filter_s,
            plan_time_s=t3 - t2,
            planner_timings_s=dict(res.timings_s),
            stop_code=str(res.stop_code),
        )
        if cfg.keep_images:
            view.images = {
                "depth_m": np.asarray(rr.depth_m),
                "amplitude": np.asarray(rr.amplitude),
                "flags": flags,
                "K": np.asarray(rr.K),
                "distortion": np.asarray(rr.distortion),
            }
        run.views.append(view)
        if k == cfg.max_views - 1:
            run.stop_reason = run.stop_cause = "view budget spent"
            break
        moved = False
        for attempt in range(cfg.max_attempts):
            t4 = time.perf_counter()
            choice = strategy.choose(
                view=view, run=run, world=world, arm=arm, rng=rng, attempt=attempt
            )
            if choice is None:
                run.stop_reason = strategy.stop_reason(view)
                run.stop_cause = strategy.stop_cause(view)
                break
            reachable = arm.reachable(choice.T_world_camera, choice.pivot_m)
            try:
                move = arm.move_to(choice.T_world_camera, choice.pivot_m)
            except MoveRefusedError as exc:
                view.attempts.append(
                    Attempt(choice.T_world_camera, choice.pivot_m, reachable, False, exc.reason)
                )
                run.refused_moves += 1
                run.stop_reason = run.stop_cause = f"move refused: {exc.reason}"
                continue
            view.attempts.append(Attempt(choice.T_world_camera, choice.pivot_m, reachable, True))
            view.move = move
            view.move_time_s = time.perf_counter() - t4
            T = move.T_world_camera
            moved = True
            break
        if not moved:
            break
    return run
