"""Pictures of the simulation: the scope coloured by contact force, in its scene, and a tip camera.

Everything goes through :class:`~fbg_env.physics_client.PhysicsClient` (TinyRenderer when headless,
the GUI's OpenGL renderer otherwise), so this works with pybullet DIRECT and no display.

* :func:`force_to_rgba` maps a segment's contact force (N) to a colour: the tube's blue when
  unloaded, through yellow at half the force limit, to red at and beyond the limit (0.5 N: the
  paper's validated sensing range and the task's default limit).
* :class:`SceneRenderer` recolours the scope's segments from a :class:`GroundTruth` (only the
  segments whose colour changes, since ``changeVisualShape`` is slow) and renders an RGB image from
  a fixed :class:`Camera` that frames the kidney (or the free tube), or from the scope's tip
  (:meth:`SceneRenderer.render_tip_view`, an "endoscope" view).
* :func:`render_kidney_png` builds a kidney, drives the scope into it and writes a PNG; it is the
  core of ``examples/render_kidney.py``.

Why the kidney does not hide the scope: the wall meshes of :mod:`fbg_env.meshing` are wound with
their normals pointing into the lumen, and TinyRenderer culls back faces. Seen from outside, the
near wall faces away from the camera and disappears, while the far wall shows its inner surface:
a natural cut-away with the scope and target in front of it. From the tip camera (inside the
lumen) every wall faces the camera and is drawn.

World units are mm; forces N; angles rad unless a name says ``_deg``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbg_env.ground_truth import GroundTruth
from fbg_env.rotations import quaternion_to_matrix
from fbg_env.scope import TUBE_RGBA

__all__ = [
    "DEFAULT_BEND_DEG",
    "DEFAULT_FORCE_LIMIT_N",
    "DEFAULT_INSERTION_MM",
    "Camera",
    "SceneRenderer",
    "default_camera",
    "drive_scope",
    "force_to_rgba",
    "render_kidney_png",
    "segment_forces_n",
]

#: Force (N) at and beyond which a segment is drawn fully red (the paper's 0.5 N sensing range).
DEFAULT_FORCE_LIMIT_N = 0.5

#: Defaults of :func:`render_kidney_png`: the bending section arcs through the pelvis toward the
#: lateral calyces, touching the wall (seed 0).
DEFAULT_BEND_DEG = 120.0
DEFAULT_INSERTION_MM = 30.0

#: Colour stops of the force colour map at 0, 1/2 and 1 of the force limit (RGB in [0, 1]).
#: Red never decreases and blue never increases along the map.
_FORCE_STOPS = np.array(
    [
        TUBE_RGBA[:3],  # unloaded: the tube's own blue
        (1.0, 0.85, 0.0),  # half the limit: yellow
        (1.0, 0.08, 0.0),  # at and beyond the limit: red
    ]
)

#: Wall colours used by the renderer (opaque: TinyRenderer ignores alpha).
_KIDNEY_RGBA = (0.93, 0.68, 0.64, 1.0)
_SHEATH_RGBA = (0.62, 0.64, 0.70, 1.0)


def force_to_rgba(
    force_n: float | np.ndarray,
    force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
    levels: int | None = None,
) -> np.ndarray:
    """Colour of a tube segment carrying ``force_n`` (N): blue (0) -> yellow -> red (>= limit).

    Args:
        force_n: contact force(s), N; any shape. Negative or NaN values count as no force.
        force_limit_n: force drawn fully red, N (> 0).
        levels: if given, quantise the force fraction to this many steps above zero (so that
            small force fluctuations do not trigger recolouring); None for a continuous map.

    Returns:
        RGBA in [0, 1], shape ``(*force_n.shape, 4)`` (alpha 1).
    """
    if not force_limit_n > 0:
        raise ValueError(f"force_limit_n must be > 0, got {force_limit_n}")
    force = np.nan_to_num(np.asarray(force_n, dtype=np.float64), nan=0.0)
    t = np.clip(force / force_limit_n, 0.0, 1.0)
    if levels is not None:
        if levels < 1:
            raise ValueError(f"levels must be >= 1, got {levels}")
        t = np.ceil(t * levels - 1e-9) / levels  # any contact at all leaves pure blue
        t = np.clip(t, 0.0, 1.0)
    u = t * (len(_FORCE_STOPS) - 1)
    i = np.minimum(np.floor(u).astype(int), len(_FORCE_STOPS) - 2)
    w = (u - i)[..., None]
    rgb = _FORCE_STOPS[i] * (1.0 - w) + _FORCE_STOPS[i + 1] * w
    return np.concatenate([rgb, np.ones((*rgb.shape[:-1], 1))], axis=-1)


def segment_forces_n(truth: GroundTruth, num_segments: int) -> np.ndarray:
    """Per-segment contact force (N): the sum of ``force_n`` of the contacts on each segment.

    Contacts whose ``link_index`` lies outside ``[0, num_segments)`` are ignored.
    """
    forces = np.zeros(num_segments)
    for contact in truth.contacts:
        if 0 <= contact.link_index < num_segments and np.isfinite(contact.force_n):
            forces[contact.link_index] += contact.force_n
    return forces


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in the world (mm).

    Attributes:
        eye_mm: (3,) camera position, mm.
        target_mm: (3,) point looked at, mm.
        up: (3,) approximate up direction of the image.
        fov_deg: vertical field of view, degrees.
        near_mm: near clipping distance, mm.
        far_mm: far clipping distance, mm.
    """

    eye_mm: tuple[float, float, float]
    target_mm: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_deg: float = 40.0
    near_mm: float = 1.0
    far_mm: float = 1000.0


