"""The ``plant`` scene kind: a potted plant with a dense canopy of curved leaves.

One pot on the table, a main stem and 10–60 leaves on petioles. Each plant draws a leaf type
(ovate, lanceolate, lobed, compound, or a mix of them); every leaf is bent along its midrib
(droop), cupped across it (curl), tilted and rolled (a share of them standing up steeply, so
that the start view sees them nearly edge-on), with its own NIR albedo. Leaves are placed
by golden-angle phyllotaxis up the stem with long petioles, so that the canopy is dense: leaves
overlap and hide each other from above. A new leaf is re-drawn (up to a few times) when it would
pass within a few millimetres of a leaf already placed, so blades rarely cut through each other.

The start view looks at a leaf of the upper canopy from the paper's working distance
(0.18–0.25 m), tilted at most 30° from the vertical towards the arm's side (poses the WAM
reaches; tested with the arm bridge's IK), and keeps every leaf beyond the camera's minimum range.
The plant's ``target_leaf_id`` is a leaf that the start view sees only in part: mostly inside the
image but partly hidden by leaves in front of it (ray cast on a coarse sample grid).

What counts as plant surface for coverage: the leaf blades (every leaf's fixed surface samples of
:meth:`plantnbv.edge.sim.renderer.Renderer.leaf_samples`); the stem, petioles, rachises, pot and
soil are rendered but are not leaf surface.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from plantnbv.common.geometry import look_at, project
from plantnbv.edge.sim import mesh as leafmesh
from plantnbv.edge.sim.errors import SceneError
from plantnbv.edge.sim.scene import LeafSpec, PlantSpec, Scene

#: Leaf types a plant draws from ("mixed" = each leaf its own of the four shapes).
PLANT_LEAF_TYPES = ("ovate", "lanceolate", "lobed", "compound", "mixed")
#: Working distance of the start view from its region of interest [m] (the paper's 0.18–0.25 m).
WORKING_DISTANCE_M = (0.18, 0.25)
#: Nearest leaf allowed to the start view's camera [m] (minimum range 0.15 m + margin).
START_CLEARANCE_M = 0.16
#: Most a start view tilts from the vertical [deg] (beyond ~40° some views leave the WAM's reach).
MAX_VIEW_TILT_DEG = 30.0
#: Share of leaves that stand up steeply (60–85° from horizontal), mostly seen edge-on.
UPRIGHT_SHARE = 0.15

_DEG = math.pi / 180.0
_POT = (0.55, 0.0, 0.0)
_MIN_GAP_M = 0.005  # a new leaf's coarse vertices keep this far from earlier leaves
_PLANT_PARAMS = {
    "n_leaves",
    "n_leaves_min",
    "n_leaves_max",
    "leaf_type",
    "distance_m",
    "tilt_deg",
    "scale",
}


def leaf_type_of(leaves) -> str:
    """The leaf type of a plant from its leaves: their one shape, or ``"mixed"``.

    A ``plant`` scene draws its leaf type but does not store it (the scene file stores the
    generator's parameters only, and passing the drawn type back would change the random
    stream); the leaves' shapes give it back. A ``mixed`` plant whose 10 or more leaves all
    drew one shape (odds ~4⁻⁹) reads as that shape, which is what it is.

    Args:
        leaves: the plant's :class:`LeafSpec` (any iterable with ``shape``).

    Returns:
        one of :data:`PLANT_LEAF_TYPES`, or ``""`` for no leaves.
    """
    shapes = {leaf.shape for leaf in leaves}
    if not shapes:
        return ""
    return shapes.pop() if len(shapes) == 1 else "mixed"


def _shape_of(rng: np.random.Generator, leaf_type: str) -> str:
    if leaf_type != "mixed":
        return leaf_type
    return str(rng.choice(["ovate", "lanceolate", "lobed", "compound"]))


def _leaf_dims(
    rng: np.random.Generator, shape: str, f: float, size: float = 1.0
) -> tuple[float, float, dict]:
    """Length, width and shape extras of a leaf at relative height ``f`` (0 low, 1 top), the
    drawn sizes times ``size``."""
    scale = (1.0 - 0.35 * f) * size  # lower leaves are larger
    extra: dict[str, Any] = {}
    if shape == "lanceolate":
        L = rng.uniform(0.07, 0.12) * scale
        W = L * rng.uniform(0.22, 0.35)
    elif shape == "lobed":
        L = rng.uniform(0.06, 0.10) * scale
        W = L * rng.uniform(0.65, 0.9)
        extra["lobes"] = int(rng.integers(2, 5))
    elif shape == "compound":
        L = rng.uniform(0.08, 0.14) * scale
        W = L * rng.uniform(0.6, 0.85)
        extra["leaflet_pairs"] = int(rng.integers(1, 4))
    else:  # ovate
        L = rng.uniform(0.055, 0.10) * scale
        W = L * rng.uniform(0.5, 0.75)
    return float(L), float(W), extra


def _coarse(leaf: LeafSpec) -> np.ndarray:
    return leafmesh.leaf_mesh(leaf, 14, 7)[0]


def _draw_leaf(
    rng: np.random.Generator,
    leaf_id: int,
    k: int,
    n: int,
    stem: tuple[np.ndarray, float, float],
    yaw0: float,
    leaf_type: str,
    size: float = 1.0,
) -> LeafSpec:
    base, z_lo, z_hi = stem
    golden = math.pi * (3.0 - math.sqrt(5.0))
    f = k / max(n - 1, 1)
    z_att = z_lo + (z_hi - z_lo) * f**0.9 + rng.normal(0.0, 0.004)
    yaw = yaw0 + k * golden + rng.normal(0.0, 10.0 * _DEG)
    shape = _shape_of(rng, leaf_type)
    L, W, extra = _leaf_dims(rng, shape, f, size)
    # Lower leaves sit on longer, flatter petioles: a wide, layered canopy.
    pet = rng.uniform(0.02, 0.07) * (1.0 - 0.5 * f) * size
    rise = rng.uniform(20.0, 55.0) * _DEG
    d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    att = np.array([base[0], base[1], z_att])
    blade_base = att + pet * (math.cos(rise) * d + np.array([0.0, 0.0, math.sin(rise)]))
    pitch = (rng.uniform(-25.0, 20.0) + 25.0 * f) * _DEG
    if rng.random() < UPRIGHT_SHARE:  # some leaves stand up steeply: seen edge-on from above
        pitch = rng.uniform(60.0, 85.0) * _DEG
    droop = rng.uniform(0.3, 1.1) / L  # bent: the midrib turns by ~17–60°
    # Cupped (edges turned up by ~10–50°) or, less often, arched (edges down).
    curl = (1.0 if rng.random() < 0.8 else -1.0) * rng.uniform(0.2, 0.9) / (0.5 * W)
    return LeafSpec(
        id=leaf_id,
        plant_index=0,
        base_world=tuple(blade_base),
        yaw_rad=float(yaw),
        pitch_rad=float(pitch),
        roll_rad=float(rng.uniform(-25.0, 25.0) * _DEG),
        length_m=L,
        width_m=W,
        shape=shape,
        droop_per_m=float(droop),
        curl_per_m=float(curl),
        albedo=float(rng.uniform(0.35, 0.75)),
        petiole_from_world=tuple(att),
        **extra,
    )


def _too_close(cv: np.ndarray, placed: list[np.ndarray]) -> bool:
    """Whether points ``cv`` come within the minimum gap of any placed leaf's points."""
    lo, hi = cv.min(0) - _MIN_GAP_M, cv.max(0) + _MIN_GAP_M
    for pv in placed:
        if np.any(pv.max(0) < lo) or np.any(pv.min(0) > hi):
            continue  # boxes apart
        near = pv[np.all((pv >= lo) & (pv <= hi), axis=1)]
        if len(near) == 0:
            continue
        d2 = ((cv[:, None, :] - near[None, :, :]) ** 2).sum(-1)
        if d2.min() < _MIN_GAP_M**2:
            return True
    return False


