"""Named and random scenes: ``plant``, ``occlusion``, ``ambiguity``, ``single_leaf``, ``random``,
``tray``.

Every generator is a pure function of ``(seed, params)``: ``make_scene(kind, seed)`` gives the same
scene bit for bit on every call. Seed 0 of ``occlusion``/``ambiguity``/``single_leaf`` is the
canonical hand-set scene; other seeds vary sizes, step, overlap, tilts, bending and the view
within ranges that keep the situation the scene is named after (tested over many seeds).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from plantnbv.common.geometry import look_at
from plantnbv.edge.sim import mesh as leafmesh
from plantnbv.edge.sim.errors import SceneError
from plantnbv.edge.sim.scene import LeafSpec, PlantSpec, Scene

#: Pot centre of single-plant scenes (world, on the table) [m].
POT_CENTER = (0.55, 0.0, 0.0)
#: Tray of 2 × 3 pots [m].
TRAY_X = (0.45, 0.65)
TRAY_Y = (-0.2, 0.0, 0.2)
#: Nearest a start view may come to any leaf [m] (min range 0.15 m + margin).
MIN_CLEARANCE_M = 0.16

#: Sub-families of the ``ambiguity`` kind (see :func:`_two_leaf_scene`).
AMBIGUITY_FAMILIES = ("offset", "stacked")
#: Share of ambiguity seeds (≥ 1) drawn as ``stacked`` pairs when ``family`` is not given.
STACKED_SHARE = 0.3

_DEG = math.pi / 180.0


def _u(rng: np.random.Generator | None, lo: float, hi: float, canonical: float) -> float:
    """A uniform draw in [lo, hi], or the canonical value when ``rng`` is None (seed 0)."""
    return canonical if rng is None else float(rng.uniform(lo, hi))


def _view_up(tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """Unit vector from the ROI towards the camera: ``tilt`` from vertical; azimuth 0 puts the
    camera on the −x side (towards the arm base)."""
    return np.array(
        [
            -math.sin(tilt_rad) * math.cos(azimuth_rad),
            -math.sin(tilt_rad) * math.sin(azimuth_rad),
            math.cos(tilt_rad),
        ]
    )


def _leaf_vertices(leaves: list[LeafSpec]) -> np.ndarray:
    return np.concatenate([leafmesh.leaf_mesh(leaf, 12, 6)[0] for leaf in leaves])


def start_pose(
    roi: np.ndarray, up: np.ndarray, distance_m: float, leaves: list[LeafSpec]
) -> np.ndarray:
    """``T_world_camera`` looking at ``roi`` from ``distance_m`` along ``up``, pushed back along
    the same line until every leaf is at least :data:`MIN_CLEARANCE_M` away."""
    roi = np.asarray(roi, float)
    verts = _leaf_vertices(leaves)
    d = float(distance_m)
    for _ in range(200):
        eye = roi + d * up
        if np.min(np.linalg.norm(verts - eye, axis=1)) >= MIN_CLEARANCE_M:
            break
        d += 0.005
    eye = roi + d * up
    return look_at(eye, roi, up_world=(0.0, 0.0, 1.0) if abs(up[2]) < 0.999 else (1.0, 0.0, 0.0))


def leaf_box(leaves: list[LeafSpec], floor_z: float, margin_m: float = 0.01) -> np.ndarray:
    """Bounding box [min; max] of the blades, with a margin, not reaching below ``floor_z``."""
    v = _leaf_vertices(leaves)
    box = np.stack([v.min(0) - margin_m, v.max(0) + margin_m])
    box[0, 2] = max(box[0, 2], floor_z)
    return box


def _blade_base(center: np.ndarray, yaw: float, pitch: float, length: float) -> np.ndarray:
    m = np.array(
        [math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)]
    )
    return center - 0.5 * length * m


# ---------------------------------------------------------------------- two-leaf scenes
def ambiguity_family(seed: int, family: str | None = None) -> str:
    """The sub-family of ``make_scene("ambiguity", seed)``: ``family`` if given, else ``offset``
    for seed 0 and, for other seeds, ``stacked`` with probability :data:`STACKED_SHARE` (a
    stream of its own, so the offset seeds are the scenes they always were)."""
    if family is not None:
        return family
    if seed == 0:
        return "offset"
    pick = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    return "stacked" if pick.random() < STACKED_SHARE else "offset"


def _two_leaf_scene(kind: str, seed: int, params: dict[str, Any]) -> Scene:
    """The occlusion (Fig. 6) and ambiguity (Fig. 7) situations of the paper.

    Leaf 2 (lower, "B") is placed first; leaf 1 (upper, "A") is placed so that its shadow along
    the start view's direction covers a share ``cover`` of B's width. For ``occlusion`` A lies a
    step of several cm above B (both nearly horizontal, tilts independent); for ``ambiguity`` A is
    parallel to B, ``gap_m`` (1–2.5 cm) away along the common normal.

    Ambiguity ``family="stacked"`` (a share :data:`STACKED_SHARE` of the seeds ≥ 1 by default,
    drawn from a stream of its own so the other seeds are unchanged): A's normal is turned
    0–2.8° from B's, the pair is 1–2 cm apart along the normal, both blades are tilted 10–20°
    to the start view's optical axis and A hides 45–80 % of B's width.
    """
    rng = (
        None
        if seed == 0
        else np.random.default_rng(
            np.random.SeedSequence([seed, 17 if kind == "occlusion" else 23])
        )
    )
    occl = kind == "occlusion"
    family = params.get("family") or ("offset" if occl else ambiguity_family(seed))
    if family not in AMBIGUITY_FAMILIES or (occl and family != "offset"):
        raise SceneError(f"family={family!r}: expected one of {AMBIGUITY_FAMILIES} (ambiguity)")
    stacked = family == "stacked"
    pot = np.array(POT_CENTER)
    yaw = _u(rng, -math.pi, math.pi, math.pi / 2)  # both blades point this way
    tilt = params.get("tilt_deg", _u(rng, 0.0, 25.0, 15.0)) * _DEG
    view_az = _u(rng, -math.pi, math.pi, 0.0)
    up = _view_up(tilt, view_az)
    L_B = _u(rng, 0.05, 0.075, 0.065)
    W_B = L_B * _u(rng, 0.5, 0.7, 0.6)
    L_A = L_B * _u(rng, 0.9, 1.2, 1.05)
    W_A = L_A * _u(rng, 0.5, 0.7, 0.6)
    z_B = _u(rng, 0.11, 0.15, 0.13)
    cover = params.get("cover", _u(rng, 0.35, 0.6, 0.5))
    shape_B = "ovate" if rng is None or rng.random() < 0.6 else "elliptic"
    shape_A = "ovate" if rng is None or rng.random() < 0.6 else "elliptic"
    droop = (_u(rng, 0.0, 6.0, 3.0), _u(rng, 0.0, 6.0, 2.0))
    curl = (_u(rng, 0.0, 8.0, 4.0), _u(rng, 0.0, 8.0, 3.0))
    m = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    w = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    pitch_B = _u(rng, -5.0, 15.0, 5.0) * _DEG
    roll_B = _u(rng, -10.0, 10.0, 0.0) * _DEG
    if occl:
        pitch_A = _u(rng, -5.0, 15.0, 8.0) * _DEG
        roll_A = _u(rng, -10.0, 10.0, 4.0) * _DEG
        sep = params.get("step_m", _u(rng, 0.03, 0.07, 0.05))
    else:  # parallel blades with the same (mild) bending: one plane fits both
        pitch_A, roll_A = pitch_B, roll_B
        droop = (droop[1] / 2.0, droop[1] / 2.0)
        curl = (curl[1] / 2.0, curl[1] / 2.0)
        sep = params.get("gap_m", _u(rng, 0.01, 0.025, 0.015))
    if stacked:
        srng = rng if rng is not None else np.random.default_rng(np.random.SeedSequence([0, 29]))
        sep = params.get("gap_m", float(srng.uniform(0.01, 0.02)))
        if "cover" not in params:
            cover = float(srng.uniform(0.45, 0.8))
        dn, chi = srng.uniform(0.0, 2.8) * _DEG, srng.uniform(-math.pi, math.pi)
        pitch_A, roll_A = pitch_B + dn * math.cos(chi), roll_B + dn * math.sin(chi)
        n_B = leafmesh.leaf_rotation(yaw, pitch_B, roll_B)[:, 2]
        beta = params.get("tilt_deg", float(srng.uniform(10.0, 20.0))) * _DEG
        psi = srng.uniform(-math.pi, math.pi)
        e1 = np.cross(n_B, [0.0, 0.0, 1.0]) if abs(n_B[2]) < 0.999 else np.array([1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n_B, e1)
        up = math.cos(beta) * n_B + math.sin(beta) * (math.cos(psi) * e1 + math.sin(psi) * e2)
        if up[2] < math.cos(32.0 * _DEG):  # the other side: a view the arm reaches
            up = math.cos(beta) * n_B - math.sin(beta) * (math.cos(psi) * e1 + math.sin(psi) * e2)
    if not (0.0 < cover < 1.0):
        raise SceneError(f"cover={cover!r}: expected a share in (0, 1)")
    C_B = pot + (0.015 + 0.5 * L_B) * m + np.array([0.0, 0.0, z_B])
    o = 0.5 * W_A + 0.5 * W_B - cover * W_B  # across-width offset of A's shadow from B's centre
    if occl:
        C_A = C_B + o * w + (sep / up[2]) * up
    else:
        R = leafmesh.leaf_rotation(yaw, pitch_B, roll_B)
        n, w_leaf = R[:, 2], R[:, 1]
        C_A = C_B + o * w_leaf + (sep / float(up @ n)) * up
        w = w_leaf
    z_A_attach = C_A[2] - 0.012
    z_B_attach = z_B - 0.012
    base_A = _blade_base(C_A, yaw, pitch_A, L_A)
    base_B = _blade_base(C_B, yaw, pitch_B, L_B)
    leaf_A = LeafSpec(
        id=1, plant_index=0, base_world=base_A, yaw_rad=yaw, pitch_rad=pitch_A, roll_rad=roll_A,
        length_m=L_A, width_m=W_A, shape=shape_A, droop_per_m=droop[0], curl_per_m=curl[0],
        albedo=0.55, petiole_from_world=(pot[0], pot[1], z_A_attach),
    )  # fmt: skip
    leaf_B = LeafSpec(
        id=2, plant_index=0, base_world=base_B, yaw_rad=yaw, pitch_rad=pitch_B, roll_rad=roll_B,
        length_m=L_B, width_m=W_B, shape=shape_B, droop_per_m=droop[1], curl_per_m=curl[1],
        albedo=0.55, petiole_from_world=(pot[0], pot[1], z_B_attach),
    )  # fmt: skip
    leaves = [leaf_A, leaf_B]
    roi = C_A - 0.5 * W_A * w  # on A's edge facing B's visible part
    if not occl:
        roi = roi - 0.5 * sep * (up / float(up @ n))
    distance = params.get("distance_m", _u(rng, 0.165, 0.19, 0.17))
    T = start_pose(roi, up, distance, leaves)
    plant = PlantSpec(
        index=0,
        pot_center_world=tuple(pot),
        roi_world=tuple(roi),
        start_pose_world_camera=T,
        box_world=leaf_box(leaves, floor_z=pot[2] + 0.08 + 0.005),
        leaf_ids=(1, 2),
        stem_top_world=(pot[0], pot[1], max(z_A_attach, z_B_attach) + 0.004),
        target_leaf_id=2,
        merged_leaf_ids=None if occl else (1, 2),
    )
    return Scene(
        name=kind, seed=seed, leaves=(leaf_A, leaf_B), plants=(plant,),
        generator={"kind": kind, "params": dict(params)},
    )  # fmt: skip


def _occlusion(seed: int, **params: Any) -> Scene:
    _check_params("occlusion", params, {"step_m", "cover", "tilt_deg", "distance_m"})
    return _two_leaf_scene("occlusion", seed, params)


def _ambiguity(seed: int, **params: Any) -> Scene:
    _check_params("ambiguity", params, {"gap_m", "cover", "tilt_deg", "distance_m", "family"})
    return _two_leaf_scene("ambiguity", seed, params)


def _single_leaf(seed: int, **params: Any) -> Scene:
    """One flat frontal leaf 15 cm above the table (no pot): only outline jump edges."""
    _check_params("single_leaf", params, {"height_m", "distance_m", "length_m"})
    rng = None if seed == 0 else np.random.default_rng(np.random.SeedSequence([seed, 31]))
    pot = np.array(POT_CENTER)
    L = params.get("length_m", _u(rng, 0.05, 0.075, 0.065))
    W = L * _u(rng, 0.5, 0.7, 0.6)
    yaw = _u(rng, -math.pi, math.pi, math.pi / 2)
    z = params.get("height_m", _u(rng, 0.13, 0.17, 0.15))
    center = pot + np.array([0.0, 0.0, z])
    base = _blade_base(center, yaw, 0.0, L)
    leaf = LeafSpec(
        id=1, plant_index=0, base_world=base, yaw_rad=yaw, pitch_rad=0.0, length_m=L, width_m=W,
        shape="elliptic", albedo=0.55,
    )  # fmt: skip
    T = start_pose(center, np.array([0.0, 0.0, 1.0]), params.get("distance_m", 0.18), [leaf])
    plant = PlantSpec(
        index=0, pot_center_world=tuple(pot), roi_world=tuple(center), start_pose_world_camera=T,
        box_world=leaf_box([leaf], floor_z=0.02), leaf_ids=(1,),
        stem_top_world=(center[0], center[1], z - 0.002), stem_radius_m=0.002, has_pot=False,
    )  # fmt: skip
    return Scene(
        name="single_leaf", seed=seed, leaves=(leaf,), plants=(plant,),
        generator={"kind": "single_leaf", "params": dict(params)},
    )  # fmt: skip


# ---------------------------------------------------------------------- random plants
def random_plant(
    rng: np.random.Generator,
    plant_index: int,
    pot_center: tuple[float, float, float],
    n_leaves: int,
    first_leaf_id: int,
    max_reach_m: float = 0.11,
) -> tuple[list[LeafSpec], PlantSpec]:
    """A seeded random plant: phyllotaxis (golden angle), size falling with height, tilts rising
    with height, droop and curl, petioles from a central stem."""
    if not (1 <= n_leaves <= 80):
        raise SceneError(f"n_leaves={n_leaves!r}: expected 1..80 (10–50 typical)")
    pot = np.asarray(pot_center, float)
    soil_z = pot[2] + 0.07
    z_lo, z_hi = soil_z + 0.03, soil_z + rng.uniform(0.17, 0.20)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    yaw0 = rng.uniform(-math.pi, math.pi)
    leaves = []
    for k in range(n_leaves):
        f = k / max(n_leaves - 1, 1)
        z_att = z_lo + (z_hi - z_lo) * f**0.85
        yaw = yaw0 + k * golden + rng.normal(0.0, 6.0 * _DEG)
        L = float(np.clip(0.065 - 0.03 * f + rng.normal(0.0, 0.006), 0.025, 0.075))
        W = L * rng.uniform(0.45, 0.7)
        pet = rng.uniform(0.008, 0.025)
        reach = pet + L
        if reach > max_reach_m:  # keep the plant inside its share of the tray
            L *= (max_reach_m - pet) / L
            W = min(W, 0.7 * L)
        rise = rng.uniform(15.0, 40.0) * _DEG
        d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        att = np.array([pot[0], pot[1], z_att])
        base = att + pet * (math.cos(rise) * d + np.array([0.0, 0.0, math.sin(rise)]))
        pitch = (rng.uniform(-8.0, 12.0) + 35.0 * f) * _DEG
        leaves.append(
            LeafSpec(
                id=first_leaf_id + k,
                plant_index=plant_index,
                base_world=tuple(base),
                yaw_rad=float(yaw),
                pitch_rad=float(pitch),
                roll_rad=float(rng.uniform(-12.0, 12.0) * _DEG),
                length_m=float(L),
                width_m=float(W),
                shape=str(rng.choice(["ovate", "elliptic", "ovate", "lanceolate"])),
                droop_per_m=float(rng.uniform(0.0, 12.0)),
                curl_per_m=float(rng.uniform(-4.0, 14.0)),
                albedo=float(rng.uniform(0.45, 0.65)),
                petiole_from_world=tuple(att),
            )
        )
    centers = np.array([np.mean(leafmesh.leaf_mesh(lf, 6, 3)[0], axis=0) for lf in leaves])
    roi = np.array([pot[0], pot[1], float(np.quantile(centers[:, 2], 0.8))])
    up = _view_up(rng.uniform(5.0, 20.0) * _DEG, rng.uniform(-0.5, 0.5))
    T = start_pose(roi, up, 0.18, leaves)
    plant = PlantSpec(
        index=plant_index,
        pot_center_world=tuple(pot),
        roi_world=tuple(roi),
        start_pose_world_camera=T,
        box_world=leaf_box(leaves, floor_z=pot[2] + 0.085),
        leaf_ids=tuple(lf.id for lf in leaves),
        stem_top_world=(pot[0], pot[1], z_hi + 0.004),
    )
    return leaves, plant


def _random(seed: int, **params: Any) -> Scene:
    _check_params("random", params, {"n_leaves"})
    rng = np.random.default_rng(np.random.SeedSequence([seed, 41]))
    n = int(params.get("n_leaves", 20))
    leaves, plant = random_plant(rng, 0, POT_CENTER, n, 1)
    return Scene(
        name="random", seed=seed, leaves=tuple(leaves), plants=(plant,),
        generator={"kind": "random", "params": dict(params)},
    )  # fmt: skip


def _tray(seed: int, **params: Any) -> Scene:
    """2 × 3 pots at x ∈ {0.45, 0.65}, y ∈ {−0.2, 0, 0.2}, each a random plant."""
    _check_params("tray", params, {"n_leaves_min", "n_leaves_max"})
    lo, hi = int(params.get("n_leaves_min", 10)), int(params.get("n_leaves_max", 16))
    if not (1 <= lo <= hi):
        raise SceneError(f"n_leaves_min={lo}, n_leaves_max={hi}: expected 1 <= min <= max")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 53]))
    leaves, plants = [], []
    next_id = 1
    for i, (x, y) in enumerate((x, y) for x in TRAY_X for y in TRAY_Y):
        n = int(rng.integers(lo, hi + 1))
        lv, p = random_plant(rng, i, (x, y, 0.0), n, next_id, max_reach_m=0.085)
        next_id += n
        leaves += lv
        plants.append(p)
    return Scene(
        name="tray", seed=seed, leaves=tuple(leaves), plants=tuple(plants),
        generator={"kind": "tray", "params": dict(params)},
    )  # fmt: skip


def _check_params(kind: str, params: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(params) - allowed
    if unknown:
        raise SceneError(f"scene {kind!r}: unknown parameter(s) {sorted(unknown)}; "
                         f"expected some of {sorted(allowed)}")  # fmt: skip


def _plant(seed: int, **params: Any) -> Scene:
    from plantnbv.edge.sim.plant import make_plant

    return make_plant(seed, **params)


SCENES: dict[str, Callable[..., Scene]] = {
    "plant": _plant,
    "occlusion": _occlusion,
    "ambiguity": _ambiguity,
    "single_leaf": _single_leaf,
    "random": _random,
    "tray": _tray,
}


def make_scene(kind: str, seed: int = 0, **params: Any) -> Scene:
    """Generate a named scene.

    Args:
        kind: ``plant`` | ``occlusion`` | ``ambiguity`` | ``single_leaf`` | ``random`` |
            ``tray``.
        seed: 0 is the canonical scene of a named kind; any other int a valid variant.
        **params: per kind — occlusion: ``step_m, cover, tilt_deg, distance_m``; ambiguity:
            ``gap_m, cover, tilt_deg, distance_m, family`` (``offset`` | ``stacked``; default
            drawn per seed); single_leaf: ``height_m, distance_m,
            length_m``; random: ``n_leaves``; tray: ``n_leaves_min, n_leaves_max``; plant:
            ``n_leaves`` or ``n_leaves_min, n_leaves_max``, ``leaf_type, distance_m, tilt_deg``
            (see :func:`plantnbv.edge.sim.plant.make_plant`).

    Raises:
        SceneError: unknown kind or parameter, or a bad value.
    """
    if kind not in SCENES:
        raise SceneError(f"unknown scene {kind!r}; expected one of {sorted(SCENES)}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise SceneError(f"seed={seed!r}: expected an int >= 0")
    return SCENES[kind](int(seed), **params)
