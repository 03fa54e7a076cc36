"""Planner parameters: one frozen, validated dataclass per stage, grouped in :class:`PlannerParams`.

Loadable from a TOML or JSON file whose top-level tables are the stage names
(``[segmentation]``, ``[regions]``, ``[nbv]``, ``[fusion]``, ``[volume]``) and overridable field by field
(:meth:`PlannerParams.with_overrides`, used by the CLI's ``--set stage.field=value``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantnbv.common.cli_util import read_table_file
from plantnbv.common.errors import ConfigError
from plantnbv.planner.errors import PlannerConfigError


def _check(cond: bool, name: str, value: Any, expected: str) -> None:
    if not cond:
        raise PlannerConfigError(f"{name}={value!r} is invalid: expected {expected}")


def _check_fields(
    params: Any, section: str, rules: list[tuple[str, Callable[[Any], bool], str]]
) -> None:
    """:func:`_check` each ``(field, valid(value), expected)`` of ``params`` (``section.field``)."""
    for name, valid, expected in rules:
        value = getattr(params, name)
        _check(valid(value), f"{section}.{name}", value, expected)


@dataclass(frozen=True)
class SegmentationParams:
    """Planar leaf segmentation on the organized cloud (docs/planner.md, "Algorithm"; paper Sec. 2.1).

    The defaults are deliberately permissive, so that two touching leaves are merged rather
    than one leaf split (paper Sec. 2.1: "It is preferable fusing two leaves as if they were a
    single one than subdividing a single leaf"); the ambiguity test then resolves the merge.
    """

    smoothing_sigma_px: float = 1.0  # Gaussian σ of the normalized depth smoothing [px]; 0 = off
    normal_step_px: int = 2  # half-width of the central differences for normals [px]
    # Which pixels get a normal: "window" = those whose whole (2·normal_step_px + 1)² window is
    # usable; "cross" = also the others, from differences along their usable row and column
    # runs (narrow and intercut leaves get normals; docs/planner.md, "Segmentation options").
    normal_support: str = "window"
    normal_angle_deg: float = 12.0  # max angle between neighbouring normals while growing [deg]
    point_plane_dist_m: float = 0.0015  # max |n·(p_j − p_i)| between grown neighbours [m]
    merge_angle_deg: float = 15.0  # max angle between two regions' planes to merge them [deg]
    merge_dist_m: float = 0.004  # max distance of a region's centroid to the other's plane [m]
    merge_gap_px: int = 3  # regions closer than this in the image (through excluded pixels) [px]
    fill_dist_m: float = 0.003  # unlabelled pixel joins a neighbouring leaf within this [m]
    fill_iterations: int = 3  # rounds of border filling (one pixel each) [-]
    min_leaf_pixels: int = 60  # smaller segments are dropped (label 0) [px]
    min_leaf_area_m2: float = 2e-5  # smaller segments are dropped [m²]
    exclude_flags: int = 2 | 4 | 8 | 16  # PixelFlag bits excluded from leaves (jump edge, box ...)
    max_incidence_deg: float = 80.0  # clamp of the incidence angle in pixel footprints [deg]
    split_hint_radius_m: float = 0.05  # an ambiguity pivot of an earlier view within this of
    #                                    both regions' centroids makes the merge test strict [m]
    split_on_evidence: bool = True  # never merge two regions across a jump-edge curtain whose
    #                                 two sides differ in depth by more than the noise
    crease_max_deg: float = 0.0  # adjacent regions this far apart whose surfaces meet where they
    #                              touch are one (bent or folded) leaf; 0 = off [deg]
    split_noise_sigmas: float = 3.0  # the step must exceed this many σ of the measured noise [-]
    split_band_px: int = 8  # each side's local plane is fitted within this of the curtain [px]
    split_min_curtain_px: int = 5  # fewer curtain pixels between two regions: no split test [px]
    min_valid_pixels: int = 60  # a frame with fewer valid in-box pixels is not a plant [px]
    max_relative_noise: float = 0.03  # neighbour depth noise / depth above this: not a plant [-]
    min_plane_support: float = 0.25  # share of usable pixels on leaf planes below this: not a
    #                                  plant (random depths, a sensor fault) [-]

    def __post_init__(self) -> None:
        _check_fields(
            self,
            "segmentation",
            [
                ("min_valid_pixels", lambda v: v >= 1, ">= 1 px"),
                ("max_relative_noise", lambda v: 0 < v <= 1, "0 < share <= 1"),
                ("min_plane_support", lambda v: 0 <= v <= 1, "0..1"),
                ("split_noise_sigmas", lambda v: v > 0, "> 0"),
                ("split_band_px", lambda v: 2 <= v <= 30, "2..30 px"),
                ("split_min_curtain_px", lambda v: v >= 1, ">= 1 px"),
                ("split_hint_radius_m", lambda v: 0 < v <= 0.5, "0 < r <= 0.5 m"),
                ("smoothing_sigma_px", lambda v: 0 <= v <= 5, "0..5 px"),
                ("normal_step_px", lambda v: 1 <= v <= 5, "1..5 px"),
                ("normal_support", lambda v: v in ("window", "cross"), '"window" or "cross"'),
                ("normal_angle_deg", lambda v: 0 < v < 90, "0 < angle < 90 deg"),
                ("merge_angle_deg", lambda v: 0 < v < 90, "0 < angle < 90 deg"),
                ("point_plane_dist_m", lambda v: 0 < v < 0.1, "0 < distance < 0.1 m"),
                ("merge_dist_m", lambda v: 0 < v < 0.1, "0 < distance < 0.1 m"),
                ("fill_dist_m", lambda v: 0 < v < 0.1, "0 < distance < 0.1 m"),
                ("merge_gap_px", lambda v: 0 <= v <= 10, "0..10 px"),
                ("fill_iterations", lambda v: 0 <= v <= 10, "0..10"),
                ("min_leaf_pixels", lambda v: v >= 3, ">= 3 px"),
                ("min_leaf_area_m2", lambda v: v >= 0, ">= 0 m²"),
                ("exclude_flags", lambda v: 0 <= v <= 255, "a uint8 bitmask"),
                ("max_incidence_deg", lambda v: 0 < v < 90, "0..90 deg"),
            ],
        )


@dataclass(frozen=True)
class RegionParams:
    """Jump-edge regions of interest (paper Sec. 2.2–2.3)."""

    min_points: int = 20  # the paper's threshold: fewer jump-edge points are noise [-]
    window_px: int = 6  # how far a jump-edge pixel looks for a leaf along each line [px]
    link_gap_px: int = 2  # jump-edge pixels this close are one cluster (0: pure 8-connected)
    exclude_out_of_box: bool = True  # jump-edge pixels flagged OUT_OF_BOX are not candidates
    min_side_pixels: int = 3  # a leaf counts as a neighbour with at least this many pixels [px]

    def __post_init__(self) -> None:
        _check(self.min_points >= 1, "regions.min_points", self.min_points, ">= 1")
        _check(1 <= self.window_px <= 10, "regions.window_px", self.window_px, "1..10 px")
        _check(0 <= self.link_gap_px <= 5, "regions.link_gap_px", self.link_gap_px, "0..5 px")
        _check(self.min_side_pixels >= 1, "regions.min_side_pixels", self.min_side_pixels, ">= 1")


@dataclass(frozen=True)
class VolumeParams:
    """The occupancy grid of seen and unseen space (docs/planner.md, "Volume").

    Voxel size: at the paper's working range (0.15–0.40 m) a CamCube pixel covers 0.5–1.5 mm
    and the depth noise is a few mm, so the grid, not the sensor, limits the resolution. Two
    stacked leaves 1.5 cm apart must stay two surfaces with free space between them (≥ 2 voxels
    per gap), and the camera's 5 cm clearance must be resolved: 6 mm does both at ≈ 85³ voxels
    for a 0.5 m box. The sensor model is OctoMap's (p_hit 0.7, p_miss 0.4, clamp 0.12–0.97).
    """

    voxel_m: float = 0.006  # voxel side [m]
    margin_m: float = 0.06  # margin around the first frame's leaf points when no box is given [m]
    max_voxels: int = 2_000_000  # memory bound; the voxel coarsens beyond it [-]
    log_odds_hit: float = 0.85  # log(0.7/0.3)
    log_odds_miss: float = -0.41  # log(0.4/0.6)
    log_odds_min: float = -2.0  # log(0.12/0.88)
    log_odds_max: float = 3.5  # log(0.97/0.03)
    free_margin_voxels: float = 1.0  # half-width of the surface band: nearer is free [voxels]
    jump_window_px: int = 3  # half-width of the window a mixed pixel takes its foreground from

    def __post_init__(self) -> None:
        _check_fields(
            self,
            "volume",
            [
                ("voxel_m", lambda v: 0.001 <= v <= 0.05, "1..50 mm"),
                ("margin_m", lambda v: 0 <= v <= 0.5, "0..0.5 m"),
                ("max_voxels", lambda v: 1000 <= v <= 50_000_000, "1e3..5e7"),
                ("log_odds_hit", lambda v: v > 0, "> 0"),
                ("log_odds_miss", lambda v: v < 0, "< 0"),
                ("free_margin_voxels", lambda v: 0 <= v <= 5, "0..5"),
                ("jump_window_px", lambda v: 0 <= v <= 10, "0..10 px"),
            ],
        )
        _check(
            self.log_odds_min < 0 < self.log_odds_max,
            "volume.log_odds_min/max",
            (self.log_odds_min, self.log_odds_max),
            "min < 0 < max",
        )


SIGN_RULES = ("paper", "reveal")
STRATEGIES = ("ours", "paper45", "incr10", "rule")
AXIS_RULES = ("paper", "far_side")
COVERAGE_FAMILIES = ("ring", "sphere")
AMBIGUITY_MOVES = ("paper", "scored")
PRIORITIES = ("n_points", "ambiguity_first", "occlusion_first", "center")


@dataclass(frozen=True)
class NBVParams:
    """The paper's next best view (Sec. 2.3) and the choices it leaves open (docs/planner.md)."""

    angle_deg: float = 45.0  # rotation about the axis through the pivot; paper 45, incremental 10
    fallback_angles_deg: tuple[float, ...] = (10.0,)  # tried (both signs) if the first fails
    sign_rule: str = "reveal"  # "paper": +angle about n × m̂; "reveal": the sign whose move
    #                            goes towards the far (occluded) side of the edge
    axis_rule: str = "paper"  # "paper": n × m̂; "far_side": (−m̂) × far, i.e. swing the camera
    #                           straight towards the far side of the edge (ours, measured)
    degenerate_deg: float = 5.0  # n within this angle of ±m̂ → fallback axis [deg]
    working_distance_m: tuple[float, float] = (0.15, 0.20)  # clamp range of ‖pivot − camera‖ [m]
    keep_working_distance: bool = True  # slide along the pivot ray into the range (pixel kept)
    reaim: bool = False  # re-aim the optical axis at the pivot (changes the pivot's pixel)
    min_plane_clearance_m: float = 0.03  # the goal camera must stay this far in front of
    #                                       the reference plane [m]
    priority: str = "n_points"  # which region first
    max_views: int = 5  # view budget per plant (goals sent) [-]
    served_radius_m: float = 0.01  # a region within this of a served pivot counts as served [m]
    max_serves_per_pivot: int = 2  # a pivot is given up after this many goals [-]
    strategy: str = "ours"  # "ours": scored candidates (nbv.py); "paper45" / "incr10": the
    #                         paper's rule at 45° / 10°; "rule": the fields above, unscored
    score_angles_deg: tuple[float, ...] = (10.0, 45.0)  # ours: rotation angles scored [deg]
    score_ring_axes: int = 6  # ours: axes ⟂ the view ray scored besides n × m̂ and far side [-]
    score_rays: int = 16  # ours: candidate view rays per image side (16×16 grid) [-]
    score_coarse_rays: int = 16  # ours: rays per image side of the first pass (directions) [-]
    score_max_regions: int = 3  # ours: regions scored per view (in priority order) [-]
    score_refine: int = 3  # ours: best directions whose other angles and distances are scored
    clearance_m: float = 0.05  # ours: goal camera and its path keep this from observed surface [m]
    refused_neighbour_deg: float = 25.0  # ours: a view-sphere candidate within this angle (seen
    #                      from the pivot) of one the arm refused in this plan is asked after the
    #                      others (the sphere's neighbouring directions are 20-30 deg apart); 0 off
    #                      [deg]
    reach_max_queries: int = 24  # ours: reachability queries per plan, best candidates first;
    #                               the view sphere's best are often beyond the arm's reach [-]
    max_range_m: float = 0.6  # ours: the camera's useful range for the prediction [m]
    min_range_m: float = 0.1  # ours: nearer unknown space is not seen (and blocks the view) [m]
    target_radius_m: float = 0.06  # ours: target patch radius about the pivot [m]
    target_plane_tol_m: float = 0.015  # ours: target patch half-thickness about its plane [m]
    frontier_radius_m: float = 0.015  # ours: unknown space this near observed surface [m]
    surface_incidence_max_deg: float = 0.0  # ours: > 0: a ray's area is its footprint on the
    #                                nearest observed surface's plane, footprint / cos θ, θ clamped
    #                                to this (70 for start views far from the plant); 0 = the
    #                                footprint ⟂ the ray (docs/planner.md) [deg]
    shadow_depth_m: float = 0.04  # ours: depth of the unknown space behind a curtain [m]
    weight_target: float = 1.0  # ours: weight of the target leaf's expected area [-]
    weight_frontier: float = 1.0  # ours: weight of the plant's frontier area [-]
    coverage_views: bool = True  # ours: a coverage view when no region is left (loop) [-]
    coverage_candidates: bool = True  # ours: coverage candidates scored beside the regions' [-]
    coverage_candidates_from_move: int = 1  # ours: ... from this move on (0: the first too;
    #                                         1: the first move is the regions', the paper's) [-]
    coverage_when_refused: bool = True  # ours: a coverage view when every region's is refused
    # ours: the coverage view's moves: "sphere" = turns onto every direction of the upper view
    # sphere about the middle of the plant seen so far, at the distance that frames it; "ring" =
    # 10° / 45° turns about the ring of axes, as the regions' (docs/planner.md, "Coverage
    # view") [-]
    coverage_family: str = "sphere"
    sphere_tilts_deg: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0, 80.0)  # from sphere_up_world
    sphere_azimuths: int = 12  # directions per tilt (but 0°) of the view sphere [-]
    framing_percentile: float = 100.0  # ours: the plant's radius for the view sphere's distance
    #                          is this percentile of the occupied voxels' distances to its pivot:
    #                          100 = frame all the plant seen so far, up to the range clamp
    #                          (0.45 m, reached on dev plants; docs/planner.md) [-]
    sphere_up_world: tuple[float, float, float] = (0.0, 0.0, 1.0)  # the sphere's pole (world)
    frontier_prior: bool = False  # ours: frontier area times the volume's surface prior [-]
    ambiguity_move: str = "paper"  # ours: "paper": an ambiguity region gets the paper's move
    #                                (n × m̂, +score angle, start distance); "scored": every
    #                                candidate, as for occlusions (docs/planner.md)

    def __post_init__(self) -> None:
        _check(
            self.ambiguity_move in AMBIGUITY_MOVES,
            "nbv.ambiguity_move",
            self.ambiguity_move,
            f"one of {AMBIGUITY_MOVES}",
        )
        _check(self.strategy in STRATEGIES, "nbv.strategy", self.strategy, f"one of {STRATEGIES}")
        _check(
            self.coverage_family in COVERAGE_FAMILIES,
            "nbv.coverage_family",
            self.coverage_family,
            f"one of {COVERAGE_FAMILIES}",
        )
        object.__setattr__(self, "sphere_tilts_deg", tuple(float(a) for a in self.sphere_tilts_deg))
        _check(
            len(self.sphere_tilts_deg) >= 1 and all(0 <= a < 180 for a in self.sphere_tilts_deg),
            "nbv.sphere_tilts_deg",
            self.sphere_tilts_deg,
            "one or more tilts in [0, 180) deg",
        )
        _check(
            0.0 < self.framing_percentile <= 100.0,
            "nbv.framing_percentile",
            self.framing_percentile,
            "0 < percentile <= 100",
        )
        _check(
            self.coverage_candidates_from_move >= 0,
            "nbv.coverage_candidates_from_move",
            self.coverage_candidates_from_move,
            ">= 0",
        )
        _check(
            1 <= self.sphere_azimuths <= 72, "nbv.sphere_azimuths", self.sphere_azimuths, "1..72"
        )
        up = tuple(float(x) for x in self.sphere_up_world)
        object.__setattr__(self, "sphere_up_world", up)
        _check(
            len(up) == 3 and all(math.isfinite(x) for x in up) and math.hypot(*up) > 1e-6,
            "nbv.sphere_up_world",
            up,
            "a finite non-zero 3-vector",
        )
        object.__setattr__(self, "score_angles_deg", tuple(float(a) for a in self.score_angles_deg))
        _check(
            len(self.score_angles_deg) >= 1 and all(0 < a <= 90 for a in self.score_angles_deg),
            "nbv.score_angles_deg",
            self.score_angles_deg,
            "one or more angles in (0, 90] deg",
        )
        _check(
            0 <= self.score_ring_axes <= 32, "nbv.score_ring_axes", self.score_ring_axes, "0..32"
        )
        _check(4 <= self.score_rays <= 64, "nbv.score_rays", self.score_rays, "4..64")
        _check(
            4 <= self.score_coarse_rays <= 64,
            "nbv.score_coarse_rays",
            self.score_coarse_rays,
            "4..64",
        )
        _check(
            1 <= self.score_max_regions <= 32,
            "nbv.score_max_regions",
            self.score_max_regions,
            "1..32",
        )
        _check(0 <= self.score_refine <= 64, "nbv.score_refine", self.score_refine, "0..64")
        _check(self.clearance_m >= 0, "nbv.clearance_m", self.clearance_m, ">= 0 m")
        _check(
            0 <= self.refused_neighbour_deg < 180,
            "nbv.refused_neighbour_deg",
            self.refused_neighbour_deg,
            "in [0, 180) deg (0: off)",
        )
        _check(
            1 <= self.reach_max_queries <= 256,
            "nbv.reach_max_queries",
            self.reach_max_queries,
            "1..256",
        )
        _check(
            0 <= self.surface_incidence_max_deg < 90,
            "nbv.surface_incidence_max_deg",
            self.surface_incidence_max_deg,
            "in [0, 90) deg (0: off)",
        )
        _check(
            0 <= self.min_range_m < self.max_range_m,
            "nbv.min_range_m/max_range_m",
            (self.min_range_m, self.max_range_m),
            "0 <= min < max",
        )
        for name in (
            "target_radius_m",
            "target_plane_tol_m",
            "frontier_radius_m",
            "shadow_depth_m",
        ):
            v = getattr(self, name)
            _check(0 < v <= 0.5, f"nbv.{name}", v, "0 < d <= 0.5 m")
        for name in ("weight_target", "weight_frontier"):
            v = getattr(self, name)
            _check(v >= 0, f"nbv.{name}", v, ">= 0")
        _check(0 < self.angle_deg <= 90, "nbv.angle_deg", self.angle_deg, "0 < angle <= 90 deg")
        object.__setattr__(
            self, "fallback_angles_deg", tuple(float(a) for a in self.fallback_angles_deg)
        )
        for a in self.fallback_angles_deg:
            _check(0 < a <= 90, "nbv.fallback_angles_deg", a, "0 < angle <= 90 deg")
        _check(
            self.sign_rule in SIGN_RULES, "nbv.sign_rule", self.sign_rule, f"one of {SIGN_RULES}"
        )
        _check(
            self.axis_rule in AXIS_RULES, "nbv.axis_rule", self.axis_rule, f"one of {AXIS_RULES}"
        )
        _check(0 < self.degenerate_deg < 45, "nbv.degenerate_deg", self.degenerate_deg, "0..45 deg")
        wd = tuple(float(x) for x in self.working_distance_m)
        object.__setattr__(self, "working_distance_m", wd)
        _check(
            len(wd) == 2 and 0 < wd[0] <= wd[1] and math.isfinite(wd[1]),
            "nbv.working_distance_m",
            wd,
            "(min, max) with 0 < min <= max",
        )
        _check(
            self.min_plane_clearance_m >= 0,
            "nbv.min_plane_clearance_m",
            self.min_plane_clearance_m,
            ">= 0 m",
        )
        _check(self.priority in PRIORITIES, "nbv.priority", self.priority, f"one of {PRIORITIES}")
        _check(self.max_views >= 0, "nbv.max_views", self.max_views, ">= 0")
        _check(self.served_radius_m >= 0, "nbv.served_radius_m", self.served_radius_m, ">= 0 m")
        _check(
            self.max_serves_per_pivot >= 1,
            "nbv.max_serves_per_pivot",
            self.max_serves_per_pivot,
            ">= 1",
        )


