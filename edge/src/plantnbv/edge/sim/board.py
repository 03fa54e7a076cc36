"""A ChArUco calibration board for the simulator: the ``board`` scene kind.

The board is a plate lying on the table, its printed pattern carried by the mesh itself: every
run of equal colour along a row of the pattern (drawn by OpenCV, see
:meth:`plantnbv.edge.calibration.BoardSpec.albedo_grid`) is one quad with the light or the dark
albedo, so the renderer's per-triangle albedo is the texture. Light and dark quads have
different surface ids, which makes the renderer's adaptive supersampling take the full sub-ray
grid on every pixel that straddles a black/white edge: the amplitude there is the area-weighted
mix, as a real sensor's would be.

NIR albedos: white paper ≈ 0.85 at 850 nm; carbon toner ≈ 0.05 (dye inks are transparent in
the NIR and print "white": see docs/calibration.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plantnbv.common.geometry import look_at
from plantnbv.edge.calibration import BoardSpec
from plantnbv.edge.sim.errors import SceneError
from plantnbv.edge.sim.scene import PlantSpec, Scene

#: Surface ids of the board's dark and light areas (below the stem ids, so that adaptive
#: supersampling treats one colour as one smooth surface).
SURFACE_BOARD_DARK = 150_000
SURFACE_BOARD_LIGHT = 150_001

#: Where the board lies by default (centre, world frame) [m]: in front of the arm, on the table.
BOARD_CENTER = (0.55, 0.0)

_PARAMS = {
    "squares_x",
    "squares_y",
    "square_m",
    "marker_m",
    "dictionary",
    "center_x_m",
    "center_y_m",
    "height_m",
    "yaw_deg",
    "margin_m",
    "light_albedo",
    "dark_albedo",
    "distance_m",
}


def board_pose_world(center_world: np.ndarray, yaw_rad: float, spec: BoardSpec) -> np.ndarray:
    """``T_world_board`` of a board lying face up with its centre at ``center_world``.

    The board frame is OpenCV's (origin at a corner, z into the board), so z points down;
    ``yaw_rad`` turns the board about the world z axis (0: board x along world x).
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    w, h = spec.size_m
    T[:3, 3] = np.asarray(center_world, float) - T[:3, :3] @ np.array([w / 2, h / 2, 0.0])
    return T


def board_quads(
    spec: BoardSpec, margin_m: float, px_per_square: int = 48
) -> tuple[np.ndarray, np.ndarray]:
    """The pattern as axis-aligned rectangles in the board plane.

    Returns:
        ``rects`` (N, 4) ``[x0, y0, x1, y1]`` in the board frame [m] (z = 0) and ``light``
        (N,) bool. The white margin around the pattern is included.
    """
    grid = spec.albedo_grid(px_per_square) >= 128
    pitch = spec.square_m / px_per_square
    rects, light = [], []
    for r, row in enumerate(grid):
        edges = np.flatnonzero(np.diff(row.astype(np.int8))) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [len(row)]])
        for a, b in zip(starts, ends, strict=True):
            rects.append([a * pitch, r * pitch, b * pitch, (r + 1) * pitch])
            light.append(bool(row[a]))
    w, h = spec.size_m
    m = float(margin_m)
    if m > 0:  # the white border: four strips around the pattern
        rects += [
            [-m, -m, w + m, 0.0],
            [-m, h, w + m, h + m],
            [-m, 0.0, 0.0, h],
            [w, 0.0, w + m, h],
        ]
        light += [True] * 4
    return np.asarray(rects, dtype=np.float64), np.asarray(light, dtype=bool)


