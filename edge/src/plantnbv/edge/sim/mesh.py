"""Triangle meshes of the scene parts: leaves, cylinders (stem, petioles), pots, discs, planes.

Leaves are parametric sheets. In the flat leaf frame (x along the midrib from the blade base, y
across, z the normal) the blade covers ``0 <= s <= L`` and ``|t| <= w(s)`` with the half-width
``w(s) = (W/2)·g(s/L)/max g``, ``g(u) = u^p (1-u)^q`` (p = q = 1/2 is an exact ellipse; ovate
blades are widest nearer the base: p < q). Two cylindrical bends keep the leaf only *nearly*
planar: a droop of curvature κ_d along the midrib and a curl of curvature κ_c across it (each an
isometry of the sheet, so area is preserved to first order; the true area is the mesh's area).

Two outlines are not a single ``u^p (1-u)^q`` blade:

* ``lobed``: the ovate outline times ``1 - d·sin²(π (n+1) u)``: ``n`` lobes per side separated by
  sinuses of relative depth ``d`` (a concave outline, like an oak or a tomato leaflet).
* ``compound``: a rachis (the midrib, rendered as a thin cylinder, not blade surface) carrying
  ``n`` pairs of lateral leaflets and a terminal leaflet, each an ovate blade of its own in the
  flat sheet, bent with the whole leaf (pinnate, like a rose or a tomato leaf).
"""

from __future__ import annotations

import numpy as np

#: Exponents (p, q) of the outline function per leaf shape.
LEAF_SHAPES: dict[str, tuple[float, float]] = {
    "elliptic": (0.5, 0.5),
    "ovate": (0.45, 0.85),
    "lanceolate": (0.6, 1.4),
    "rectangle": (0.0, 0.0),  # a flat card (calibration targets, tests): constant width
    "lobed": (0.45, 0.85),  # the ovate outline, then lobed (see the module docstring)
    "compound": (0.45, 0.85),  # the leaflets' outline; the leaf is a rachis with leaflets
}

#: Default number of lobes per side of a ``lobed`` blade, and the sinus depth (share of width).
DEFAULT_LOBES = 3
LOBE_DEPTH = 0.45
#: Default number of lateral leaflet pairs of a ``compound`` leaf.
DEFAULT_LEAFLET_PAIRS = 2
_LEAFLET_ANGLE_RAD = 1.0  # lateral leaflets leave the rachis at ~57° towards the tip
_LEAFLET_PQ = (1.0, 0.8)  # leaflets taper linearly into the rachis (no overlap at the base)
_RACHIS_RADIUS_M = 0.0009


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


def half_width(u: np.ndarray, width_m: float, shape: str, lobes: int | None = None) -> np.ndarray:
    """Half-width of the blade at relative position ``u`` in [0, 1] along the midrib.

    Args:
        u: relative position(s) along the midrib.
        width_m: the blade's full width (at its widest, lobes included).
        shape: a key of :data:`LEAF_SHAPES`.
        lobes: lobes per side of a ``lobed`` blade (default :data:`DEFAULT_LOBES`).
    """
    p, q = _LEAFLET_PQ if shape == "leaflet" else LEAF_SHAPES[shape]
    if p == 0.0 and q == 0.0:
        return np.full(np.shape(u), 0.5 * width_m)
    u_max = p / (p + q)
    g_max = u_max**p * (1.0 - u_max) ** q
    uc = np.clip(u, 0.0, 1.0)
    w = 0.5 * width_m * (uc**p * (1.0 - uc) ** q) / g_max
    if shape == "lobed":
        n = DEFAULT_LOBES if lobes is None else int(lobes)
        w = w * (1.0 - LOBE_DEPTH * np.sin(np.pi * (n + 1) * uc) ** 2)
    return w