@dataclass(frozen=True)
class FusionParams:
    """Leaves tracked across views (world frame) and their union of observed surface."""

    cell_m: float = 0.002  # side of the in-plane occupancy cells of a tracked leaf [m]
    match_angle_deg: float = (
        40.0  # max angle between a segment's and a track's normal [deg]; measured, docs/planner.md
    )
    match_dist_m: float = 0.01  # max distance of a segment's centroid to a track's plane [m]
    match_overlap: float = 0.2  # min share of a segment's cells on a track's cells [-]
    split_overlap: float = 0.15  # a track covered ≥ this share by each of two segments: split
    seen_enough_gain: float = 0.05  # relative area gain below which a leaf is seen enough [-]
    min_track_area_m2: float = 2e-5  # tracks smaller than this are not counted as leaves [m²]
    max_tracks: int = 200  # bound of the fused model (a plant has 10–60 leaves): beyond it the
    #                        weakest tracks are evicted (docs/planner.md) [-]
    # Two segments are one leaf when their surfaces continue into each other (docs/planner.md,
    # "Fusion"): they touch (points within contact spacings) and one smooth surface explains
    # the bands on both sides as well as one surface per side (F test at level alpha; 0 = off).
    continuity_alpha: float = 1e-3  # significance level of the continuity test [-]
    continuity_contact_spacings: float = 3.0  # touching: within this many point spacings [-]
    continuity_band_spacings: float = 8.0  # band each side of the boundary [point spacings]
    continuity_min_contact: int = 5  # fewer touching points: not adjacent [points]

    def __post_init__(self) -> None:
        _check(self.max_tracks >= 1, "fusion.max_tracks", self.max_tracks, ">= 1")
        _check(0 < self.cell_m < 0.05, "fusion.cell_m", self.cell_m, "0 < cell < 0.05 m")
        _check(
            0 < self.match_angle_deg < 90,
            "fusion.match_angle_deg",
            self.match_angle_deg,
            "0..90 deg",
        )
        _check(self.match_dist_m > 0, "fusion.match_dist_m", self.match_dist_m, "> 0 m")
        for name in ("match_overlap", "split_overlap", "seen_enough_gain", "continuity_alpha"):
            v = getattr(self, name)
            _check(0 <= v <= 1, f"fusion.{name}", v, "0..1")
        _check(
            self.min_track_area_m2 >= 0, "fusion.min_track_area_m2", self.min_track_area_m2, ">= 0"
        )