def _view_dir(tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """Unit vector from the ROI to the camera, ``tilt`` from vertical; azimuth 0 = towards −x
    (the arm's side)."""
    st = math.sin(tilt_rad)
    return np.array([-st * math.cos(azimuth_rad), -st * math.sin(azimuth_rad), math.cos(tilt_rad)])


def _start_view(
    rng: np.random.Generator,
    leaves: list[LeafSpec],
    coarse: list[np.ndarray],
    params: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray]:
    """(ROI, T_world_camera): a view of an upper-canopy leaf at the working distance."""
    verts = np.concatenate(coarse)
    centres = np.array([c.mean(axis=0) for c in coarse])
    order = np.argsort(-centres[:, 2])
    upper = order[: max(3, len(order) // 3)]
    best = None
    for _ in range(60):
        i = int(upper[rng.integers(len(upper))])
        roi = centres[i]
        tilt = params.get("tilt_deg", rng.uniform(5.0, MAX_VIEW_TILT_DEG)) * _DEG
        az = rng.uniform(-80.0, 80.0) * _DEG
        d = params.get("distance_m", rng.uniform(*WORKING_DISTANCE_M))
        up = _view_dir(tilt, az)
        eye = roi + d * up
        clearance = float(np.min(np.linalg.norm(verts - eye, axis=1)))
        if best is None or clearance > best[0]:
            best = (clearance, roi, eye, up)
        if clearance >= START_CLEARANCE_M:
            break
    _, roi, eye, _ = best
    return roi, look_at(eye, roi, up_world=(0.0, 0.0, 1.0))


def _target_leaf(leaves: list[LeafSpec], T: np.ndarray, tris_scene) -> int | None:
    """A leaf mostly inside the start view's image and partly hidden (ray cast at 3 mm)."""
    import open3d as o3d

    from plantnbv.edge.sim.camera_model import CameraModel

    cam = CameraModel.camcube3()
    verts, tris = tris_scene
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32))
    )
    R, o = T[:3, :3], T[:3, 3]
    best, best_score = None, 0.0
    for leaf in leaves:
        pts = leafmesh.leaf_samples(leaf, 0.003)
        pc = (pts - o) @ R
        front = pc[:, 2] > 0.05
        uv = project(np.where(front[:, None], pc, [0.0, 0.0, 1.0]), cam.K, cam.distortion_coeffs)
        inside = front & (uv[:, 0] > 5) & (uv[:, 0] < cam.width - 6)
        inside &= (uv[:, 1] > 5) & (uv[:, 1] < cam.height - 6)
        if inside.mean() < 0.8:
            continue
        dist = np.linalg.norm(pts - o, axis=1)
        dirs = (pts - o) / dist[:, None]
        rays = np.concatenate([np.broadcast_to(o, dirs.shape), dirs], 1).astype(np.float32)
        t_hit = rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        seen = float(np.mean(t_hit >= dist - 1e-3))
        if not (0.2 <= seen <= 0.75):
            continue
        score = (1.0 - seen) * len(pts)  # hidden area (in samples of 9 mm²)
        if score > best_score:
            best, best_score = leaf.id, score
    return best