@dataclass(frozen=True)
class BoardScene(Scene):
    """A scene with a ChArUco board on the table (and no plant).

    ``plants[0]`` is a placeholder "plant" without pot, stem or leaves whose region of interest
    is the board centre and whose start view looks down at the board, so that every tool that
    takes a scene's start view works on this one.
    """

    board: BoardSpec = field(default_factory=BoardSpec)
    T_world_board: np.ndarray = field(default_factory=lambda: np.eye(4))
    margin_m: float = 0.01
    light_albedo: float = 0.85
    dark_albedo: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        T = np.asarray(self.T_world_board, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise SceneError("board scene T_world_board: expected a finite 4x4")
        T.setflags(write=False)
        object.__setattr__(self, "T_world_board", T)
        for name in ("light_albedo", "dark_albedo"):
            v = getattr(self, name)
            if not (0.0 < v <= 1.0):
                raise SceneError(f"board scene {name}={v!r}: expected (0, 1]")
        if not self.dark_albedo < self.light_albedo:
            raise SceneError("board scene: dark_albedo must be below light_albedo")

    def build_mesh(self) -> dict[str, np.ndarray]:
        """The environment's mesh plus the board's quads (see :meth:`Scene.build_mesh`)."""
        m = super().build_mesh()
        rects, light = board_quads(self.board, self.margin_m)
        x0, y0, x1, y1 = rects.T
        z = np.zeros(len(rects))
        corners = np.stack(
            [
                np.stack([x0, y0, z], -1),
                np.stack([x1, y0, z], -1),
                np.stack([x1, y1, z], -1),
                np.stack([x0, y1, z], -1),
            ],
            axis=1,
        ).reshape(-1, 3)
        R, t = self.T_world_board[:3, :3], self.T_world_board[:3, 3]
        verts = corners @ R.T + t
        base = len(m["vertices"]) + 4 * np.arange(len(rects))[:, None]
        tris = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0)
        light2 = np.concatenate([light, light])
        out = dict(m)
        out["vertices"] = np.concatenate([m["vertices"], verts])
        out["triangles"] = np.concatenate([m["triangles"], tris.astype(np.int64)])
        sid = np.where(light2, SURFACE_BOARD_LIGHT, SURFACE_BOARD_DARK).astype(np.int64)
        out["surface_id"] = np.concatenate([m["surface_id"], sid])
        out["leaf_id"] = np.concatenate([m["leaf_id"], np.zeros(len(tris), dtype=np.int32)])
        alb = np.where(light2, self.light_albedo, self.dark_albedo)
        out["albedo"] = np.concatenate([m["albedo"], alb])
        return out

    def to_dict(self) -> dict[str, Any]:
        """The generator call only: loading the file generates the board scene again."""
        d = super().to_dict()
        for key in ("environment", "plants", "leaves"):
            d.pop(key, None)
        return d

    def board_corners_world(self) -> np.ndarray:
        """(n_corners, 3) ChArUco corner positions in the world, by corner id (ground truth)."""
        P = self.board.corner_points_board()
        return P @ self.T_world_board[:3, :3].T + self.T_world_board[:3, 3]


def make_board_scene(seed: int = 0, **params: Any) -> BoardScene:
    """The ``board`` scene: a ChArUco board lying on the table in front of the arm.

    Args:
        seed: 0 is the canonical placement; other seeds shift it by up to ±3 cm and turn it by
            up to ±20°.
        **params: ``squares_x, squares_y, square_m, marker_m, dictionary`` (the
            :class:`BoardSpec`), ``center_x_m, center_y_m`` (board centre, world) [m],
            ``height_m`` (board face above the table, 4 mm) [m], ``yaw_deg``, ``margin_m``
            (white border, 1 cm), ``light_albedo`` (0.85), ``dark_albedo`` (0.05),
            ``distance_m`` (start view above the board, 0.3 m).

    Raises:
        SceneError: unknown parameter or bad value.
    """
    unknown = set(params) - _PARAMS
    if unknown:
        raise SceneError(
            f"scene 'board': unknown parameter(s) {sorted(unknown)}; expected some of "
            f"{sorted(_PARAMS)}"
        )
    rng = None if seed == 0 else np.random.default_rng(np.random.SeedSequence([seed, 67]))
    spec_keys = ("squares_x", "squares_y", "square_m", "marker_m", "dictionary")
    try:
        spec = BoardSpec(**{k: params[k] for k in spec_keys if k in params})
    except Exception as exc:  # ConfigError from BoardSpec: a scene parameter here
        raise SceneError(f"scene 'board': {exc}") from None
    dx, dy, dyaw = (
        (0.0, 0.0, 0.0) if rng is None else rng.uniform([-0.03, -0.03, -20], [0.03, 0.03, 20])
    )
    cx = float(params.get("center_x_m", BOARD_CENTER[0])) + dx
    cy = float(params.get("center_y_m", BOARD_CENTER[1])) + dy
    h = float(params.get("height_m", 0.004))
    yaw = math.radians(float(params.get("yaw_deg", 0.0)) + dyaw)
    center = np.array([cx, cy, h])
    T_wb = board_pose_world(center, yaw, spec)
    dist = float(params.get("distance_m", 0.3))
    if not (0.15 < dist < 1.5):
        raise SceneError(f"scene 'board': distance_m={dist!r}: expected 0.15 < d < 1.5 m")
    start = look_at(center + [0.0, 0.0, dist], center, up_world=(1.0, 0.0, 0.0))
    w, hgt = spec.size_m
    half = 0.5 * math.hypot(w, hgt) + float(params.get("margin_m", 0.01))
    box = np.array([center - [half, half, 0.01], center + [half, half, 0.01]])
    plant = PlantSpec(
        index=0, pot_center_world=(cx, cy, 0.0), roi_world=tuple(center),
        start_pose_world_camera=start, box_world=box, leaf_ids=(), has_pot=False,
    )  # fmt: skip
    return BoardScene(
        name="board",
        seed=seed,
        leaves=(),
        plants=(plant,),
        generator={"kind": "board", "params": dict(params)},
        board=spec,
        T_world_board=T_wb,
        margin_m=float(params.get("margin_m", 0.01)),
        light_albedo=float(params.get("light_albedo", 0.85)),
        dark_albedo=float(params.get("dark_albedo", 0.05)),
    )


__all__ = [
    "BOARD_CENTER",
    "SURFACE_BOARD_DARK",
    "SURFACE_BOARD_LIGHT",
    "BoardScene",
    "board_pose_world",
    "board_quads",
    "make_board_scene",
]
