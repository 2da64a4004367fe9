"""Pictures of the simulation: the scope coloured by contact force, in its scene, and a tip camera.

Everything goes through :class:`~fbg_env.sim.physics_client.PhysicsClient` (TinyRenderer when
headless, the GUI's OpenGL renderer otherwise), so this works with pybullet DIRECT and no display.

* :func:`force_to_rgba` maps a segment's contact force (N) to a colour: the tube's blue when
  unloaded, through yellow at half the force limit, to red at and beyond the limit (0.5 N: the
  paper's validated sensing range and the task's default limit).
* :class:`SceneRenderer` recolours the scope's segments from a :class:`GroundTruth` (only the
  segments whose colour changes, since ``changeVisualShape`` is slow) and renders an RGB image from
  a fixed :class:`Camera` that frames the kidney (or the free tube), or from the scope's tip
  (:meth:`SceneRenderer.render_tip_view`, an "endoscope" view).
* :func:`render_kidney_png` builds a kidney, drives the scope into it and writes a PNG; it is the
  core of ``examples/render_kidney.py``.

Why the kidney does not hide the scope: the wall meshes of :mod:`fbg_env.anatomy.meshing` are
wound with their normals pointing into the lumen, and TinyRenderer culls back faces. Seen from
outside, the near wall faces away from the camera and disappears, while the far wall shows its
inner surface: a natural cut-away with the scope and target in front of it. From the tip camera
(inside the lumen) every wall faces the camera and is drawn.

World units are mm; forces N; angles rad unless a name says ``_deg``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fbg_env.rendering.camera import Camera, default_camera
from fbg_env.rendering.colors import (
    DEFAULT_FORCE_LIMIT_N,
    KIDNEY_RGBA,
    SHEATH_RGBA,
    force_to_rgba,
    segment_forces_n,
)
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.utils.rotations import quaternion_to_matrix


class SceneRenderer:
    """Renders a :class:`~fbg_env.sim.simulator.ScopeSimulator` with its scope coloured by force.

    Args:
        sim: the simulator to draw (its client is used, never modified beyond visual colours).
        width: image width, pixels.
        height: image height, pixels.
        force_limit_n: contact force drawn fully red, N.
        camera: fixed scene camera (default: :func:`default_camera`, recomputed whenever the
            scene's active anatomy changes).
        color_levels: force steps of the colour map (quantised so that recolouring, which is
            slow, only happens when a segment's colour visibly changes).
        wall_colors: recolour the kidney and sheath opaque and light (TinyRenderer has no alpha).
    """

    def __init__(
        self,
        sim,
        width: int = 480,
        height: int = 360,
        force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
        camera: Camera | None = None,
        color_levels: int = 16,
        wall_colors: bool = True,
    ) -> None:
        if width < 1 or height < 1:
            raise ValueError(f"width and height must be >= 1, got {width}x{height}")
        if not force_limit_n > 0:
            raise ValueError(f"force_limit_n must be > 0, got {force_limit_n}")
        self.sim = sim
        self.width = int(width)
        self.height = int(height)
        self.force_limit_n = float(force_limit_n)
        self.color_levels = int(color_levels)
        self._fixed_camera = camera
        self._camera_key: tuple | None = None
        self._camera: Camera | None = camera
        self._colors: list[tuple[float, ...] | None] = [None] * len(sim.scope.segment_links)
        #: Number of ``set_link_color`` calls made so far (recolouring is the slow part).
        self.color_updates = 0
        if wall_colors:
            client = sim.client
            for name in list(client.bodies):
                if name.startswith("kidney"):
                    client.set_link_color(name, -1, KIDNEY_RGBA)
                elif name.startswith("sheath"):
                    client.set_link_color(name, -1, SHEATH_RGBA)

    @property
    def camera(self) -> Camera:
        """The scene camera (the default one follows the active anatomy of a kidney scene)."""
        if self._fixed_camera is not None:
            return self._fixed_camera
        scene = self.sim.scene
        key = (id(scene), getattr(scene, "anatomy_index", 0))
        if self._camera is None or key != self._camera_key:
            self._camera = default_camera(self.sim, self.width, self.height)
            self._camera_key = key
        return self._camera

    @camera.setter
    def camera(self, value: Camera | None) -> None:
        self._fixed_camera = value
        self._camera = value

    @property
    def num_segments(self) -> int:
        return len(self.sim.scope.segment_links)

    def update_colors(self, truth: GroundTruth) -> np.ndarray:
        """Colour every segment by its contact force in ``truth``; returns the forces (N) (S,).

        Only segments whose (quantised) colour changed since the last call are recoloured.
        """
        forces = segment_forces_n(truth, self.num_segments)
        colors = force_to_rgba(forces, self.force_limit_n, levels=self.color_levels)
        for i, link in enumerate(self.sim.scope.segment_links):
            rgba = tuple(round(float(c), 4) for c in colors[i])
            if rgba != self._colors[i]:
                self.sim.client.set_link_color(self.sim.scope.name, link, rgba)
                self._colors[i] = rgba
                self.color_updates += 1
        return forces

    def render(self, truth: GroundTruth | None = None, camera: Camera | None = None) -> np.ndarray:
        """The scene from ``camera`` (default: :attr:`camera`), scope coloured by force.

        Args:
            truth: the latest ground truth (default: ``sim.ground_truth()`` now).
            camera: a camera for this image only.

        Returns:
            (H, W, 3) uint8 RGB image.
        """
        truth = truth if truth is not None else self.sim.ground_truth()
        self.update_colors(truth)
        cam = camera if camera is not None else self.camera
        # Light from over the camera's shoulder: the far (inner) walls face it.
        back = np.asarray(cam.eye_mm) - np.asarray(cam.target_mm)
        light = back / np.linalg.norm(back) + 0.6 * np.asarray(cam.up)
        return self._draw(cam, light_direction=tuple(light.tolist()))

    def tip_camera(
        self, truth: GroundTruth, fov_deg: float = 80.0, offset_mm: float = -1.0
    ) -> Camera:
        """An endoscope camera at the tip, looking along the tip's z axis (tip x axis up).

        ``offset_mm`` moves the eye along the tip axis (mm): slightly behind the tip face, inside
        the tube, whose own (outward-facing) surface is then culled, so the eye stays in the
        lumen even when the tip indents a soft wall.
        """
        frame = quaternion_to_matrix(truth.tip_orientation_world)
        forward, up = frame[:, 2], frame[:, 0]
        eye = np.asarray(truth.tip_position_world_mm) + forward * offset_mm
        return Camera(
            eye_mm=tuple(eye.tolist()),
            target_mm=tuple((eye + forward * 10.0).tolist()),
            up=tuple(up.tolist()),
            fov_deg=fov_deg,
            near_mm=0.2,
            far_mm=300.0,
        )

    def render_tip_view(
        self,
        truth: GroundTruth | None = None,
        fov_deg: float = 80.0,
        width: int | None = None,
        height: int | None = None,
    ) -> np.ndarray:
        """The "endoscope" view from the tube tip (headlight along the view direction).

        Args:
            truth: the latest ground truth (default: ``sim.ground_truth()`` now).
            fov_deg: vertical field of view, degrees.
            width: image width, pixels (default: :attr:`width`).
            height: image height, pixels (default: :attr:`height`).

        Returns:
            (H, W, 3) uint8 RGB image.
        """
        truth = truth if truth is not None else self.sim.ground_truth()
        self.update_colors(truth)
        cam = self.tip_camera(truth, fov_deg)
        back = np.asarray(cam.eye_mm) - np.asarray(cam.target_mm)
        light = tuple((back / np.linalg.norm(back)).tolist())
        return self._draw(cam, light, width, height)

    def _draw(
        self,
        cam: Camera,
        light_direction: Sequence[float],
        width: int | None = None,
        height: int | None = None,
    ) -> np.ndarray:
        self.sim.sync_engine_pose()
        return self.sim.client.render(
            width or self.width,
            height or self.height,
            cam.eye_mm,
            cam.target_mm,
            up=cam.up,
            fov_deg=cam.fov_deg,
            near_mm=cam.near_mm,
            far_mm=cam.far_mm,
            light_direction=light_direction,
        )
