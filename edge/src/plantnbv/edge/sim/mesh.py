"""Triangle meshes of the scene parts: leaves, cylinders (stem, petioles), pots, discs, planes.

Leaves are parametric sheets. In the flat leaf frame (x along the midrib from the blade base, y
across, z the normal) the blade covers ``0 <= s <= L`` and ``|t| <= w(s)`` with the half-width
``w(s) = (W/2)·g(s/L)/max g``, ``g(u) = u^p (1-u)^q`` (p = q = 1/2 is an exact ellipse; ovate
blades are widest nearer the base: p < q). Two cylindrical bends keep the leaf only *nearly*
planar: a droop of curvature κ_d along the midrib and a curl of curvature κ_c across it (each an
isometry of the sheet, so area is preserved to first order; the true area is the mesh's area).
"""

from __future__ import annotations

import numpy as np

#: Exponents (p, q) of the outline function per leaf shape.
LEAF_SHAPES: dict[str, tuple[float, float]] = {
    "elliptic": (0.5, 0.5),
    "ovate": (0.45, 0.85),
    "lanceolate": (0.6, 1.4),
    "rectangle": (0.0, 0.0),  # a flat card (calibration targets, tests): constant width
}


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def leaf_rotation(yaw_rad: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """World rotation of the leaf frame: midrib azimuth ``yaw``, elevation ``pitch`` (up > 0),
    then ``roll`` about the midrib."""
    return rot_z(yaw_rad) @ rot_y(-pitch_rad) @ rot_x(roll_rad)


def half_width(u: np.ndarray, width_m: float, shape: str) -> np.ndarray:
    """Half-width of the blade at relative position ``u`` in [0, 1] along the midrib."""
    p, q = LEAF_SHAPES[shape]
    if p == 0.0 and q == 0.0:
        return np.full(np.shape(u), 0.5 * width_m)
    u_max = p / (p + q)
    g_max = u_max**p * (1.0 - u_max) ** q
    uc = np.clip(u, 0.0, 1.0)
    return 0.5 * width_m * (uc**p * (1.0 - uc) ** q) / g_max


def _sin_over_k(k: float, x: np.ndarray) -> np.ndarray:
    """sin(k x)/k, continuous at k = 0."""
    return x * np.sinc(k * x / np.pi)


def _one_minus_cos_over_k(k: float, x: np.ndarray) -> np.ndarray:
    """(1 - cos(k x))/k, continuous at k = 0."""
    return 0.5 * k * x * x * np.sinc(k * x / (2.0 * np.pi)) ** 2


def leaf_local_points(
    s: np.ndarray, t: np.ndarray, droop_per_m: float, curl_per_m: float
) -> np.ndarray:
    """Map flat blade coordinates (s along, t across) to the bent sheet in the leaf frame.

    The midrib is a circular arc of curvature ``droop_per_m`` (tip bends down for > 0); across
    it, a circular arc of curvature ``curl_per_m`` (edges up, cupped, for > 0), swept along the
    midrib's normal.
    """
    kd, kc = float(droop_per_m), float(curl_per_m)
    x = _sin_over_k(kd, s)
    z = -_one_minus_cos_over_k(kd, s)
    ang = kd * s
    nx, nz = np.sin(ang), np.cos(ang)  # midrib normal (rotated +z)
    y = _sin_over_k(kc, t)
    h = _one_minus_cos_over_k(kc, t)
    return np.stack([x + h * nx, y, z + h * nz], axis=-1)


def leaf_mesh(leaf, n_u: int = 28, n_v: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (world) and triangles of one leaf blade.

    Args:
        leaf: a :class:`~plantnbv.edge.sim.scene.LeafSpec`.
        n_u: vertices along the midrib.
        n_v: vertices across the blade.
    """
    u = np.linspace(0.0, 1.0, n_u)
    v = np.linspace(-1.0, 1.0, n_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    s = uu * leaf.length_m
    t = vv * half_width(uu, leaf.width_m, leaf.shape)
    local = leaf_local_points(s, t, leaf.droop_per_m, leaf.curl_per_m).reshape(-1, 3)
    R = leaf_rotation(leaf.yaw_rad, leaf.pitch_rad, leaf.roll_rad)
    verts = local @ R.T + np.asarray(leaf.base_world)
    idx = np.arange(n_u * n_v).reshape(n_u, n_v)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, tris


def leaf_samples(leaf, spacing_m: float) -> np.ndarray:
    """Fixed, equal-area surface samples of a leaf blade (world frame).

    A square grid of pitch ``spacing_m`` in the flat blade coordinates, kept inside the outline
    and mapped through the same bending as the mesh, so each sample stands for ≈ spacing² of
    surface. Deterministic: the same leaf always gives the same samples.
    """
    n_s = max(int(np.ceil(leaf.length_m / spacing_m)), 4)
    hs = leaf.length_m / n_s
    s = (np.arange(n_s) + 0.5) * hs
    half = half_width(s / leaf.length_m, leaf.width_m, leaf.shape)
    n_t = max(int(np.ceil(leaf.width_m / spacing_m)), 4)
    ht = leaf.width_m / n_t
    t = (np.arange(n_t) + 0.5) * ht - 0.5 * leaf.width_m
    ss, tt = np.meshgrid(s, t, indexing="ij")
    keep = np.abs(tt) < half[:, None]
    local = leaf_local_points(ss[keep], tt[keep], leaf.droop_per_m, leaf.curl_per_m)
    R = leaf_rotation(leaf.yaw_rad, leaf.pitch_rad, leaf.roll_rad)
    return local @ R.T + np.asarray(leaf.base_world)


def cylinder_mesh(
    p0: np.ndarray, p1: np.ndarray, radius_m: float, sides: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Open cylinder between two points (stems, petioles)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = np.linalg.norm(axis)
    if length < 1e-9:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    a = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = radius_m * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    verts = np.concatenate([p0 + ring, p1 + ring])
    i = np.arange(sides)
    j = (i + 1) % sides
    tris = np.concatenate([np.stack([i, j, j + sides], 1), np.stack([i, j + sides, i + sides], 1)])
    return verts, tris


def frustum_mesh(
    center_bottom: np.ndarray, r_bottom: float, r_top: float, height: float, sides: int = 48
) -> tuple[np.ndarray, np.ndarray]:
    """Open-topped pot: a conical side wall (seen inside and out) and a bottom disc."""
    c = np.asarray(center_bottom, float)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    cs, sn = np.cos(ang), np.sin(ang)
    bottom = c + np.stack([r_bottom * cs, r_bottom * sn, np.zeros(sides)], 1)
    top = c + np.stack([r_top * cs, r_top * sn, np.full(sides, height)], 1)
    verts = np.concatenate([bottom, top, c[None]])
    i = np.arange(sides)
    j = (i + 1) % sides
    side = np.concatenate([np.stack([i, j, j + sides], 1), np.stack([i, j + sides, i + sides], 1)])
    floor = np.stack([np.full(sides, 2 * sides), j, i], 1)
    return verts, np.concatenate([side, floor])


def disc_mesh(
    center: np.ndarray, radius_m: float, sides: int = 48
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal disc (the soil surface)."""
    c = np.asarray(center, float)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    rim = c + np.stack([radius_m * np.cos(ang), radius_m * np.sin(ang), np.zeros(sides)], 1)
    verts = np.concatenate([c[None], rim])
    i = np.arange(sides)
    tris = np.stack([np.zeros(sides, dtype=np.int64), 1 + i, 1 + (i + 1) % sides], 1)
    return verts, tris


def quad_mesh(
    corner: np.ndarray, edge_a: np.ndarray, edge_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Planar rectangle ``corner + α·edge_a + β·edge_b`` for α, β in [0, 1] (table, wall)."""
    c, ea, eb = (np.asarray(x, float) for x in (corner, edge_a, edge_b))
    verts = np.stack([c, c + ea, c + ea + eb, c + eb])
    return verts, np.array([[0, 1, 2], [0, 2, 3]])


def triangle_areas(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area of each triangle [m²]."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