def blade_parts(leaf) -> list[tuple[float, float, float, float, float]]:
    """The flat blades of a leaf: ``(s0, t0, angle_rad, length_m, width_m)`` each.

    A blade starts at ``(s0, t0)`` of the flat sheet and runs at ``angle_rad`` from the midrib
    (positive towards +t). Simple shapes are one blade ``(0, 0, 0, L, W)``; a ``compound`` leaf
    is its lateral leaflet pairs (base to tip) and the terminal leaflet, the lateral leaflets
    shrunk until no two leaflets overlap in the flat sheet.
    """
    if leaf.shape != "compound":
        return [(0.0, 0.0, 0.0, leaf.length_m, leaf.width_m)]
    n = DEFAULT_LEAFLET_PAIRS if leaf.leaflet_pairs is None else int(leaf.leaflet_pairs)
    return list(_compound_parts(float(leaf.length_m), float(leaf.width_m), n))


def _compound_parts(L: float, W: float, n: int) -> tuple[tuple[float, ...], ...]:
    a = _LEAFLET_ANGLE_RAD
    l_lat = min(0.5 * W / np.sin(a), 0.42 * L)
    w_lat = 0.5 * l_lat
    s_first = 0.15 * L
    l_term = 0.36 * L
    # The terminal leaflet starts beyond the last pair's reach along the rachis:
    # every point of a lateral leaflet has s <= s0 + l·cos a + (w/2)·sin a.
    for _ in range(3):
        s_last = L - l_term - (l_lat * np.cos(a) + 0.5 * w_lat * np.sin(a)) - 0.002
        s_last = max(s_last, s_first)
        pitch = (s_last - s_first) / (n - 1) if n > 1 else 0.0
        if n > 1:  # neighbours on one side are pitch·sin a apart across their axes
            w_lat = min(0.5 * l_lat, 0.8 * pitch * np.sin(a))
    parts = []
    for k in range(n):
        s0 = s_first + k * pitch if n > 1 else s_last
        for side in (1.0, -1.0):
            parts.append((float(s0), side * 0.002, side * a, float(l_lat), float(w_lat)))
    s_t = max(L - l_term, s_last + l_lat * np.cos(a) + 0.5 * w_lat * np.sin(a) + 0.001)
    parts.append((float(s_t), 0.0, 0.0, float(L - s_t), float(min(0.55 * (L - s_t), W))))
    return tuple(parts)


def _blade_mask(parts, s: np.ndarray, t: np.ndarray, shape: str, lobes=None) -> np.ndarray:
    count = np.zeros(np.shape(s), dtype=np.int32)
    for s0, t0, ang, length, width in parts:
        c, sn = np.cos(ang), np.sin(ang)
        ds, dt = s - s0, t - t0
        x = c * ds + sn * dt
        y = -sn * ds + c * dt
        hw = half_width(x / length, width, shape, lobes)
        count += (x > 0) & (x < length) & (np.abs(y) < hw)
    return count


