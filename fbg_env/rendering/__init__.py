"""Pictures of the simulation: the force colour map (:mod:`.colors`), cameras (:mod:`.camera`),
the scene renderer (:mod:`.renderer`) and scripted snapshots (:mod:`.snapshot`).

``from fbg_env.rendering import SceneRenderer, render_kidney_png, ...`` keeps working.
"""

from fbg_env.rendering.camera import AnatomyScene, Camera, default_camera
from fbg_env.rendering.colors import DEFAULT_FORCE_LIMIT_N, force_to_rgba, segment_forces_n
from fbg_env.rendering.renderer import SceneRenderer
from fbg_env.rendering.snapshot import (
    DEFAULT_BEND_DEG,
    DEFAULT_INSERTION_MM,
    drive_scope,
    render_kidney_png,
)

__all__ = [
    "DEFAULT_BEND_DEG",
    "DEFAULT_FORCE_LIMIT_N",
    "DEFAULT_INSERTION_MM",
    "AnatomyScene",
    "Camera",
    "SceneRenderer",
    "default_camera",
    "drive_scope",
    "force_to_rgba",
    "render_kidney_png",
    "segment_forces_n",
]
