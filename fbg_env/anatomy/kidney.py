"""Procedural kidney collecting system: ureter, renal pelvis and calyces as a signed distance field.

The scope lives *inside* this anatomy, so the free space (the lumen) is where the signed distance
is negative and tissue is where it is positive. World units are mm, angles rad.

Frame (shared with the simulator):

* The ureteropelvic junction (UPJ), the scope's entry into the collecting system, is the origin.
* The entry axis is +z: the ureter is the segment from ``(0, 0, -ureter_length_mm)`` to the origin
  and the tube is pushed along +z through it.
* The kidney's lateral side points along the azimuth ``lateral_azimuth_rad`` around z, the unit
  vector ``e_lat = (cos a, sin a, 0)``; ``e_ap = e_z x e_lat`` is the antero-posterior direction.
  The renal pelvis is an ellipsoid whose principal axes are ``(e_lat, e_ap, e_z)``; its wall passes
  through the UPJ.
* Three calyx groups branch from the pelvis. A calyx points along a unit direction ``d`` whose
  angle from +z (its *deflection*, the tip bend needed to face it when coming up the ureter) is
  small for the upper pole (forward and sideways), about 90 degrees for the middle group and more
  than 120 degrees for the lower pole, which points back toward the entry side. The calyces of one
  group fan out antero-posteriorly (rotated toward ``+-e_ap``).

Every primitive (ureter and infundibula as capsules, cups as spheres, the pelvis as an ellipsoid)
has its own distance function; they are merged by a polynomial smooth minimum (blend radius
``blend_radius_mm``), which rounds the junctions into fillets. Use :func:`sample_kidney` with the
env's generator to draw an anatomy; the same generator state always yields the same anatomy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = [
    "ENTRY_AXIS",
    "GROUPS",
    "Calyx",
    "KidneyAnatomy",
]

#: Calyx group names, from the upper pole (forward) to the lower pole (back toward the entry).
GROUPS: tuple[str, str, str] = ("upper", "middle", "lower")

#: The scope's insertion direction at the UPJ, in every anatomy's frame.
ENTRY_AXIS = (0.0, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Anatomy records
# --------------------------------------------------------------------------------------------


def _vector(values: Any, name: str, shape: tuple[int, ...] = (3,)) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values of shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Calyx:
    """One calyx: an infundibulum (capsule) from the pelvis ending in a spherical cup.

    Attributes:
        group: 'upper', 'middle' or 'lower'.
        infundibulum_start_mm: (3,) start of the capsule axis, buried one radius inside the pelvis
            wall so the neck joins the pelvis without a gap, mm.
        infundibulum_end_mm: (3,) end of the capsule axis, which is also the cup centre, mm.
        infundibulum_radius_mm: Capsule radius, mm.
        infundibulum_length_mm: Length from the pelvis wall to the cup centre, mm.
        cup_center_mm: (3,) cup sphere centre, mm.
        cup_radius_mm: Cup sphere radius, mm.
        lumen_path_mm: optional (P, 3) polyline from the pelvis to the cup (major calyx and a
            curved infundibulum, :mod:`fbg_env.anatomy.clinical_kidney`): its lumen is the chain of
            capsules between consecutive points instead of the straight infundibulum, mm.
        lumen_radii_mm: (P - 1,) radius of each capsule of ``lumen_path_mm``, mm.
    """

    group: str
    infundibulum_start_mm: np.ndarray
    infundibulum_end_mm: np.ndarray
    infundibulum_radius_mm: float
    infundibulum_length_mm: float
    cup_center_mm: np.ndarray
    cup_radius_mm: float
    lumen_path_mm: np.ndarray | None = None
    lumen_radii_mm: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.group not in GROUPS:
            raise ValueError(f"Calyx.group: expected one of {GROUPS}, got {self.group!r}")
        for name in ("infundibulum_start_mm", "infundibulum_end_mm", "cup_center_mm"):
            object.__setattr__(self, name, _vector(getattr(self, name), f"Calyx.{name}"))
        for name in ("infundibulum_radius_mm", "infundibulum_length_mm", "cup_radius_mm"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Calyx.{name}: must be finite and > 0, got {value!r}")
            object.__setattr__(self, name, value)
        if np.allclose(self.infundibulum_start_mm, self.infundibulum_end_mm):
            raise ValueError("Calyx.infundibulum_end_mm: must differ from infundibulum_start_mm")
        if (self.lumen_path_mm is None) != (self.lumen_radii_mm is None):
            raise ValueError("Calyx: give both lumen_path_mm and lumen_radii_mm, or neither")
        if self.lumen_path_mm is not None:
            path = np.array(self.lumen_path_mm, dtype=np.float64)
            if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != 3:
                raise ValueError(f"Calyx.lumen_path_mm: expected (P >= 2, 3), got {path.shape}")
            radii = _vector(self.lumen_radii_mm, "Calyx.lumen_radii_mm", (path.shape[0] - 1,))
            if not np.all(np.isfinite(path)) or np.any(radii <= 0):
                raise ValueError("Calyx: lumen_path_mm must be finite and lumen_radii_mm > 0")
            path.setflags(write=False)
            object.__setattr__(self, "lumen_path_mm", path)
            object.__setattr__(self, "lumen_radii_mm", radii)

    def lumen_segments(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """The capsules (start, end, radius) of the calyx's neck: the lumen path's, or the
        straight infundibulum."""
        if self.lumen_path_mm is None:
            return [
                (self.infundibulum_start_mm, self.infundibulum_end_mm, self.infundibulum_radius_mm)
            ]
        path, radii = self.lumen_path_mm, self.lumen_radii_mm
        return [(path[i], path[i + 1], float(radii[i])) for i in range(len(radii))]

    @property
    def direction(self) -> np.ndarray:
        """(3,) unit vector along the infundibulum, from the pelvis toward the cup."""
        axis = self.infundibulum_end_mm - self.infundibulum_start_mm
        return axis / np.linalg.norm(axis)

    @property
    def deflection_rad(self) -> float:
        """Angle between the entry axis (+z) and :attr:`direction`: the tip bend to face it, rad."""
        return float(np.arccos(np.clip(self.direction[2], -1.0, 1.0)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (lists of floats, mm)."""
        return {
            f.name: (v.tolist() if isinstance(v, np.ndarray) else v)
            for f in fields(self)
            for v in [getattr(self, f.name)]
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calyx):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]  # mutable-looking array fields: not hashable


