"""Scene description: leaves, plants (pot, soil, stem, petioles), table and wall; file format.

A scene is plain data (dataclasses) that :class:`~plantnbv.edge.sim.renderer.Renderer` turns into
one triangle mesh. World frame = the WAM base (z up, table top at z = 0).

File format (TOML or JSON, same keys; see ``docs/simulator.md``)::

    format = "plantnbv-scene"
    version = 1
    name = "occlusion"          # free text; the generator kind when generated
    seed = 0
    # either a generator call ...
    [generator]
    kind = "random"
    params = { n_leaves = 30 }
    # ... or the explicit geometry (what Scene.to_file writes):
    [environment]  table_size_m, table_albedo, wall_x_m, wall_albedo, soil_albedo, pot_albedo,
                   stem_albedo
    [[plants]]     index, pot_center_world, pot_height_m, pot_radius_top_m, pot_radius_bottom_m,
                   stem_top_world, stem_radius_m, roi_world, start_pose_world_camera (4×4),
                   box_world (2×3), leaf_ids, target_leaf_id, merged_leaf_ids, has_pot
    [[leaves]]     id, plant_index, base_world, yaw_rad, pitch_rad, roll_rad, length_m, width_m,
                   shape, droop_per_m, curl_per_m, albedo, petiole_from_world, lobes,
                   leaflet_pairs
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.cli_util import read_suffixed_table_file
from plantnbv.edge.sim import mesh as leafmesh
from plantnbv.edge.sim.errors import SceneError

FORMAT_NAME = "plantnbv-scene"
FORMAT_VERSION = 1

#: Surface ids of the non-leaf parts (leaf surfaces use their leaf id, 1..N).
SURFACE_TABLE = 100_000
SURFACE_WALL = 100_001
SURFACE_POT = 200_000  # + plant index
SURFACE_SOIL = 300_000  # + plant index
SURFACE_STEM = 400_000  # + plant index
SURFACE_PETIOLE = 500_000  # + leaf id


def _vec3(x: Any, name: str) -> tuple[float, float, float]:
    arr = np.asarray(x, dtype=np.float64).ravel()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SceneError(f"{name}={x!r}: expected 3 finite numbers")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class LeafSpec:
    """One leaf blade (plus its petiole).

    ``base_world`` is where the blade starts (the petiole's tip); the midrib leaves it at
    azimuth ``yaw_rad`` and elevation ``pitch_rad``; ``roll_rad`` turns the blade about the midrib.
    """

    id: int
    plant_index: int
    base_world: tuple[float, float, float]
    yaw_rad: float
    pitch_rad: float
    length_m: float
    width_m: float
    roll_rad: float = 0.0
    shape: str = "ovate"
    droop_per_m: float = 0.0  # [1/m] curvature along the midrib (tip down > 0)
    curl_per_m: float = 0.0  # [1/m] curvature across the blade (cupped > 0)
    albedo: float = 0.55  # NIR reflectance of a leaf (~0.5 at 850 nm)
    petiole_from_world: tuple[float, float, float] | None = None  # stem point; None = no petiole
    lobes: int | None = None  # lobed: lobes per side (None = mesh.DEFAULT_LOBES)
    leaflet_pairs: int | None = None  # compound: lateral leaflet pairs (None = the default)

    def __post_init__(self) -> None:
        if not (isinstance(self.id, int) and self.id >= 1):
            raise SceneError(f"leaf id={self.id!r}: expected an int >= 1 (0 means no leaf)")
        object.__setattr__(self, "base_world", _vec3(self.base_world, f"leaf {self.id} base_world"))
        if self.petiole_from_world is not None:
            object.__setattr__(
                self,
                "petiole_from_world",
                _vec3(self.petiole_from_world, f"leaf {self.id} petiole_from_world"),
            )
        if self.shape not in leafmesh.LEAF_SHAPES:
            raise SceneError(
                f"leaf {self.id} shape={self.shape!r}: expected one of {sorted(leafmesh.LEAF_SHAPES)}"
            )
        for name in ("length_m", "width_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v < 1.0):
                raise SceneError(f"leaf {self.id} {name}={v!r}: expected 0 < value < 1 m")
        if not (0.0 < self.albedo <= 1.0):
            raise SceneError(f"leaf {self.id} albedo={self.albedo!r}: expected (0, 1]")
        for name, hi in (("lobes", 8), ("leaflet_pairs", 5)):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and 1 <= v <= hi):
                raise SceneError(f"leaf {self.id} {name}={v!r}: expected None or an int 1..{hi}")


@dataclass(frozen=True)
class PlantSpec:
    """A potted plant: pot, soil, stem, its leaves (by id), its start view and box."""

    index: int
    pot_center_world: tuple[float, float, float]  # bottom centre of the pot, on the table
    roi_world: tuple[float, float, float]  # the region of interest the start view looks at
    start_pose_world_camera: np.ndarray  # 4×4, the paper's start view 15–20 cm from the ROI
    box_world: np.ndarray  # 2×3 [min; max] bounding box of the leaves (for the box filter)
    leaf_ids: tuple[int, ...]
    stem_top_world: tuple[float, float, float] | None = None
    pot_height_m: float = 0.08
    pot_radius_top_m: float = 0.06
    pot_radius_bottom_m: float = 0.045
    stem_radius_m: float = 0.003
    has_pot: bool = True
    target_leaf_id: int | None = None  # occlusion: the hidden leaf; ambiguity: one merged leaf
    merged_leaf_ids: tuple[int, int] | None = None  # ambiguity: the pair a plane fit merges

    def __post_init__(self) -> None:
        object.__setattr__(self, "pot_center_world", _vec3(self.pot_center_world, "pot_center"))
        object.__setattr__(self, "roi_world", _vec3(self.roi_world, "roi_world"))
        if self.stem_top_world is not None:
            object.__setattr__(self, "stem_top_world", _vec3(self.stem_top_world, "stem_top"))
        T = np.asarray(self.start_pose_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise SceneError(f"plant {self.index} start_pose_world_camera: expected a finite 4x4")
        T.setflags(write=False)
        object.__setattr__(self, "start_pose_world_camera", T)
        B = np.asarray(self.box_world, dtype=np.float64)
        if B.shape != (2, 3) or not np.all(B[0] <= B[1]):
            raise SceneError(f"plant {self.index} box_world={B.tolist()}: expected 2x3 min<=max")
        B.setflags(write=False)
        object.__setattr__(self, "box_world", B)
        object.__setattr__(self, "leaf_ids", tuple(int(i) for i in self.leaf_ids))
        if self.merged_leaf_ids is not None:
            object.__setattr__(self, "merged_leaf_ids", tuple(int(i) for i in self.merged_leaf_ids))

    @property
    def soil_z_m(self) -> float:
        return self.pot_center_world[2] + self.pot_height_m - 0.01


@dataclass(frozen=True)
class Environment:
    """Table, wall and material albedos (NIR)."""

    table_size_m: float = 1.6
    table_albedo: float = 0.35
    wall_x_m: float | None = 1.3  # a vertical wall x = wall_x_m behind the plants; None = none
    wall_albedo: float = 0.5
    soil_albedo: float = 0.15
    pot_albedo: float = 0.25
    stem_albedo: float = 0.45


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs, and the ground truth it reports against."""

    name: str
    seed: int
    leaves: tuple[LeafSpec, ...]
    plants: tuple[PlantSpec, ...]
    environment: Environment = field(default_factory=Environment)
    generator: dict[str, Any] | None = None  # {"kind": ..., "params": {...}} when generated

    def __post_init__(self) -> None:
        object.__setattr__(self, "leaves", tuple(self.leaves))
        object.__setattr__(self, "plants", tuple(self.plants))
        ids = [leaf.id for leaf in self.leaves]
        if len(set(ids)) != len(ids):
            raise SceneError(f"leaf ids must be unique in a scene, got {ids}")
        n_plants = len(self.plants)
        for leaf in self.leaves:
            if not (0 <= leaf.plant_index < n_plants):
                raise SceneError(
                    f"leaf {leaf.id} plant_index={leaf.plant_index}: expected 0..{n_plants - 1}"
                )

    def leaf(self, leaf_id: int) -> LeafSpec:
        """The leaf with this id (raises SceneError if absent)."""
        for leaf in self.leaves:
            if leaf.id == leaf_id:
                return leaf
        raise SceneError(f"no leaf with id {leaf_id}; ids are {[x.id for x in self.leaves]}")

    # ------------------------------------------------------------------ geometry
    def build_mesh(self) -> dict[str, np.ndarray]:
        """One triangle soup of the whole scene with per-triangle attributes.

        Returns:
            dict with ``vertices`` (V,3) float64, ``triangles`` (T,3) int64, ``surface_id`` (T,)
            int64 (leaf id for blades, ``SURFACE_*`` codes otherwise), ``leaf_id`` (T,) int32 (0 =
            not a leaf), ``albedo`` (T,) float64.
        """
        env = self.environment
        parts: list[tuple[np.ndarray, np.ndarray, int, int, float]] = []
        c = np.array([0.55, 0.0, 0.0])
        if self.plants:
            c = np.mean([p.pot_center_world for p in self.plants], axis=0)
        half = env.table_size_m / 2.0
        v, t = leafmesh.quad_mesh(
            [c[0] - half, c[1] - half, 0.0], [env.table_size_m, 0, 0], [0, env.table_size_m, 0]
        )
        parts.append((v, t, SURFACE_TABLE, 0, env.table_albedo))
        if env.wall_x_m is not None:
            v, t = leafmesh.quad_mesh(
                [env.wall_x_m, c[1] - half, 0.0], [0, env.table_size_m, 0], [0, 0, 1.2]
            )
            parts.append((v, t, SURFACE_WALL, 0, env.wall_albedo))
        for p in self.plants:
            pc = np.asarray(p.pot_center_world)
            if p.has_pot:
                v, t = leafmesh.frustum_mesh(
                    pc, p.pot_radius_bottom_m, p.pot_radius_top_m, p.pot_height_m
                )
                parts.append((v, t, SURFACE_POT + p.index, 0, env.pot_albedo))
                r_soil = p.pot_radius_bottom_m + (p.pot_radius_top_m - p.pot_radius_bottom_m) * (
                    (p.pot_height_m - 0.01) / p.pot_height_m
                )
                v, t = leafmesh.disc_mesh([pc[0], pc[1], p.soil_z_m], r_soil)
                parts.append((v, t, SURFACE_SOIL + p.index, 0, env.soil_albedo))
            if p.stem_top_world is not None:
                z0 = p.soil_z_m if p.has_pot else pc[2]
                v, t = leafmesh.cylinder_mesh(
                    [pc[0], pc[1], z0], p.stem_top_world, p.stem_radius_m, 10
                )
                parts.append((v, t, SURFACE_STEM + p.index, 0, env.stem_albedo))
        for leaf in self.leaves:
            v, t = leafmesh.leaf_mesh(leaf)
            parts.append((v, t, leaf.id, leaf.id, leaf.albedo))
            if leaf.petiole_from_world is not None:
                v, t = leafmesh.cylinder_mesh(leaf.petiole_from_world, leaf.base_world, 0.0012, 6)
                parts.append((v, t, SURFACE_PETIOLE + leaf.id, 0, env.stem_albedo))
            v, t = leafmesh.rachis_mesh(leaf)  # compound leaves: the rachis is not blade surface
            parts.append((v, t, SURFACE_PETIOLE + leaf.id, 0, env.stem_albedo))
        verts, tris, surf, lid, alb = [], [], [], [], []
        offset = 0
        for v, t, sid, leaf_id, a in parts:
            if len(t) == 0:
                continue
            verts.append(v)
            tris.append(t + offset)
            offset += len(v)
            surf.append(np.full(len(t), sid, dtype=np.int64))
            lid.append(np.full(len(t), leaf_id, dtype=np.int32))
            alb.append(np.full(len(t), a, dtype=np.float64))
        return {
            "vertices": np.concatenate(verts),
            "triangles": np.concatenate(tris).astype(np.int64),
            "surface_id": np.concatenate(surf),
            "leaf_id": np.concatenate(lid),
            "albedo": np.concatenate(alb),
        }

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """The explicit scene as plain data (the file format's keys)."""
        env = {k: v for k, v in dataclasses.asdict(self.environment).items() if v is not None}
        plants = []
        for p in self.plants:
            d = {
                "index": p.index,
                "pot_center_world": list(p.pot_center_world),
                "roi_world": list(p.roi_world),
                "start_pose_world_camera": p.start_pose_world_camera.tolist(),
                "box_world": p.box_world.tolist(),
                "leaf_ids": list(p.leaf_ids),
                "pot_height_m": p.pot_height_m,
                "pot_radius_top_m": p.pot_radius_top_m,
                "pot_radius_bottom_m": p.pot_radius_bottom_m,
                "stem_radius_m": p.stem_radius_m,
                "has_pot": p.has_pot,
            }
            if p.stem_top_world is not None:
                d["stem_top_world"] = list(p.stem_top_world)
            if p.target_leaf_id is not None:
                d["target_leaf_id"] = p.target_leaf_id
            if p.merged_leaf_ids is not None:
                d["merged_leaf_ids"] = list(p.merged_leaf_ids)
            plants.append(d)
        leaves = []
        for leaf in self.leaves:
            d = {k: v for k, v in dataclasses.asdict(leaf).items() if v is not None}
            d["base_world"] = list(leaf.base_world)
            if leaf.petiole_from_world is not None:
                d["petiole_from_world"] = list(leaf.petiole_from_world)
            leaves.append(d)
        out: dict[str, Any] = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "seed": self.seed,
        }
        if self.generator is not None:
            out["generator"] = self.generator
        out["environment"] = env
        out["plants"] = plants
        out["leaves"] = leaves
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scene:
        """Inverse of :meth:`to_dict`; a generator-only mapping is generated with its seed."""
        if data.get("format", FORMAT_NAME) != FORMAT_NAME:
            raise SceneError(f"scene format={data.get('format')!r}: expected {FORMAT_NAME!r}")
        if int(data.get("version", FORMAT_VERSION)) != FORMAT_VERSION:
            raise SceneError(f"scene version={data.get('version')!r}: expected {FORMAT_VERSION}")
        seed = data.get("seed", 0)
        if not isinstance(seed, int):
            raise SceneError(f"scene seed={seed!r}: expected an int")
        if "leaves" not in data:
            gen = data.get("generator") or {"kind": data.get("kind", data.get("name"))}
            from plantnbv.edge.sim.scenes import make_scene

            return make_scene(str(gen.get("kind")), seed=seed, **dict(gen.get("params", {})))
        try:
            env = Environment(**data.get("environment", {}))
            leaves = [LeafSpec(**{k: v for k, v in d.items()}) for d in data["leaves"]]
            plants = []
            for d in data.get("plants", []):
                d = dict(d)
                d.setdefault("target_leaf_id", None)
                plants.append(PlantSpec(**d))
        except TypeError as exc:
            raise SceneError(f"scene file has an unknown or missing key: {exc}") from exc
        return cls(
            name=str(data.get("name", "scene")),
            seed=seed,
            leaves=tuple(leaves),
            plants=tuple(plants),
            environment=env,
            generator=data.get("generator"),
        )

    def to_file(self, path: str | Path) -> Path:
        """Write the explicit scene to ``.toml`` or ``.json``."""
        p = Path(path)
        data = self.to_dict()
        if p.suffix.lower() == ".json":
            p.write_text(json.dumps(data, indent=1) + "\n")
        elif p.suffix.lower() == ".toml":
            p.write_text(_to_toml(data))
        else:
            raise SceneError(f"scene file {p}: expected a .toml or .json suffix")
        return p


def load_scene(path: str | Path) -> Scene:
    """Read a scene file (TOML or JSON): explicit geometry, or a generator kind with a seed.

    Raises:
        SceneError: unreadable file, unknown suffix, bad keys or values.
    """
    return Scene.from_dict(read_suffixed_table_file(path, "scene", SceneError))


# ---------------------------------------------------------------------- a small TOML writer
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise SceneError(f"cannot write {v!r} to TOML")


def _to_toml(data: dict[str, Any]) -> str:
    lines = []
    tables, arrays = {}, {}
    for k, v in data.items():
        if isinstance(v, dict):
            tables[k] = v
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays[k] = v
        elif v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, tab in tables.items():
        lines.append(f"\n[{k}]")
        lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in tab.items() if vv is not None)
    for k, arr in arrays.items():
        for item in arr:
            lines.append(f"\n[[{k}]]")
            lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items() if vv is not None)
    return "\n".join(lines) + "\n"
