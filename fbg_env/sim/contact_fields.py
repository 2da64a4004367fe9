"""What the tube can touch, as signed distance fields with a contact law each.

A field answers, for points on the tube's centreline (world, mm), how deep the tube surface
(radius ``r``) reaches into it (``depth`` > 0 in contact, mm) and the unit normal that pushes
the tube back out. Distributed fields (the kidney wall, the access sheath) give a line load
per element of tube; a point field (the probe) gives one contact at the closest point of the
tube's axis. Scenes own their fields (:meth:`fbg_env.sim.scenes.Scene.contact_fields`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbg_env.anatomy.sdf_grid import SdfGrid
from fbg_env.sim.tissue import ContactLaw


@dataclass(frozen=True)
class WallField:
    """A lumen wall from a gridded signed distance (positive in tissue), applying past an axial
    plane: where ``(p - entry_mm) . axis >= min_depth_mm`` (the sheath lines the rest).

    Attributes:
        name: the body's name in ground truth (e.g. ``"kidney0"``).
        law: its :class:`~fbg_env.sim.tissue.ContactLaw` (line load).
        grid: the anatomy's field, in the anatomy's frame.
        offset_mm: (3,) world position of the anatomy frame's origin, mm.
        entry_mm: (3,) world point of the axial plane (the ureteropelvic junction), mm.
        axis: (3,) unit entry axis.
        min_depth_mm: the field applies from this axial depth on, mm.
    """

    name: str
    law: ContactLaw
    grid: SdfGrid
    offset_mm: np.ndarray
    entry_mm: np.ndarray
    axis: np.ndarray
    min_depth_mm: float

    point_contact = False

    def depth_normal(
        self, centres_mm: np.ndarray, tube_radius_mm: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Indentation depth (K,) mm (-inf outside the field's region) and normals (K, 3)."""
        distance, gradient = self.grid.query(centres_mm - self.offset_mm)
        norm = np.sqrt(np.einsum("ij,ij->i", gradient, gradient))
        normal = -gradient / np.maximum(norm, 1e-12)[:, None]
        depth = distance + tube_radius_mm
        axial = (centres_mm - self.entry_mm) @ self.axis
        return np.where(axial >= self.min_depth_mm, depth, -np.inf), normal


@dataclass(frozen=True)
class SheathField:
    """The ureteral access sheath: a straight tube of inner radius ``radius_mm`` around the
    entry axis, up to ``end_depth_mm`` along it (negative: before the entry point).

    Attributes:
        name: the body's name in ground truth (e.g. ``"sheath0"``).
        law: its :class:`~fbg_env.sim.tissue.ContactLaw` (line load).
        entry_mm: (3,) world point on the axis (the ureteropelvic junction), mm.
        axis: (3,) unit entry axis.
        radius_mm: inner radius of the sheath, mm.
        end_depth_mm: axial depth of the sheath's distal end, mm.
    """

    name: str
    law: ContactLaw
    entry_mm: np.ndarray
    axis: np.ndarray
    radius_mm: float
    end_depth_mm: float

    point_contact = False

    def depth_normal(
        self, centres_mm: np.ndarray, tube_radius_mm: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Indentation depth (K,) mm (-inf past the sheath's end) and normals (K, 3)."""
        offset = centres_mm - self.entry_mm
        axial = offset @ self.axis
        radial = offset - axial[:, None] * self.axis
        rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        normal = -radial / np.maximum(rho, 1e-12)[:, None]
        depth = rho - self.radius_mm + tube_radius_mm
        return np.where(axial < self.end_depth_mm, depth, -np.inf), normal


@dataclass(frozen=True)
class SphereField:
    """A rigid sphere (the paper's probe tip) the tube touches from outside: a point contact
    at the closest point of the tube's axis.

    Attributes:
        name: the body's name in ground truth (``"probe"``).
        law: its :class:`~fbg_env.sim.tissue.ContactLaw` (point contact, N/mm).
        centre_mm: (3,) world centre, mm.
        radius_mm: sphere radius, mm.
        force_n: if set, the sphere is force-controlled: while it touches, it presses with
            exactly this normal force (N) whatever the indentation (an ideal force loop: a dead
            load, so no contact stiffness holds the tube back); otherwise ``law`` applies.
        attached: a force-controlled sphere that has touched the tube follows it: its load
            applies whatever the indentation.
    """

    name: str
    law: ContactLaw
    centre_mm: np.ndarray
    radius_mm: float
    force_n: float | None = None
    attached: bool = False

    point_contact = True

    def closest(
        self, starts_mm: np.ndarray, ends_mm: np.ndarray, tube_radius_mm: float
    ) -> tuple[int, float, np.ndarray, float, np.ndarray]:
        """The closest point to the centre on the axis pieces ``starts -> ends`` (K, 3):
        (piece index, fraction along it, point (3,), depth mm, normal (3,))."""
        span = ends_mm - starts_mm
        length2 = np.maximum(np.einsum("ij,ij->i", span, span), 1e-12)
        t = (
            np.clip(
                np.einsum("ij,j->i", span, self.centre_mm) - np.einsum("ij,ij->i", span, starts_mm),
                0.0,
                None,
            )
            / length2
        )
        t = np.minimum(t, 1.0)
        points = starts_mm + t[:, None] * span
        offset = points - self.centre_mm
        dist2 = np.einsum("ij,ij->i", offset, offset)
        k = int(np.argmin(dist2))
        dist = float(np.sqrt(dist2[k]))
        normal = offset[k] / max(dist, 1e-12)
        return k, float(t[k]), points[k], tube_radius_mm + self.radius_mm - dist, normal