@dataclass(frozen=True, eq=False)
class KidneyAnatomy:
    """A sampled collecting system and its signed distance field (mm; negative in the lumen).

    Attributes:
        ureter_radius_mm: Ureter lumen radius, mm.
        ureter_length_mm: Ureter length; it runs from ``(0, 0, -ureter_length_mm)`` to the UPJ, mm.
        pelvis_center_mm: (3,) centre of the pelvis ellipsoid, mm.
        pelvis_semi_axes_mm: (3,) semi-axes along the columns of ``pelvis_axes``, mm.
        pelvis_axes: (3, 3) rotation whose columns are the ellipsoid's principal axes in the world
            frame (``e_lat``, ``e_ap``, ``e_z``).
        lateral_azimuth_rad: Azimuth of the kidney's lateral direction about the entry axis, rad.
        calyces: The calyces, grouped upper, middle, lower in that order.
        targets_mm: (K, 3) one target point (a stone) per calyx, inside its cup, mm; row ``k``
            belongs to ``calyces[k]``.
        blend_radius_mm: Smooth-union blend width, mm.
        margin_mm: Extra space around the lumen in :meth:`bounds_mm`, mm.
        entry_point_mm: (3,) the UPJ, the origin.
        entry_axis: (3,) unit insertion direction, +z.
        lower_ipa_rad: the lower-pole infundibulopelvic angle it was drawn with, rad (None if
            none was).
    """

    ureter_radius_mm: float
    ureter_length_mm: float
    pelvis_center_mm: np.ndarray
    pelvis_semi_axes_mm: np.ndarray
    pelvis_axes: np.ndarray
    lateral_azimuth_rad: float
    calyces: tuple[Calyx, ...]
    targets_mm: np.ndarray
    blend_radius_mm: float = 2.0
    margin_mm: float = 3.0
    entry_point_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    entry_axis: np.ndarray = field(default_factory=lambda: np.array(ENTRY_AXIS))
    lower_ipa_rad: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.lower_ipa_rad is not None:
            set_(self, "lower_ipa_rad", float(self.lower_ipa_rad))
        for name in ("ureter_radius_mm", "ureter_length_mm", "blend_radius_mm", "margin_mm"):
            value = float(getattr(self, name))
            low_ok = value >= 0 if name in ("blend_radius_mm", "margin_mm") else value > 0
            if not (math.isfinite(value) and low_ok):
                raise ValueError(
                    f"KidneyAnatomy.{name}: must be finite and positive, got {value!r}"
                )
            set_(self, name, value)
        set_(self, "lateral_azimuth_rad", float(self.lateral_azimuth_rad))
        set_(self, "pelvis_center_mm", _vector(self.pelvis_center_mm, "pelvis_center_mm"))
        set_(self, "pelvis_semi_axes_mm", _vector(self.pelvis_semi_axes_mm, "pelvis_semi_axes_mm"))
        if np.any(self.pelvis_semi_axes_mm <= 0):
            raise ValueError("KidneyAnatomy.pelvis_semi_axes_mm: must be > 0")
        set_(self, "pelvis_axes", _vector(self.pelvis_axes, "pelvis_axes", (3, 3)))
        if not np.allclose(self.pelvis_axes.T @ self.pelvis_axes, np.eye(3), atol=1e-9):
            raise ValueError("KidneyAnatomy.pelvis_axes: must be a rotation (orthonormal columns)")
        calyces = tuple(self.calyces)
        if not calyces or not all(isinstance(c, Calyx) for c in calyces):
            raise ValueError("KidneyAnatomy.calyces: expected a non-empty tuple of Calyx")
        set_(self, "calyces", calyces)
        set_(self, "targets_mm", _vector(self.targets_mm, "targets_mm", (len(calyces), 3)))
        set_(self, "entry_point_mm", _vector(self.entry_point_mm, "entry_point_mm"))
        set_(self, "entry_axis", _vector(self.entry_axis, "entry_axis"))

    # ---------------------------------------------------------------- convenience accessors
    @property
    def target_groups(self) -> tuple[str, ...]:
        """Group name of each row of :attr:`targets_mm`."""
        return tuple(c.group for c in self.calyces)

    def target_indices(self, group: str) -> np.ndarray:
        """Indices into :attr:`targets_mm` (and :attr:`calyces`) of the calyces in ``group``."""
        if group not in GROUPS:
            raise ValueError(f"group: expected one of {GROUPS}, got {group!r}")
        return np.array([k for k, c in enumerate(self.calyces) if c.group == group], dtype=np.int64)

    @property
    def ureter_start_mm(self) -> np.ndarray:
        """(3,) proximal end of the ureter axis, ``(0, 0, -ureter_length_mm)``, mm."""
        return self.entry_point_mm - self.ureter_length_mm * self.entry_axis

    # ---------------------------------------------------------------- geometry
    def signed_distance(self, points_mm: np.ndarray) -> np.ndarray:
        """Signed distance to the lumen wall, mm: negative in the lumen, positive in tissue.

        The field is the polynomial smooth minimum (blend width ``k = blend_radius_mm``,
        ``smin(a, b) = min(a, b) - max(k - |a - b|, 0)^2 / (4k)``) of the primitives' distances.
        Capsules and spheres are exact Euclidean distances; the pelvis uses the first-order
        ellipsoid estimate ``k0 (k0 - 1) / k1`` with ``k0 = |q / a|``, ``k1 = |q / a^2|`` (``q`` the
        point in the ellipsoid frame, ``a`` the semi-axes). That estimate is exact on the surface
        and its error grows roughly quadratically with distance. Measured against the exact
        distance for the most elongated default pelvis (semi-axes 15 x 8 x 10 mm): <= 0.02 mm at
        |d| = 1 mm, 0.1 mm at 2 mm, 0.25 mm at 3 mm, 0.3 mm (outside) to 1 mm (inside) at 5 mm;
        near-spherical pelves are 5x better. Far from the wall it is not a true distance (its
        gradient can reach ~3), so do not use it for sphere tracing. The smooth minimum moves
        the surface only near junctions (outward by at most ``k / 4`` mm, a fillet).

        Args:
            points_mm: (N, 3) or (3,) query points, mm.

        Returns:
            (N,) (or scalar-shaped ()) signed distances, mm.
        """
        points = np.asarray(points_mm, dtype=np.float64)
        single = points.ndim == 1
        points = np.atleast_2d(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points_mm: expected shape (N, 3), got {np.shape(points_mm)}")
        k = self.blend_radius_mm
        dist = _capsule_sdf(
            points, self.ureter_start_mm, self.entry_point_mm, self.ureter_radius_mm
        )
        dist = _smooth_min(
            dist,
            _ellipsoid_sdf(
                points, self.pelvis_center_mm, self.pelvis_axes, self.pelvis_semi_axes_mm
            ),
            k,
        )
        for calyx in self.calyces:
            for start, end, radius in calyx.lumen_segments():
                dist = _smooth_min(dist, _capsule_sdf(points, start, end, radius), k)
            offset = points - calyx.cup_center_mm
            cup = np.sqrt(np.einsum("ij,ij->i", offset, offset)) - calyx.cup_radius_mm
            dist = _smooth_min(dist, cup, k)
        return dist[0] if single else dist

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box containing the whole lumen plus ``margin_mm`` on every side, mm.

        Returns:
            ``(lower (3,), upper (3,))``.
        """
        lows, highs = [], []

        def add(center: np.ndarray, half: np.ndarray | float) -> None:
            lows.append(center - half)
            highs.append(center + half)

        for point in (self.ureter_start_mm, self.entry_point_mm):
            add(point, self.ureter_radius_mm)
        # Exact box of a rotated ellipsoid: half-extent_i = |row i of (R diag(a))|.
        half = np.linalg.norm(self.pelvis_axes * self.pelvis_semi_axes_mm[None, :], axis=1)
        add(self.pelvis_center_mm, half)
        for calyx in self.calyces:
            for start, end, radius in calyx.lumen_segments():
                add(start, radius)
                add(end, radius)
            add(calyx.cup_center_mm, calyx.cup_radius_mm)
        pad = self.margin_mm + self.blend_radius_mm / 4.0  # smooth union may bulge by k/4
        return np.min(lows, axis=0) - pad, np.max(highs, axis=0) + pad

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record of the anatomy (lists of floats; mm, rad)."""
        record: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "calyces":
                record[f.name] = [c.to_dict() for c in value]
            elif isinstance(value, np.ndarray):
                record[f.name] = value.tolist()
            else:
                record[f.name] = value
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> KidneyAnatomy:
        """Rebuild an anatomy from :meth:`to_dict` output."""
        data = dict(record)
        data["calyces"] = tuple(Calyx(**c) for c in data["calyces"])
        return cls(**data)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KidneyAnatomy):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]


