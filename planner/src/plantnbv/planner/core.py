"""The planner's pure core: one frame in, leaves, regions and the next best view out.

:class:`Planner` chains :func:`~plantnbv.planner.segmentation.segment_leaves`,
:func:`~plantnbv.planner.regions.find_regions`, the occupancy volume
(:class:`~plantnbv.planner.volume.OccupancyVolume`, every frame integrated with its pose) and the
next best view of ``nbv.strategy``: ``ours`` (:func:`~plantnbv.planner.scoring.choose_scored`,
candidates scored by prediction through the volume) or the unscored rules ``paper45``,
``incr10`` and ``rule`` (:func:`~plantnbv.planner.nbv.plan_region`). It keeps the fused model of
the plant across views (:class:`~plantnbv.planner.fusion.FusedModel`) and applies the stop rule
on it. No Zenoh here: the node wraps it.

Stop rule, in order (the first that holds gives ``goal=None`` and its reason):

1. bad input: "no valid pixels", "every pixel a jump edge", "no planes";
2. "view budget spent": ``nbv.max_views`` goals already sent for this plant;
3. "no candidate region" (a single leaf filling the view, or only outlines);
4. regions remain but each is served out (a pivot already aimed at ``max_serves_per_pivot``
   times) or aims at a leaf the fused model says is seen enough: "target leaf seen enough" /
   "all regions served";
5. every candidate pose of every region was refused (clearance or reachability): "unreachable".
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from plantnbv.common.geometry import transform_points
from plantnbv.common.messages import PixelFlag
from plantnbv.planner import kernels
from plantnbv.planner.config import PlannerParams
from plantnbv.planner.errors import PlannerError, PlannerInputError
from plantnbv.planner.fusion import FusedModel, SegmentObservation
from plantnbv.planner.nbv import NBVGoalPose, order_regions, plan_region
from plantnbv.planner.plausibility import implausible_frame, implausible_segmentation
from plantnbv.planner.regions import JumpRegion, find_regions
from plantnbv.planner.scoring import (
    COVERAGE,
    ViewScorer,
    choose_coverage,
    choose_scored,
    coverage_region,
)
from plantnbv.planner.segmentation import (
    JUMP_EDGE,
    VALID,
    LeafFit,
    LeafPlane,
    check_frame_arrays,
    segment_leaves,
)
from plantnbv.planner.volume import OccupancyVolume, plant_box_from_points

# The paper's rule exactly (Sec. 2.3): +angle about n × m̂, no slide, no re-aim, no fallback angle.
PAPER_RULES = {"paper45": 45.0, "incr10": 10.0}


@dataclass(frozen=True, eq=False)
class WorldLeaf(LeafFit):
    """A leaf in the world frame (what the messages and the CLI report): the fit, and its track."""

    track_id: int = -1


@dataclass(frozen=True, eq=False)
class WorldRegion:
    """A region in the world frame."""

    kind: str
    n_points: int
    median_point_m: np.ndarray
    leaf_ids: tuple[int, ...]
    normal: np.ndarray


class StopCode(enum.StrEnum):
    """Why a plan has no goal, typed (the ``reason`` text says the same for people)."""

    NONE = ""
    NO_VALID_PIXELS = "no_valid_pixels"
    ALL_JUMP_EDGES = "all_jump_edges"
    NOT_A_PLANT = "not_a_plant"
    NO_PLANES = "no_planes"
    VIEW_BUDGET = "view_budget"
    SINGLE_LEAF = "single_leaf"
    NO_CANDIDATE_REGION = "no_candidate_region"
    TARGET_SEEN = "target_seen"
    ALL_SERVED = "all_served"
    UNREACHABLE = "unreachable"


@dataclass(eq=False)
class PlanResult:
    """Result of :meth:`Planner.plan`.

    Attributes:
        labels: (H, W) uint16 leaf ids, 0 = none.
        leaves: camera-frame leaves.
        regions: camera-frame regions of interest (occlusion / ambiguity).
        goal: the next best view or None.
        reason: why there is (or is not) a goal.
        leaves_world, regions_world: the same in the world frame.
        track_ids: ``{leaf id: fused track id}`` (empty without fusion).
        done: the stop rule holds (no goal and nothing left to do for this plant).
        timings_s: seconds per stage ("segmentation", "regions", "fusion", "volume", "nbv").
        cpu_timings_s: CPU seconds of the planning thread per stage (``time.thread_time``; the
            same keys): the figure that other processes on a busy machine inflate least.
        notes: rejected candidates and other remarks.
        stop_code: why there is no goal (``StopCode.NONE`` with a goal).
    """

    labels: np.ndarray
    leaves: list[LeafPlane]
    regions: list[JumpRegion]
    goal: NBVGoalPose | None
    reason: str
    leaves_world: list[WorldLeaf] = field(default_factory=list)
    regions_world: list[WorldRegion] = field(default_factory=list)
    track_ids: dict[int, int] = field(default_factory=dict)
    done: bool = False
    timings_s: dict[str, float] = field(default_factory=dict)
    cpu_timings_s: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    points_m: np.ndarray | None = field(default=None, repr=False)
    stop_code: StopCode = StopCode.NONE
    strategy: str = ""  # the NBV rule that chose the goal ("" : no goal)
    score: float = float("nan")  # predicted score of the goal (NaN: not scored)
    score_terms: dict[str, float] = field(default_factory=dict)

    @property
    def plan_time_s(self) -> float:
        """Segmentation + regions + volume update + NBV time (fusion excluded) [s]."""
        t = self.timings_s
        return sum(t.get(k, 0.0) for k in ("segmentation", "regions", "volume", "nbv"))


def leaf_to_world(leaf: LeafPlane, T_world_camera: np.ndarray, track_id: int = -1) -> WorldLeaf:
    """Express a camera-frame leaf in the world (n_w = R n, d_w = d − n_w·t)."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    n = R @ leaf.normal
    return WorldLeaf(
        leaf.id,
        n,
        float(leaf.offset_m - n @ t),
        R @ leaf.centroid_m + t,
        leaf.area_m2,
        leaf.n_pixels,
        leaf.rms_m,
        track_id,
    )