def make_plant(seed: int, **params: Any) -> Scene:
    """The seeded ``plant`` scene.

    Args:
        seed: any int >= 0; the scene is a pure function of the seed and the parameters.
        **params: ``n_leaves`` (exact count) or ``n_leaves_min``/``n_leaves_max`` (the seeded
            range, default 10–60); ``leaf_type`` (one of :data:`PLANT_LEAF_TYPES`, default drawn);
            ``distance_m`` (start view to ROI, default drawn in 0.18–0.25 m); ``tilt_deg``
            (start view from vertical, default drawn in 5–30°); ``scale`` (the plant's leaves,
            petioles and stem height times this, default 1: a larger plant, of which a view at
            the working distance sees a part only).

    Raises:
        SceneError: unknown parameter or a bad value.
    """
    unknown = set(params) - _PLANT_PARAMS
    if unknown:
        raise SceneError(
            f"scene 'plant': unknown parameter(s) {sorted(unknown)}; "
            f"expected some of {sorted(_PLANT_PARAMS)}"
        )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 61]))
    lo, hi = int(params.get("n_leaves_min", 10)), int(params.get("n_leaves_max", 60))
    if not (1 <= lo <= hi <= 80):
        raise SceneError(f"n_leaves_min={lo}, n_leaves_max={hi}: expected 1 <= min <= max <= 80")
    n = int(params["n_leaves"]) if "n_leaves" in params else int(rng.integers(lo, hi + 1))
    if not (1 <= n <= 80):
        raise SceneError(f"n_leaves={n}: expected 1..80")
    leaf_type = params.get("leaf_type") or str(rng.choice(PLANT_LEAF_TYPES))
    if leaf_type not in PLANT_LEAF_TYPES:
        raise SceneError(f"leaf_type={leaf_type!r}: expected one of {PLANT_LEAF_TYPES}")
    d = params.get("distance_m")
    if d is not None and not (0.15 < float(d) < 0.6):
        raise SceneError(f"distance_m={d!r}: expected 0.15 < distance < 0.6 m")
    t = params.get("tilt_deg")
    if t is not None and not (0.0 <= float(t) <= 60.0):
        raise SceneError(f"tilt_deg={t!r}: expected 0..60 degrees")

    size = float(params.get("scale", 1.0))
    if not (0.5 <= size <= 3.0):
        raise SceneError(f"scale={size!r}: expected 0.5..3")

    pot = np.array(_POT)
    pot_h, r_top, r_bot = 0.09, 0.07, 0.05
    soil_z = pot[2] + pot_h - 0.01
    rim_z = pot[2] + pot_h
    z_lo = soil_z + rng.uniform(0.04, 0.06) * size
    z_hi = soil_z + rng.uniform(0.16, 0.26) * size
    stem = (pot, z_lo, z_hi)
    yaw0 = rng.uniform(-math.pi, math.pi)
    leaves: list[LeafSpec] = []
    coarse: list[np.ndarray] = []
    for k in range(n):
        leaf = None
        for _ in range(6):
            cand = _draw_leaf(rng, k + 1, k, n, stem, yaw0, leaf_type, size)
            cv = _coarse(cand)
            if cv[:, 2].min() < rim_z + 0.008:
                continue  # would hang below the pot rim (out of the plant's box)
            if _too_close(cv, coarse):
                continue
            leaf = cand
            break
        if leaf is None:  # keep the count: the last draw
            leaf = cand
        leaves.append(leaf)
        coarse.append(cv)

    roi, T = _start_view(rng, leaves, coarse, params)
    allv = np.concatenate(coarse)
    box = np.stack([allv.min(0) - 0.01, allv.max(0) + 0.01])
    box[0, 2] = max(box[0, 2], rim_z + 0.005)
    plant = PlantSpec(
        index=0,
        pot_center_world=tuple(pot),
        roi_world=tuple(roi),
        start_pose_world_camera=T,
        box_world=box,
        leaf_ids=tuple(lf.id for lf in leaves),
        stem_top_world=(pot[0], pot[1], z_hi + 0.005),
        pot_height_m=pot_h,
        pot_radius_top_m=r_top,
        pot_radius_bottom_m=r_bot,
        stem_radius_m=float(rng.uniform(0.003, 0.005)),
    )
    draft = Scene(name="plant", seed=seed, leaves=tuple(leaves), plants=(plant,))
    m = draft.build_mesh()
    target = _target_leaf(leaves, T, (m["vertices"], m["triangles"]))
    plant = dataclasses.replace(plant, target_leaf_id=target)
    return Scene(
        name="plant", seed=seed, leaves=tuple(leaves), plants=(plant,),
        generator={"kind": "plant", "params": dict(params)},
    )  # fmt: skip