# --------------------------------------------------------------------------------------------
# Distance primitives (vectorised over (N, 3) points)
# --------------------------------------------------------------------------------------------


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum; equals min(a, b) where |a - b| >= k, never above it."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0)
    return np.minimum(a, b) - h * h * (0.25 / k)


def _capsule_sdf(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """Distance to the capsule around segment a-b (mm)."""
    ab = b - a
    ab2 = float(ab @ ab)
    pa = points - a
    along = pa @ ab
    t = np.clip(along / ab2, 0.0, 1.0)
    # |pa - t ab|^2 expanded, to avoid another (N, 3) temporary.
    dist2 = np.einsum("ij,ij->i", pa, pa) - t * (2.0 * along - t * ab2)
    return np.sqrt(np.maximum(dist2, 0.0)) - radius


def _ellipsoid_sdf(
    points: np.ndarray, center: np.ndarray, axes: np.ndarray, semi_axes: np.ndarray
) -> np.ndarray:
    """First-order ellipsoid distance estimate k0 (k0 - 1) / k1 (exact on the surface), mm."""
    local = (points - center) @ axes  # coordinates along the principal axes
    scaled = local / semi_axes
    k0 = np.sqrt(np.einsum("ij,ij->i", scaled, scaled))
    scaled /= semi_axes
    k1 = np.sqrt(np.einsum("ij,ij->i", scaled, scaled))
    # At the centre k0 = k1 = 0 and the limit is -(a value between the semi-axes); use the smallest.
    tiny = 1e-12
    safe = k1 > tiny
    out = np.full(points.shape[0], -float(np.min(semi_axes)))
    out[safe] = k0[safe] * (k0[safe] - 1.0) / k1[safe]
    return out