def region_to_world(region: JumpRegion, T_world_camera: np.ndarray) -> WorldRegion:
    """Express a camera-frame region in the world."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    return WorldRegion(
        region.kind,
        region.n_points,
        R @ region.median_point_m + t,
        tuple(region.leaf_ids),
        R @ region.normal,
    )


def _stopped(
    labels: np.ndarray, reason: str, code: StopCode, done: bool = True, **kw
) -> PlanResult:
    """A result without leaves, regions or goal: the plan stopped early for ``code``."""
    return PlanResult(labels, [], [], None, reason, done=done, stop_code=code, **kw)


@dataclass(eq=False)
class _FrameContext:
    """What the NBV choice needs of the frame, and what it reports back."""

    K: np.ndarray
    distortion: object
    shape: tuple[int, int]
    points_m: np.ndarray
    flags: np.ndarray
    strategy: str = ""
    score: float = float("nan")
    score_terms: dict[str, float] = field(default_factory=dict)
    stop_code: StopCode = StopCode.NONE
    scorer: ViewScorer | None = None  # the view's ray caster, made once (Planner._scorer)

    def plant_points(self) -> np.ndarray:
        """(N, 3) the frame's usable points inside the plant's box (camera frame).

        Valid, finite, and neither jump edge, out of the box, low amplitude nor saturated: the
        middle of the observed plant is taken over these, not over the table and pot behind it.
        """
        pts = self.points_m
        bad = int(PixelFlag.JUMP_EDGE | PixelFlag.OUT_OF_BOX | PixelFlag.LOW_AMPLITUDE)
        bad |= int(PixelFlag.SATURATED)
        ok = np.all(np.isfinite(pts), axis=-1) & ((self.flags & int(PixelFlag.VALID)) != 0)
        ok &= (self.flags & bad) == 0
        return pts[ok]


def _coverage_reason(best, why: str, n_scored: int, ctx: _FrameContext) -> str:
    """The reason of a coverage goal (``why`` it was taken); records its score in ``ctx``."""
    ctx.strategy = "ours_coverage"
    ctx.score = float(best.score)
    ctx.score_terms = {k: float(v) for k, v in best.terms.items()}
    sign = "+" if best.angle_rad >= 0 else "-"
    return (
        f"coverage: ours, {why}, score {best.score * 1e4:.2f} cm² "
        f"(frontier {best.terms['frontier_m2'] * 1e4:.2f} cm²), rotate "
        f"{sign}{abs(np.degrees(best.angle_rad)):.0f} deg about the plant's middle, "
        f"best of {n_scored} candidates"
    )


@dataclass
class _Served:
    pivot_world_m: np.ndarray
    count: int
    track_ids: tuple[int, ...]


class Planner:
    """Segmentation, regions, NBV and the fused model of one plant.

    Args:
        params: planner parameters.
        reachable: ``reachable(T_world_camera, pivot_world_m) -> bool`` or a reply with
            ``.reachable`` (the node asks the arm bridge); None: every pose is reachable.
    """

    def __init__(
        self,
        params: PlannerParams | None = None,
        reachable: Callable[[np.ndarray, np.ndarray], object] | None = None,
    ) -> None:
        self.params = params or PlannerParams()
        self.reachable = reachable
        self.fused = FusedModel(self.params.fusion)
        self.views_used = 0
        self._served: list[_Served] = []
        self._ambiguity_pivots_world: list[np.ndarray] = []
        self.volume: OccupancyVolume | None = None
        kernels.warm()  # compiled (or loaded) here, not inside the first timed plan

    def reset(self) -> None:
        """Forget the plant: a new fused model and volume, no views used."""
        self.fused = FusedModel(self.params.fusion)
        self.views_used = 0
        self._served = []
        self._ambiguity_pivots_world = []
        self.volume = None

    # -- helpers -----------------------------------------------------------------------------

    def _served_count(self, pivot_world: np.ndarray) -> int:
        r = self.params.nbv.served_radius_m
        return max(
            (s.count for s in self._served if np.linalg.norm(s.pivot_world_m - pivot_world) <= r),
            default=0,
        )

    def _mark_served(self, pivot_world: np.ndarray, track_ids: tuple[int, ...]) -> None:
        r = self.params.nbv.served_radius_m
        for s in self._served:
            if np.linalg.norm(s.pivot_world_m - pivot_world) <= r:
                s.count += 1
                return
        self._served.append(_Served(pivot_world.copy(), 1, track_ids))

    def _aimed_before(self, pivot_world: np.ndarray, track_id: int) -> bool:
        """A goal aimed at this pivot or at this fused leaf before."""
        track = self.fused.tracks.get(track_id)
        return self._served_count(pivot_world) > 0 or (track is not None and track.targeted > 0)

    # -- the plan ----------------------------------------------------------------------------

    def plan(
        self,
        depth_m: np.ndarray,
        flags: np.ndarray,
        K: np.ndarray,
        T_world_camera: np.ndarray,
        distortion=None,
        fuse: bool = True,
        commit: bool = True,
        box_world_m: np.ndarray | None = None,
    ) -> PlanResult:
        """Plan from one frame.

        Args:
            depth_m: (H, W) z-depth [m], NaN = invalid.
            flags: (H, W) PixelFlag bitmask.
            K: 3×3 camera matrix.
            T_world_camera: pose of the frame.
            distortion: Brown–Conrady coefficients or None.
            fuse: add the frame's leaves to the fused model.
            commit: count a returned goal as a view used and its pivot as served.
            box_world_m: (2, 3) min/max corners of the plant's box (the edge's box filter), for
                the volume made at the first frame; default: the first frame's leaf points with
                ``volume.margin_m``.

        Returns:
            :class:`PlanResult`; bad frames give ``goal=None`` with the reason, never raise
            except for arrays that are not images at all (:class:`PlannerInputError`).
        """
        p = self.params
        depth, fl, Km = check_frame_arrays(depth_m, flags, K)
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise PlannerInputError(f"T_world_camera must be a finite 4x4 pose, got {T.shape}")
        timings: dict[str, float] = {}
        empty = np.zeros(depth.shape, np.uint16)
        with np.errstate(invalid="ignore"):
            valid = ((fl & VALID) != 0) & np.isfinite(depth) & (depth > 0)
        n_valid = int(valid.sum())
        if n_valid == 0:
            return _stopped(empty, "no valid pixels", StopCode.NO_VALID_PIXELS)
        n_jump = int((valid & ((fl & JUMP_EDGE) != 0)).sum())
        if n_jump >= 0.95 * n_valid:
            return _stopped(empty, "every pixel a jump edge", StopCode.ALL_JUMP_EDGES)
        if why := implausible_frame(depth, fl, p.segmentation):
            return _stopped(empty, why, StopCode.NOT_A_PLANT, done=False)

        t0, c0 = time.perf_counter(), time.thread_time()
        cpu: dict[str, float] = {}
        hints = None
        if self._ambiguity_pivots_world:  # earlier views' ambiguity pivots, in this camera frame
            hints = (np.array(self._ambiguity_pivots_world) - T[:3, 3]) @ T[:3, :3]
        seg = segment_leaves(
            depth, fl, Km, distortion, p.segmentation, with_outlines=False, split_hints=hints
        )
        t1, c1 = time.perf_counter(), time.thread_time()
        timings["segmentation"], cpu["segmentation"] = t1 - t0, c1 - c0
        if not seg.leaves:
            timings["regions"] = timings["nbv"] = 0.0
            stopped = _stopped(
                seg.labels,
                "no planes",
                StopCode.NO_PLANES,
                timings_s=timings,
                cpu_timings_s=cpu,
                points_m=seg.points_m,
            )
            # Its depths are real (leaves edge-on, say): the volume learns from the frame.
            return self._coverage_instead(stopped, depth, fl, Km, T, distortion, commit, True)
        if why := implausible_segmentation(seg, p.segmentation):
            timings["regions"] = timings["nbv"] = 0.0
            stopped = _stopped(
                empty,
                why,
                StopCode.NOT_A_PLANT,
                done=False,
                timings_s=timings,
                cpu_timings_s=cpu,
                points_m=seg.points_m,
            )
            return self._coverage_instead(stopped, depth, fl, Km, T, distortion, commit, False)
        regions = find_regions(fl, seg.labels, seg.points_m, seg.leaves, p.regions)
        t2, c2 = time.perf_counter(), time.thread_time()
        timings["regions"], cpu["regions"] = t2 - t1, c2 - c1

        # Fusion (world frame) before the stop rule, which is decided on the fused model.
        track_ids: dict[int, int] = {}
        if fuse:
            obs = []
            flat = seg.labels.ravel()
            pts = seg.points_m.reshape(-1, 3)
            # Each leaf's pixels in image order: the labelled pixels, stably sorted by label.
            labelled = np.flatnonzero(flat)
            order = labelled[np.argsort(flat[labelled], kind="stable")]
            bounds = np.searchsorted(flat[order], np.arange(1, len(seg.leaves) + 2))
            for leaf in seg.leaves:
                idx = order[bounds[leaf.id - 1] : bounds[leaf.id]]
                wl = leaf_to_world(leaf, T)
                obs.append(
                    SegmentObservation(
                        leaf.id,
                        wl.normal,
                        wl.offset_m,
                        wl.centroid_m,
                        transform_points(T, pts[idx]),
                    )
                )
            curtains = [(r.leaf_ids[0], r.leaf_ids[1]) for r in regions if r.kind == "occlusion"]
            track_ids = self.fused.integrate(obs, separated=curtains)
            for r in regions:
                if r.kind == "ambiguity" and r.leaf_ids[0] in track_ids:
                    self.fused.tracks[track_ids[r.leaf_ids[0]]].ambiguous = True
        t3, c3 = time.perf_counter(), time.thread_time()
        timings["fusion"], cpu["fusion"] = t3 - t2, c3 - c2

        self._integrate(depth, fl, Km, T, distortion, seg, box_world_m)
        t_vol, c_vol = time.perf_counter(), time.thread_time()
        timings["volume"], cpu["volume"] = t_vol - t3, c_vol - c3

        result = PlanResult(
            seg.labels,
            seg.leaves,
            regions,
            None,
            "",
            track_ids=track_ids,
            timings_s=timings,
            leaves_world=[leaf_to_world(lf, T, track_ids.get(lf.id, -1)) for lf in seg.leaves],
            regions_world=[region_to_world(r, T) for r in regions],
            points_m=seg.points_m,
        )
        t4, c4 = time.perf_counter(), time.thread_time()
        ctx = _FrameContext(Km, distortion, depth.shape, seg.points_m, fl)
        goal, reason, done, notes = self._choose(regions, seg.leaves, T, track_ids, commit, ctx)
        timings["nbv"] = time.perf_counter() - t4
        cpu["nbv"] = time.thread_time() - c4
        result.cpu_timings_s = cpu
        result.goal, result.reason, result.done, result.notes = goal, reason, done, notes
        result.strategy = ctx.strategy if goal is not None else ""
        result.score, result.score_terms = ctx.score, ctx.score_terms
        result.stop_code = StopCode.NONE if goal is not None else ctx.stop_code
        return result

    def _coverage_instead(
        self, stopped: PlanResult, depth, fl, K, T, distortion, commit: bool, integrate: bool
    ) -> PlanResult:
        """A coverage view from the plant seen so far, for a frame without usable planes.

        A later view of a plant already in the volume can show no plane, or too little plane
        support to pass for a plant: its leaves seen edge-on from the side, say. The plant is
        still there, and the view sphere's candidates need the volume, not this frame's planes,
        so ``ours`` (with ``nbv.coverage_views``) goes on with a coverage view and its reason
        says why; the frame's ``stop_code`` stays in the notes. ``integrate``: add the frame to
        the volume first (a frame without planes; not one that does not look like a plant).
        Without a volume (the plant's first frame), or when no coverage view is found, the stop
        stands.
        """
        nbv = self.params.nbv
        if self.volume is None or nbv.strategy != "ours" or not nbv.coverage_views:
            return stopped
        if self.views_used >= nbv.max_views:
            return stopped
        t0, c0 = time.perf_counter(), time.thread_time()
        if integrate:
            self.volume.integrate(depth, fl, K, T, distortion)
            t1, c1 = time.perf_counter(), time.thread_time()
            stopped.timings_s["volume"], stopped.cpu_timings_s["volume"] = t1 - t0, c1 - c0
            t0, c0 = t1, c1
        assert stopped.points_m is not None  # the stops after segmentation carry the points
        ctx = _FrameContext(K, distortion, depth.shape, stopped.points_m, fl)
        notes = [f"this view: {stopped.reason}"]
        goal, reason = self._choose_coverage(T, ctx, notes, commit, why=f"{stopped.reason} here")
        stopped.timings_s["nbv"] = time.perf_counter() - t0
        stopped.cpu_timings_s["nbv"] = time.thread_time() - c0
        stopped.notes = notes
        if goal is None:
            return stopped
        stopped.goal, stopped.reason, stopped.done = goal, reason, False
        stopped.strategy, stopped.stop_code = ctx.strategy, StopCode.NONE
        stopped.score, stopped.score_terms = ctx.score, ctx.score_terms
        return stopped

    def _integrate(self, depth, fl, K, T, distortion, seg, box_world_m) -> None:
        """Add the frame to the volume (made at the first frame of the plant)."""
        if self.volume is None:
            vp = self.params.volume
            box = None
            if box_world_m is not None:
                b = np.asarray(box_world_m, dtype=np.float64).reshape(2, 3)
                box = np.stack([b[0] - vp.voxel_m, b[1] + vp.voxel_m])
            else:
                pts = seg.points_m[seg.labels > 0]
                box = plant_box_from_points(transform_points(T, pts), vp.margin_m)
            if box is None:
                return
            self.volume = OccupancyVolume(box[0], box[1], vp)
        self.volume.integrate(depth, fl, K, T, distortion)

    def _choose(self, regions, leaves, T, track_ids, commit, ctx: _FrameContext):
        p = self.params.nbv
        notes: list[str] = []
        if self.views_used >= p.max_views:
            ctx.stop_code = StopCode.VIEW_BUDGET
            return None, f"view budget spent ({self.views_used}/{p.max_views} views)", True, notes
        cands = order_regions(regions, p.priority)
        if not cands:
            # A single leaf filling the view, and the plant is one leaf: nothing to look behind.
            if len(leaves) == 1 and self.fused.leaf_count <= 1:
                ctx.stop_code = StopCode.SINGLE_LEAF
                return None, "no candidate region: a single leaf, outline only", True, notes
            goal, reason = self._choose_coverage(T, ctx, notes, commit)
            if goal is not None:
                return goal, reason, False, notes
            ctx.stop_code = StopCode.NO_CANDIDATE_REGION
            return None, "no candidate region", True, notes
        R, t = T[:3, :3], T[:3, 3]
        skipped_seen = skipped_served = 0
        eligible: list[tuple[JumpRegion, np.ndarray, int]] = []
        for r in cands:
            pivot_w = R @ r.median_point_m + t
            target = r.leaf_ids[1] if r.kind == "occlusion" else r.leaf_ids[0]
            target_track = track_ids.get(target, -1)
            if r.kind == "occlusion" and target_track > 0 and self.fused.seen_enough(target_track):
                skipped_seen += 1
                continue
            if self._served_count(pivot_w) >= p.max_serves_per_pivot:
                skipped_served += 1
                continue
            eligible.append((r, pivot_w, target_track))
        if not eligible:
            if skipped_seen and not skipped_served and skipped_seen == len(cands):
                ctx.stop_code = StopCode.TARGET_SEEN
                return None, "target leaf seen enough", True, notes
            ctx.stop_code = StopCode.ALL_SERVED
            return None, "all regions served", True, notes
        if p.strategy == "ours" and self.volume is not None:
            goal, reason = self._choose_scored(eligible, leaves, T, ctx, notes)
            if goal is None and p.coverage_when_refused:
                # Every region's candidate was refused: look at the rest of the plant instead.
                goal, reason = self._choose_coverage(
                    T, ctx, notes, commit, why="every region's candidate refused"
                )
                if goal is not None:
                    return goal, reason, False, notes
        else:
            goal, reason = self._choose_rule(eligible, T, ctx, notes)
        if goal is None:
            ctx.stop_code = StopCode.UNREACHABLE
            return None, "unreachable: every candidate pose was refused", True, notes
        r = goal.region
        pivot_w = goal.pivot_world_m
        if r.kind == COVERAGE:  # a coverage candidate won: no region served, no leaf aimed at
            if commit:
                self.views_used += 1
            return goal, reason, False, notes
        target_track = next(tt for rr, _, tt in eligible if rr is r)
        if commit:
            self.views_used += 1
            self._mark_served(pivot_w, (target_track,))
            if r.kind == "ambiguity":
                self._ambiguity_pivots_world.append(pivot_w.copy())
            if target_track in self.fused.tracks:
                self.fused.tracks[target_track].targeted += 1
        return goal, reason, False, notes

    def _scorer(self, T, ctx: _FrameContext) -> ViewScorer:
        """The volume's ray caster for this view (observed points on a 3-pixel grid), made once
        per frame: a coverage view after refused regions' candidates reuses it."""
        assert self.volume is not None
        if ctx.scorer is not None:
            return ctx.scorer
        H, W = ctx.shape
        pts = ctx.points_m[::3, ::3]
        fin = np.isfinite(pts)
        ok = fin[..., 0] & fin[..., 1] & fin[..., 2] & ((ctx.flags[::3, ::3] & JUMP_EDGE) == 0)
        scorer = ViewScorer(
            self.volume, ctx.K, ctx.distortion, H, W, self.params.nbv, transform_points(T, pts[ok])
        )
        scorer.mark_looked(T, 3 * self.params.nbv.score_rays)
        ctx.scorer = scorer
        return scorer

    def _coverage_points(self, T, ctx: _FrameContext, scorer: ViewScorer) -> np.ndarray:
        """The points whose middle a coverage view turns about (camera frame): the frame's
        plant points; for the view sphere (``nbv.coverage_family = "sphere"``) the volume's
        occupied voxels, the plant seen in every view so far (a side view sees only its side)."""
        occ = scorer.occupied_m
        if self.params.nbv.coverage_family == "sphere" and len(occ) >= 10:
            return (occ - T[:3, 3]) @ T[:3, :3]
        return ctx.plant_points()

    def _choose_coverage(
        self,
        T,
        ctx: _FrameContext,
        notes: list[str],
        commit: bool,
        why: str = "no jump-edge region left",
    ):
        """A coverage view when no jump-edge region is left (``ours`` with ``nbv.coverage_views``).

        Also when every region's candidate was refused (``nbv.coverage_when_refused``); ``why``
        says which, in the reason. The paper's rules (``paper45``, ``incr10``) keep their stop
        rule. The view is the best
        predicted one about the middle of the observed plant
        (:func:`plantnbv.planner.scoring.choose_coverage`) and is charged to the view budget.
        """
        p = self.params.nbv
        if p.strategy != "ours" or not p.coverage_views or self.volume is None:
            return None, ""
        scorer = self._scorer(T, ctx)
        best, rej, n = choose_coverage(
            T, scorer, p, self._coverage_points(T, ctx, scorer), self.reachable
        )
        notes += rej
        if best is None:
            return None, ""
        if commit:
            self.views_used += 1
        return best, _coverage_reason(best, why, n, ctx)

    def _choose_rule(self, eligible, T, ctx: _FrameContext, notes: list[str]):
        """The first region whose unscored rule gives an acceptable pose (paper45, incr10, rule)."""
        p = self.params.nbv
        strategy = p.strategy if p.strategy in PAPER_RULES else "rule"
        if strategy in PAPER_RULES:
            p = replace(
                p,
                angle_deg=PAPER_RULES[strategy],
                fallback_angles_deg=(),
                sign_rule="paper",
                axis_rule="paper",
                keep_working_distance=False,
                reaim=False,
            )
        for r, pivot_w, _ in eligible:
            goal, rej = plan_region(r, T, p, self.reachable)
            notes += [f"{r.kind}@{np.round(pivot_w, 3).tolist()} {n}" for n in rej]
            if goal is None:
                continue
            sign = "+" if goal.angle_rad >= 0 else "-"
            reason = (
                f"{r.kind}: {r.n_points} jump-edge points, leaves {list(r.leaf_ids)}, "
                f"rotate {sign}{abs(np.degrees(goal.angle_rad)):.0f} deg ({goal.axis_rule} axis)"
            )
            if strategy != "rule":
                reason = f"{reason}, {strategy}"
            ctx.strategy = strategy
            return goal, reason
        return None, ""

    def _choose_scored(self, eligible, leaves, T, ctx: _FrameContext, notes: list[str]):
        """The best predicted view over the eligible regions (strategy ``ours``)."""
        p = self.params.nbv
        if self.volume is None:
            raise PlannerError("the scored NBV needs the volume: it is integrated before choosing")
        scorer = self._scorer(T, ctx)
        extra = []
        if p.coverage_candidates and self.views_used >= p.coverage_candidates_from_move:
            cov = coverage_region(self._coverage_points(T, ctx, scorer))
            extra = [cov] if cov is not None else []
        best, rej, n_scored = choose_scored(
            [r for r, _, _ in eligible],
            T,
            scorer,
            p,
            self.reachable,
            leaves_by_id={lf.id: lf for lf in leaves},
            served_before={
                i for i, (_, pw, tt) in enumerate(eligible) if self._aimed_before(pw, tt)
            },
            extra_regions=extra,
        )
        notes += rej
        if best is None:
            return None, ""
        r = best.region
        tm = best.terms
        goal = best
        if r.kind == COVERAGE:
            return goal, _coverage_reason(best, "above every region's candidates", n_scored, ctx)
        dist = float(np.linalg.norm(r.median_point_m)) - best.distance_shift_m
        sign = "+" if best.angle_rad >= 0 else "-"
        reason = (
            f"{r.kind}: ours, score {best.score * 1e4:.2f} cm² "
            f"(unknown {tm['unknown_m3'] * 1e6:.1f} cm³, target {tm['target_m2'] * 1e4:.2f} cm², "
            f"frontier {tm['frontier_m2'] * 1e4:.2f} cm²), {r.n_points} jump-edge points, "
            f"leaves {list(r.leaf_ids)}, rotate {sign}{abs(np.degrees(best.angle_rad)):.0f} deg "
            f"({best.axis_rule} axis) at {dist:.2f} m, best of {n_scored} candidates"
        )
        ctx.strategy = "ours"
        ctx.score = float(best.score)
        ctx.score_terms = {k: float(v) for k, v in tm.items()}
        return goal, reason

    def target_track(self, result: PlanResult) -> int:
        """Track id of the leaf the result's goal aims at (-1: none)."""
        if result.goal is None:
            return -1
        r = result.goal.region
        if not r.leaf_ids:  # a coverage view aims at no leaf
            return -1
        lid = r.leaf_ids[1] if r.kind == "occlusion" else r.leaf_ids[0]
        return result.track_ids.get(lid, -1)