def _fit_camera(
    points: np.ndarray,
    view_dir: np.ndarray,
    up: np.ndarray,
    aspect: float,
    fov_deg: float = 40.0,
    margin: float = 1.05,
) -> Camera:
    """A camera looking along ``view_dir`` whose view just contains ``points`` (P, 3) (mm)."""
    forward = np.asarray(view_dir, dtype=np.float64)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    lo, hi = points.min(axis=0), points.max(axis=0)
    rel = points - (lo + hi) / 2.0
    # Centre the projected extent (not the box centre) in the image.
    shift = right * (rel @ right).max() + right * (rel @ right).min()
    shift += true_up * (rel @ true_up).max() + true_up * (rel @ true_up).min()
    centre = (lo + hi) / 2.0 + shift / 2.0
    rel = points - centre
    half_v = math.tan(math.radians(fov_deg) / 2.0)
    half_h = half_v * aspect
    # Each point must satisfy |p.right| <= (d + p.forward) * half_h (and likewise vertically).
    need = (
        np.maximum(np.abs(rel @ right) * margin / half_h, np.abs(rel @ true_up) * margin / half_v)
        - rel @ forward
    )
    distance = float(np.max(need))
    depth = float(np.max(np.abs(rel @ forward)))
    eye = centre - forward * distance
    return Camera(
        eye_mm=tuple(eye.tolist()),
        target_mm=tuple(centre.tolist()),
        up=tuple(true_up.tolist()),
        fov_deg=fov_deg,
        near_mm=max(1.0, 0.5 * (distance - depth)),
        far_mm=distance + 2.0 * depth + 10.0,
    )