def _part_flat(part, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blade-local (x along, y across) → flat sheet (s, t)."""
    s0, t0, ang, _, _ = part
    c, sn = np.cos(ang), np.sin(ang)
    return s0 + c * x - sn * y, t0 + sn * x + c * y


def _part_shape(leaf) -> str:
    return "leaflet" if leaf.shape == "compound" else leaf.shape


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
    if leaf.shape == "lobed":
        n_u = max(n_u, 8 * ((DEFAULT_LOBES if leaf.lobes is None else leaf.lobes) + 1) + 1)
    parts = blade_parts(leaf)
    if len(parts) > 1:
        n_u = max(n_u // 2, 6)
        n_v = max(n_v // 2 + 1, 4)
    shape = _part_shape(leaf)
    u = np.linspace(0.0, 1.0, n_u)
    v = np.linspace(-1.0, 1.0, n_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    idx = np.arange(n_u * n_v).reshape(n_u, n_v)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    quad = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    R = leaf_rotation(leaf.yaw_rad, leaf.pitch_rad, leaf.roll_rad)
    verts, tris = [], []
    for k, part in enumerate(parts):
        x = uu * part[3]
        y = vv * half_width(uu, part[4], shape, leaf.lobes)
        s, t = _part_flat(part, x, y)
        local = leaf_local_points(s, t, leaf.droop_per_m, leaf.curl_per_m).reshape(-1, 3)
        verts.append(local @ R.T + np.asarray(leaf.base_world))
        tris.append(quad + k * n_u * n_v)
    return np.concatenate(verts), np.concatenate(tris)


def rachis_polyline(leaf, n: int = 6) -> np.ndarray:
    """World points (n, 3) along the bent midrib from the blade base to the terminal leaflet
    (the rachis of a ``compound`` leaf)."""
    s_end = blade_parts(leaf)[-1][0]
    s = np.linspace(0.0, s_end, n)
    local = leaf_local_points(s, np.zeros_like(s), leaf.droop_per_m, leaf.curl_per_m)
    R = leaf_rotation(leaf.yaw_rad, leaf.pitch_rad, leaf.roll_rad)
    return local @ R.T + np.asarray(leaf.base_world)


def rachis_mesh(leaf) -> tuple[np.ndarray, np.ndarray]:
    """Thin cylinders along the rachis of a ``compound`` leaf (empty for other shapes)."""
    if leaf.shape != "compound":
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    pts = rachis_polyline(leaf)
    verts, tris, off = [], [], 0
    for p0, p1 in zip(pts[:-1], pts[1:], strict=True):
        v, t = cylinder_mesh(p0, p1, _RACHIS_RADIUS_M, 6)
        verts.append(v)
        tris.append(t + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(tris)


def flat_inside(leaf, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """How many blades of ``leaf`` contain each flat-sheet point ``(s, t)`` (int array)."""
    return _blade_mask(blade_parts(leaf), s, t, _part_shape(leaf), leaf.lobes)


def flat_outline(leaf, n: int = 200) -> np.ndarray:
    """Closed outline (2n, 2) of a single-blade leaf in flat sheet coordinates (s, t)."""
    part = blade_parts(leaf)[0]
    u = np.linspace(0.0, 1.0, n)
    w = half_width(u, part[4], _part_shape(leaf), leaf.lobes)
    s = u * part[3]
    return np.concatenate([np.stack([s, w], 1), np.stack([s[::-1], -w[::-1]], 1)])


def leaf_samples(leaf, spacing_m: float) -> np.ndarray:
    """Fixed, equal-area surface samples of a leaf blade (world frame).

    A square grid of pitch ``spacing_m`` in the flat blade coordinates, kept inside the outline
    and mapped through the same bending as the mesh, so each sample stands for ≈ spacing² of
    surface. Deterministic: the same leaf always gives the same samples. A ``compound`` leaf is
    sampled on one grid over all its leaflets (the rachis is not blade surface).
    """
    if leaf.shape == "compound":
        return _compound_samples(leaf, spacing_m)
    n_s = max(int(np.ceil(leaf.length_m / spacing_m)), 4)
    hs = leaf.length_m / n_s
    s = (np.arange(n_s) + 0.5) * hs
    half = half_width(s / leaf.length_m, leaf.width_m, leaf.shape, leaf.lobes)
    n_t = max(int(np.ceil(leaf.width_m / spacing_m)), 4)
    ht = leaf.width_m / n_t
    t = (np.arange(n_t) + 0.5) * ht - 0.5 * leaf.width_m
    ss, tt = np.meshgrid(s, t, indexing="ij")
    keep = np.abs(tt) < half[:, None]
    local = leaf_local_points(ss[keep], tt[keep], leaf.droop_per_m, leaf.curl_per_m)
    R = leaf_rotation(leaf.yaw_rad, leaf.pitch_rad, leaf.roll_rad)
    return local @ R.T + np.asarray(leaf.base_world)


def _compound_samples(leaf, spacing_m: float) -> np.ndarray:
    corners = []
    for part in blade_parts(leaf):
        x = np.array([0.0, part[3], 0.0, part[3]])
        y = np.array([-0.5, -0.5, 0.5, 0.5]) * part[4]
        corners.append(np.stack(_part_flat(part, x, y), 1))
    c = np.concatenate(corners)
    lo, hi = c.min(0), c.max(0)
    n_s = max(int(np.ceil((hi[0] - lo[0]) / spacing_m)), 4)
    n_t = max(int(np.ceil((hi[1] - lo[1]) / spacing_m)), 4)
    s = lo[0] + (np.arange(n_s) + 0.5) * (hi[0] - lo[0]) / n_s
    t = lo[1] + (np.arange(n_t) + 0.5) * (hi[1] - lo[1]) / n_t
    ss, tt = np.meshgrid(s, t, indexing="ij")
    keep = flat_inside(leaf, ss, tt) > 0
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