@dataclass(frozen=True)
class PlannerParams:
    """All planner parameters."""

    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    regions: RegionParams = field(default_factory=RegionParams)
    nbv: NBVParams = field(default_factory=NBVParams)
    fusion: FusionParams = field(default_factory=FusionParams)
    volume: VolumeParams = field(default_factory=VolumeParams)

    @classmethod
    def from_dict(cls, data: dict) -> PlannerParams:
        """Build from a nested dict ``{stage: {field: value}}``; unknown keys are errors."""
        if not isinstance(data, dict):
            raise PlannerConfigError(f"planner config must be a table, got {type(data).__name__}")
        stages = {f.name: f.type for f in dataclasses.fields(cls)}
        kwargs = {}
        for stage, values in data.items():
            if stage not in stages:
                raise PlannerConfigError(
                    f"unknown planner config table {stage!r}: expected one of {sorted(stages)}"
                )
            stage_cls = type(getattr(cls(), stage))
            names = {f.name for f in dataclasses.fields(stage_cls)}
            if not isinstance(values, dict):
                raise PlannerConfigError(f"config table {stage!r} must be a table")
            unknown = set(values) - names
            if unknown:
                raise PlannerConfigError(
                    f"unknown keys {sorted(unknown)} in [{stage}]: expected some of {sorted(names)}"
                )
            try:
                kwargs[stage] = stage_cls(**values)
            except TypeError as exc:
                raise PlannerConfigError(f"bad value in [{stage}]: {exc}") from exc
        return cls(**kwargs)

    @classmethod
    def load(cls, path: str | Path) -> PlannerParams:
        """Load from a ``.toml`` or ``.json`` file (a ``[planner]`` table is also accepted)."""
        try:
            data = read_table_file(path, "planner config")
        except ConfigError as exc:
            raise PlannerConfigError(str(exc)) from None
        if "planner" in data and isinstance(data["planner"], dict):
            data = data["planner"]
        data = {
            k: v
            for k, v in data.items()
            if k in ("segmentation", "regions", "nbv", "fusion", "volume")
        }
        return cls.from_dict(data)

    def with_overrides(self, overrides: dict[str, Any]) -> PlannerParams:
        """A copy with ``{"stage.field": value}`` replaced (values already typed)."""
        current = self.to_dict()
        for key, value in overrides.items():
            stage, _, name = key.partition(".")
            if stage not in current or name not in current[stage]:
                raise PlannerConfigError(f"unknown planner parameter {key!r}")
            current[stage][name] = value
        return PlannerParams.from_dict(current)

    def to_dict(self) -> dict:
        """Nested plain dict (JSON-serialisable)."""
        out = {}
        for f in dataclasses.fields(self):
            stage = getattr(self, f.name)
            out[f.name] = {
                g.name: (list(v) if isinstance(v := getattr(stage, g.name), tuple) else v)
                for g in dataclasses.fields(stage)
            }
        return out