def _kidney_box_world(anatomy, offset_mm: np.ndarray, ureter_shown_mm: float) -> np.ndarray:
    """Corners (8, 3) of a box around the collecting system in the kidney's own frame
    (``e_lat``, ``e_ap``, ``e_z``), in the world (mm); only ``ureter_shown_mm`` of the ureter."""
    axes = np.asarray(anatomy.pelvis_axes, dtype=np.float64)  # columns e_lat, e_ap, e_z
    entry = np.asarray(anatomy.entry_point_mm, dtype=np.float64)
    axis = np.asarray(anatomy.entry_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    spheres = [
        (entry - axis * ureter_shown_mm, anatomy.ureter_radius_mm),
        (entry, anatomy.ureter_radius_mm),
    ]
    for calyx in anatomy.calyces:
        spheres.append((calyx.infundibulum_start_mm, calyx.infundibulum_radius_mm))
        spheres.append((calyx.infundibulum_end_mm, calyx.infundibulum_radius_mm))
        spheres.append((calyx.cup_center_mm, calyx.cup_radius_mm))
    centres = np.array([np.asarray(c, dtype=np.float64) for c, _ in spheres]) @ axes
    radii = np.array([float(r) for _, r in spheres])[:, None]
    pelvis = np.asarray(anatomy.pelvis_center_mm, dtype=np.float64) @ axes
    semi = np.asarray(anatomy.pelvis_semi_axes_mm, dtype=np.float64)
    lower = np.minimum((centres - radii).min(axis=0), pelvis - semi)
    upper = np.maximum((centres + radii).max(axis=0), pelvis + semi)
    local = np.array(
        [
            [x, y, z]
            for x in (lower[0], upper[0])
            for y in (lower[1], upper[1])
            for z in (lower[2], upper[2])
        ]
    )
    return local @ axes.T + offset_mm


def default_camera(
    sim, width: int = 480, height: int = 360, ureter_shown_mm: float = 15.0
) -> Camera:
    """A fixed view that frames the scene and shows the scope's bend in profile.

    * :class:`~fbg_env.scenes.KidneyScene`: the active collecting system (pelvis, calyces and the
      last ``ureter_shown_mm`` of the ureter) seen along the kidney's antero-posterior axis
      ``e_ap``, so the lateral plane the calyces spread in (and a scope rolled toward ``e_lat``)
      lies in the image, with the entry axis pointing up.
    * Any other scene: the tube (base at the scene's entry point, along its z axis) and room for
      its bend toward the entry frame's +-x, seen along the entry frame's -y with x up, so the
      tube runs from left (base) to right (tip).
    """
    from fbg_env.scenes import KidneyScene

    aspect = width / height
    scene = sim.scene
    if isinstance(scene, KidneyScene):
        anatomy = scene.anatomy
        offset = np.asarray(getattr(scene, "offset_mm", np.zeros(3)), dtype=np.float64)
        corners = _kidney_box_world(anatomy, offset, ureter_shown_mm)
        axes = np.asarray(anatomy.pelvis_axes, dtype=np.float64)
        axis = np.asarray(anatomy.entry_axis, dtype=np.float64)
        return _fit_camera(corners, -axes[:, 1], axis, aspect)
    rotation = np.asarray(scene.entry_rotation, dtype=np.float64)
    origin = np.asarray(scene.entry_position_mm, dtype=np.float64)
    length = float(sim.config.tube_length_mm)
    reach = 0.3 * length
    local = np.array([[x, y, z] for x in (-reach, reach) for y in (-10, 10) for z in (0, length)])
    # Looking along -y with x up: the tube runs left (base) to right (tip), its +x bend upward.
    return _fit_camera(local @ rotation.T + origin, -rotation[:, 1], rotation[:, 0], aspect)


class SceneRenderer:
    """Renders a :class:`~fbg_env.simulator.ScopeSimulator` with its scope coloured by force.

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
                    client.set_link_color(name, -1, _KIDNEY_RGBA)
                elif name.startswith("sheath"):
                    client.set_link_color(name, -1, _SHEATH_RGBA)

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


def drive_scope(
    sim, target, pre_insertion_mm: float = 12.0, settle_s: float = 1.0, chunk_s: float = 0.1
) -> bool:
    """Reset ``sim`` and drive its scope to the :class:`~fbg_env.simulator.ActuatorState`
    ``target``, robustly enough for a picture.

    The scope is first inserted straight by ``pre_insertion_mm`` (its tip just past the end of the
    access sheath in a kidney), then bent, rolled and advanced to the target together, each at its
    rate limit (bending while advancing keeps the tip off the pelvis wall), and held for
    ``settle_s``. Should the physics fault on the way, the run is replayed (same actions, same
    trajectory) up to the last healthy ``chunk_s`` and stops there.

    Returns:
        True when the target was reached without a physics fault.
    """
    from fbg_env.simulator import ActuatorState

    cfg = sim.config
    start_mm = min(float(target.insertion_mm), float(pre_insertion_mm))
    t_bend = max(
        abs(target.roll_rad) / cfg.max_roll_rate_rad_s,
        abs(target.bend_rad) / cfg.max_bend_rate_rad_s,
        abs(target.insertion_mm - start_mm) / cfg.max_insertion_speed_mm_s,
    )
    plan = [
        (ActuatorState(insertion_mm=start_mm), start_mm / cfg.max_insertion_speed_mm_s + 0.3),
        (target, t_bend + settle_s),
    ]

    def run(limit: int | None) -> int:
        sim.reset(relaxed=False)
        total = 0
        for goal, duration in plan:
            chunks = max(1, round(duration / chunk_s))
            if limit is not None:
                chunks = min(chunks, limit - total)
            for _ in range(chunks):
                sim.step(goal, chunk_s)
                if sim.physics_fault:
                    return total
                total += 1
        return total

    healthy = run(None)
    if not sim.physics_fault:
        return True
    run(healthy)
    return False


def _inset(image: np.ndarray, inset: np.ndarray, border: int = 2) -> np.ndarray:
    """``inset`` pasted into the top-right corner of ``image`` with a dark frame."""
    out = image.copy()
    h, w = inset.shape[:2]
    width = out.shape[1]
    out[: h + 2 * border, width - w - 2 * border :] = 40
    out[border : border + h, width - w - border : width - border] = inset
    return out


def render_kidney_png(
    out_path: str | os.PathLike,
    seed: int = 0,
    bend_deg: float = DEFAULT_BEND_DEG,
    insertion_mm: float = DEFAULT_INSERTION_MM,
    roll_deg: float | None = None,
    width: int = 480,
    height: int = 360,
    tip_view: bool = True,
    force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
    pre_insertion_mm: float = 12.0,
    settle_s: float = 1.0,
) -> Path:
    """Sample a kidney, drive the scope into it and write a PNG of the scene.

    The scope is first inserted straight by ``pre_insertion_mm`` (its tip just past the end of the
    access sheath), then bent, rolled and advanced to ``insertion_mm`` together, each at its rate
    limit (bending while advancing, as a urologist does, keeps the tip off the pelvis wall), and
    left to settle for ``settle_s`` (see :func:`drive_scope`, which also survives a physics
    fault).

    Args:
        out_path: PNG file to write (parent folders are created).
        seed: seed of the anatomy generator.
        bend_deg: tendon bend, degrees (+-270).
        insertion_mm: insertion of the tube base along the ureter, mm.
        roll_deg: roll about the ureter axis, degrees; default: toward the kidney's lateral side,
            so the bend lies in the calyces' plane and in the image plane.
        width: image width, pixels.
        height: image height, pixels.
        tip_view: paste the endoscope tip view as an inset in the top-right corner.
        force_limit_n: contact force drawn fully red, N.
        pre_insertion_mm: straight insertion before bending starts, mm.
        settle_s: time the actuators are held at the end, s.

    Returns:
        The path written.
    """
    import imageio.v3 as iio

    from fbg_env.clinical_kidney import sample_kidney
    from fbg_env.scenes import KidneyScene
    from fbg_env.simulator import ActuatorState, ScopeSimulator

    anatomy = sample_kidney(np.random.default_rng(seed))
    sim = ScopeSimulator(scene=KidneyScene(anatomy))
    try:
        roll = (
            float(np.deg2rad(roll_deg))
            if roll_deg is not None
            else float(anatomy.lateral_azimuth_rad)
        )
        target = ActuatorState(insertion_mm, roll, float(np.deg2rad(bend_deg)))
        drive_scope(sim, target, pre_insertion_mm=pre_insertion_mm, settle_s=settle_s)
        renderer = SceneRenderer(sim, width, height, force_limit_n=force_limit_n)
        truth = sim.ground_truth()
        image = renderer.render(truth)
        if tip_view:
            inset = renderer.render_tip_view(
                truth, width=max(width // 3, 1), height=max(height // 3, 1)
            )
            image = _inset(image, inset)
        path = Path(out_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(path, image)
        return path
    finally:
        sim.close()
