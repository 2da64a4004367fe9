"""Fixed cameras: a pinhole :class:`Camera` and :func:`default_camera`, which frames the active
anatomy of a kidney scene (or the free tube). World units are mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class AnatomyScene(Protocol):
    """A scene built around an anatomy (a :class:`~fbg_env.sim.scenes.KidneyScene`): the camera
    frames its active anatomy, placed at ``offset_mm`` in the world."""

    @property
    def anatomy(self): ...

    @property
    def offset_mm(self) -> np.ndarray: ...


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

    * :class:`~fbg_env.sim.scenes.KidneyScene`: the active collecting system (pelvis, calyces and
      the last ``ureter_shown_mm`` of the ureter) seen along the kidney's antero-posterior axis
      ``e_ap``, so the lateral plane the calyces spread in (and a scope rolled toward ``e_lat``)
      lies in the image, with the entry axis pointing up.
    * Any other scene: the tube (base at the scene's entry point, along its z axis) and room for
      its bend toward the entry frame's +-x, seen along the entry frame's -y with x up, so the
      tube runs from left (base) to right (tip).
    """
    aspect = width / height
    scene = sim.scene
    if isinstance(scene, AnatomyScene):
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
