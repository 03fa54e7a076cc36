"""``plantnbv-edge snapshot``: render one simulated frame to .npz (and optionally a PNG).

The edge CLI calls :func:`snapshot`; the .npz keys are a contract (tests pin them): ``depth_m``
(H×W float32, z along the optical axis, NaN invalid), ``amplitude`` (H×W float32), ``K`` (3×3),
``T_world_camera`` (4×4), ``gt_leaf_id`` (H×W int32, 0 = no leaf), ``gt_mixed`` (H×W bool), plus
``distortion`` (5,), ``saturated`` (H×W bool), ``stamp_ns`` and ``box_world`` (2×3, the plant's box).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from plantnbv.common.geometry import backproject, check_pose, pixel_rays
from plantnbv.edge.side_view import plot_side_view
from plantnbv.edge.sim.camera_model import CameraModel
from plantnbv.edge.sim.errors import SimError
from plantnbv.edge.sim.renderer import Renderer, RenderResult
from plantnbv.edge.sim.scene import Scene, load_scene
from plantnbv.edge.sim.scenes import SCENES, make_scene


def read_pose_file(path: str | Path) -> np.ndarray:
    """A 4×4 ``T_world_camera`` from JSON: a nested list, or an object with that key.

    Raises:
        SimError: unreadable file or not a rigid 4×4 transform.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SimError(f"cannot read pose file {p}: {exc}") from exc
    if isinstance(data, dict):
        if "T_world_camera" not in data:
            raise SimError(f"pose file {p}: expected a key 'T_world_camera' (a 4x4 nested list)")
        data = data["T_world_camera"]
    try:
        T = np.asarray(data, dtype=np.float64)
        return check_pose(T, f"T_world_camera in {p}")
    except (ValueError, TypeError) as exc:
        raise SimError(f"pose file {p}: expected a 4x4 nested list of numbers") from exc


def resolve_scene(scene_name: str, seed: int) -> Scene:
    """A named scene (``occlusion``, ...) or a scene file path (.toml/.json)."""
    if scene_name in SCENES:
        return make_scene(scene_name, seed=seed)
    if Path(scene_name).suffix.lower() in (".toml", ".json"):
        return load_scene(scene_name)
    raise SimError(
        f"unknown scene {scene_name!r}: expected one of {sorted(SCENES)} or a scene file"
    )


def snapshot(
    scene_name: str,
    seed: int,
    pose_path_or_None: str | Path | None,
    out_npz: str | Path,
    png_path_or_None: str | Path | None,
    camera_file: str | Path | None = None,
    noise: bool = True,
) -> Path:
    """Render one frame of a scene and write it to ``out_npz`` (and a PNG figure).

    Args:
        scene_name: a named scene or a scene file.
        seed: scene seed (also the noise seed).
        pose_path_or_None: JSON pose file; None = the first plant's start view.
        out_npz: output .npz path.
        png_path_or_None: output PNG path, or None.
        camera_file: camera model TOML/JSON; None = CamCube 3.0 defaults.
        noise: add sensor noise.

    Returns:
        The .npz path written.
    """
    scene = resolve_scene(scene_name, seed)
    cam = CameraModel.from_file(camera_file) if camera_file else CameraModel.camcube3()
    if pose_path_or_None is None:
        T = scene.plants[0].start_pose_world_camera
    else:
        T = read_pose_file(pose_path_or_None)
    r = Renderer(scene, cam).render(T, seed=seed, noise=noise)
    out = Path(out_npz)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out,
        depth_m=r.depth_m,
        amplitude=r.amplitude,
        K=r.K,
        T_world_camera=r.T_world_camera,
        gt_leaf_id=r.gt_leaf_id.astype(np.int32),
        gt_mixed=r.gt_mixed.astype(bool),
        distortion=r.distortion,
        saturated=r.saturated.astype(bool),
        stamp_ns=np.int64(r.stamp_ns),
        box_world=scene.plants[0].box_world,
    )
    if png_path_or_None is not None:
        write_png(r, png_path_or_None, title=f"{scene.name} seed {seed}")
    return out


def write_png(r: RenderResult, path: str | Path, title: str = "") -> Path:
    """Depth, amplitude, mixed-pixel mask and a 3-D side view of the points (the curtain)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H, W = r.depth_m.shape
    pts = backproject(r.depth_m, pixel_rays(r.K, r.distortion, H, W))
    fig, ax = plt.subplots(1, 4, figsize=(17, 4.4))
    im = ax[0].imshow(r.depth_m, cmap="viridis")
    ax[0].set_title("depth_m (z)")
    fig.colorbar(im, ax=ax[0], fraction=0.046)
    im = ax[1].imshow(r.amplitude, cmap="gray")
    ax[1].set_title("amplitude")
    fig.colorbar(im, ax=ax[1], fraction=0.046)
    overlay = np.zeros((H, W, 3))
    overlay[..., 1] = np.where(r.gt_leaf_id > 0, 0.45, 0.12)
    overlay[r.gt_mixed] = (1.0, 0.15, 0.1)
    ax[2].imshow(overlay)
    ax[2].set_title(f"mixed pixels (red, {int(r.gt_mixed.sum())}); leaves green")
    for a in ax[:3]:
        a.set_xticks([])
        a.set_yticks([])
    ok = np.isfinite(r.depth_m)
    p = pts[ok]
    mixed = r.gt_mixed[ok]
    plot_side_view(
        ax[3],
        r.T_world_camera,
        p,
        mixed,
        point_colour="0.4",
        marked_size=1.5,
        marked_colour="r",
        marked_label="mixed (flying)",
        title="side view: the curtain of flying pixels",
        markerscale=6,
    )
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
