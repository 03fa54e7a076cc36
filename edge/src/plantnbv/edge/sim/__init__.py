"""Physically based CW-ToF camera simulator with plant scenes and ground truth.

Needs the ``sim`` extra (open3d, matplotlib): ``pip install plantnbv-edge[sim]``.

    from plantnbv.edge.sim import CameraModel, make_scene, Renderer
    scene = make_scene("occlusion", seed=0)   # or "plant", "ambiguity", "random", ...
    r = Renderer(scene, CameraModel.camcube3()).render(scene.plants[0].start_pose_world_camera)
"""

from __future__ import annotations

from plantnbv.edge.sim.camera_model import SPEED_OF_LIGHT_M_S, CameraModel
from plantnbv.edge.sim.errors import CameraModelError, SceneError, SimError
from plantnbv.edge.sim.renderer import LeafTruth, Renderer, RenderResult, camera_rays
from plantnbv.edge.sim.scene import Environment, LeafSpec, PlantSpec, Scene, load_scene
from plantnbv.edge.sim.scenes import SCENES, ambiguity_family, make_scene

__all__ = [
    "SCENES",
    "SPEED_OF_LIGHT_M_S",
    "CameraModel",
    "CameraModelError",
    "Environment",
    "LeafSpec",
    "LeafTruth",
    "PlantSpec",
    "RenderResult",
    "Renderer",
    "Scene",
    "SceneError",
    "SimError",
    "ambiguity_family",
    "camera_rays",
    "load_scene",
    "make_scene",
]
