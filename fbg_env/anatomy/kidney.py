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
    "GROUPS",
    "Calyx",
    "KidneyAnatomy",
    "KidneyConfig",
    "sample_kidney",
]

#: Calyx group names, from the upper pole (forward) to the lower pole (back toward the entry).
GROUPS: tuple[str, str, str] = ("upper", "middle", "lower")

_ENTRY_AXIS = (0.0, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


def _check_range(
    name: str, value: Any, low: float = 0.0, high: float = math.inf, strict_low: bool = True
) -> None:
    """Raise ValueError unless ``value`` is a finite pair with low < (=) lo <= hi <= high."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"KidneyConfig.{name}: expected a (low, high) pair, got {value!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"KidneyConfig.{name}: bounds must be finite, got {value!r}")
    if lo > hi:
        raise ValueError(f"KidneyConfig.{name}: low {lo} exceeds high {hi}")
    too_low = lo <= low if strict_low else lo < low
    if too_low or hi > high:
        relation = ">" if strict_low else ">="
        raise ValueError(
            f"KidneyConfig.{name}: bounds must satisfy low {relation} {low} and high <= {high}, "
            f"got {value!r}"
        )


def _check_scalar(name: str, value: Any, low: float = 0.0, strict_low: bool = True) -> None:
    """Raise ValueError unless ``value`` is finite and above ``low`` (or equal if not strict)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"KidneyConfig.{name}: expected a number, got {value!r}") from None
    if not math.isfinite(number) or (number <= low if strict_low else number < low):
        relation = ">" if strict_low else ">="
        raise ValueError(f"KidneyConfig.{name}: must be finite and {relation} {low}, got {value!r}")


@dataclass(frozen=True)
class KidneyConfig:
    """Ranges :func:`sample_kidney` draws a kidney from (uniformly, bounds inclusive).

    Pairs are ``(low, high)``; set ``low == high`` to fix a value. Lengths in mm, angles in rad.

    Attributes:
        ureter_radius_mm: Lumen radius of the ureter, mm. 3.0 leaves 1 mm clearance around the
            2 mm-radius sensing tube.
        ureter_length_mm: Length of the straight ureter below the UPJ, mm. 130 mm holds the whole
            120 mm tube when its tip starts at the UPJ.
        pelvis_lateral_semi_axis_mm: Pelvis semi-axis toward the lateral side (``e_lat``), mm.
        pelvis_ap_semi_axis_mm: Antero-posterior pelvis semi-axis (``e_ap``), mm; the pelvis is
            flatter this way.
        pelvis_axial_semi_axis_mm: Pelvis semi-axis along the entry axis (z), mm.
        pelvis_lateral_offset_mm: Offset of the pelvis centre from the ureter axis toward ``e_lat``,
            mm. The centre's height is then chosen so the pelvis wall passes through the UPJ.
        lateral_azimuth_rad: Azimuth of ``e_lat`` around the entry axis, rad.
        upper_calyces, middle_calyces, lower_calyces: Number of calyces in each group (>= 0, at
            least one calyx in total).
        upper_deflection_rad, middle_deflection_rad, lower_deflection_rad: Angle between the
            entry axis and a calyx's *central* direction (in the lateral plane spanned by +z and
            ``e_lat``), rad. The antero-posterior fan (below) tilts the actual direction, which
            moves its angle from +z toward 90 degrees: a lower calyx at central angle ``t`` and fan
            angle ``f`` needs ``acos(cos(f) cos(t))`` of deflection (> 120 degrees with the
            defaults: t >= 2.25, |f| <= 0.55).
        calyx_fan_rad: Half-angle over which a group's calyces fan out antero-posteriorly, drawn
            once per group, rad; ``n`` calyces sit at ``-fan, ..., +fan`` (one calyx: 0).
        calyx_jitter_rad: Each calyx's fan angle is also perturbed by ``U(-jitter, jitter)``, rad.
        infundibulum_radius_mm: Infundibulum (calyx neck) radius, mm (diameter 5-8 mm).
        infundibulum_length_mm: Infundibulum length from the pelvis wall to the cup centre, mm.
        cup_radius_mm: Radius of the spherical calyx cup, mm (diameter 8-10 mm).
        target_clearance_mm: Minimum distance from a target (a stone) to its cup's wall, mm. The
            target is drawn uniformly in the ball of radius ``cup_radius - target_clearance``
            around the cup centre, so the tube (radius 2 mm) fits around it.
        blend_radius_mm: Width of the polynomial smooth-min blend between primitives, mm.
        margin_mm: Extra space around the lumen in :meth:`KidneyAnatomy.bounds_mm`, mm; keep it
            above one meshing voxel.
    """

    ureter_radius_mm: float = 3.0
    ureter_length_mm: float = 130.0
    pelvis_lateral_semi_axis_mm: tuple[float, float] = (11.0, 15.0)
    pelvis_ap_semi_axis_mm: tuple[float, float] = (8.0, 10.0)
    pelvis_axial_semi_axis_mm: tuple[float, float] = (10.0, 13.0)
    pelvis_lateral_offset_mm: tuple[float, float] = (0.0, 3.0)
    lateral_azimuth_rad: tuple[float, float] = (-math.pi, math.pi)
    upper_calyces: int = 2
    middle_calyces: int = 2
    lower_calyces: int = 2
    upper_deflection_rad: tuple[float, float] = (0.45, 0.85)
    middle_deflection_rad: tuple[float, float] = (1.40, 1.75)
    lower_deflection_rad: tuple[float, float] = (2.25, 2.55)
    calyx_fan_rad: tuple[float, float] = (0.30, 0.50)
    calyx_jitter_rad: float = 0.05
    infundibulum_radius_mm: tuple[float, float] = (2.5, 4.0)
    infundibulum_length_mm: tuple[float, float] = (10.0, 20.0)
    cup_radius_mm: tuple[float, float] = (4.0, 5.0)
    target_clearance_mm: float = 2.5
    blend_radius_mm: float = 2.0
    margin_mm: float = 3.0

    def __post_init__(self) -> None:
        _check_scalar("ureter_radius_mm", self.ureter_radius_mm)
        _check_scalar("ureter_length_mm", self.ureter_length_mm)
        for name in (
            "pelvis_lateral_semi_axis_mm",
            "pelvis_ap_semi_axis_mm",
            "pelvis_axial_semi_axis_mm",
            "infundibulum_radius_mm",
            "infundibulum_length_mm",
            "cup_radius_mm",
        ):
            _check_range(name, getattr(self, name))
        _check_range("pelvis_lateral_offset_mm", self.pelvis_lateral_offset_mm, strict_low=False)
        if self.pelvis_lateral_offset_mm[1] >= self.pelvis_lateral_semi_axis_mm[0]:
            raise ValueError(
                "KidneyConfig.pelvis_lateral_offset_mm: must stay below the smallest "
                f"pelvis_lateral_semi_axis_mm {self.pelvis_lateral_semi_axis_mm[0]}, "
                f"got {self.pelvis_lateral_offset_mm!r}"
            )
        _check_range(
            "lateral_azimuth_rad", self.lateral_azimuth_rad, low=-2 * math.pi, high=2 * math.pi
        )
        for group in GROUPS:
            name = f"{group}_deflection_rad"
            _check_range(name, getattr(self, name), low=0.0, high=math.pi, strict_low=False)
            count_name = f"{group}_calyces"
            count = getattr(self, count_name)
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
                raise ValueError(f"KidneyConfig.{count_name}: expected an int >= 0, got {count!r}")
        if self.upper_calyces + self.middle_calyces + self.lower_calyces < 1:
            raise ValueError(
                "KidneyConfig.upper_calyces: the kidney needs at least one calyx "
                "(upper_calyces + middle_calyces + lower_calyces >= 1)"
            )
        _check_range("calyx_fan_rad", self.calyx_fan_rad, high=math.pi / 2, strict_low=False)
        _check_scalar("calyx_jitter_rad", self.calyx_jitter_rad, strict_low=False)
        _check_scalar("target_clearance_mm", self.target_clearance_mm, strict_low=False)
        if self.target_clearance_mm >= self.cup_radius_mm[0]:
            raise ValueError(
                "KidneyConfig.target_clearance_mm: must be below the smallest cup_radius_mm "
                f"{self.cup_radius_mm[0]}, got {self.target_clearance_mm!r}"
            )
        _check_scalar("blend_radius_mm", self.blend_radius_mm, strict_low=False)
        _check_scalar("margin_mm", self.margin_mm, strict_low=False)

    def calyx_count(self, group: str) -> int:
        """Number of calyces configured for ``group`` ('upper', 'middle' or 'lower')."""
        if group not in GROUPS:
            raise ValueError(f"group: expected one of {GROUPS}, got {group!r}")
        return int(getattr(self, f"{group}_calyces"))

    def deflection_range_rad(self, group: str) -> tuple[float, float]:
        """Central-direction angle range from the entry axis for ``group``, rad."""
        if group not in GROUPS:
            raise ValueError(f"group: expected one of {GROUPS}, got {group!r}")
        lo, hi = getattr(self, f"{group}_deflection_rad")
        return float(lo), float(hi)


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
    """

    group: str
    infundibulum_start_mm: np.ndarray
    infundibulum_end_mm: np.ndarray
    infundibulum_radius_mm: float
    infundibulum_length_mm: float
    cup_center_mm: np.ndarray
    cup_radius_mm: float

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
    entry_axis: np.ndarray = field(default_factory=lambda: np.array(_ENTRY_AXIS))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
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
            neck = _capsule_sdf(
                points,
                calyx.infundibulum_start_mm,
                calyx.infundibulum_end_mm,
                calyx.infundibulum_radius_mm,
            )
            dist = _smooth_min(dist, neck, k)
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
            add(calyx.infundibulum_start_mm, calyx.infundibulum_radius_mm)
            add(calyx.infundibulum_end_mm, calyx.infundibulum_radius_mm)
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


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    lo, hi = float(bounds[0]), float(bounds[1])
    return lo if lo == hi else float(rng.uniform(lo, hi))


def _ellipsoid_exit(
    center: np.ndarray, axes: np.ndarray, semi_axes: np.ndarray, direction: np.ndarray
) -> float:
    """Distance from the ellipsoid centre to its wall along a unit direction, mm."""
    local = axes.T @ direction
    return float(1.0 / np.sqrt(np.sum((local / semi_axes) ** 2)))


def sample_kidney(rng: np.random.Generator, config: KidneyConfig | None = None) -> KidneyAnatomy:
    """Draw a kidney collecting system; every random number comes from ``rng``.

    The same generator state and config always give an identical anatomy.

    Args:
        rng: The caller's generator (e.g. the env's ``self.np_random``).
        config: Ranges to draw from; ``KidneyConfig()`` by default.

    Returns:
        The sampled :class:`KidneyAnatomy` (mm, rad).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    cfg = KidneyConfig() if config is None else config

    azimuth = _uniform(rng, cfg.lateral_azimuth_rad)
    e_lat = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    e_z = np.array(_ENTRY_AXIS)
    e_ap = np.cross(e_z, e_lat)
    axes = np.column_stack([e_lat, e_ap, e_z])

    semi = np.array(
        [
            _uniform(rng, cfg.pelvis_lateral_semi_axis_mm),
            _uniform(rng, cfg.pelvis_ap_semi_axis_mm),
            _uniform(rng, cfg.pelvis_axial_semi_axis_mm),
        ]
    )
    offset = _uniform(rng, cfg.pelvis_lateral_offset_mm)
    # The wall crosses the ureter axis (lateral coordinate -offset in the ellipsoid frame) at z = 0.
    height = semi[2] * math.sqrt(1.0 - (offset / semi[0]) ** 2)
    center = offset * e_lat + height * e_z

    calyces: list[Calyx] = []
    targets: list[np.ndarray] = []
    for group in GROUPS:
        count = cfg.calyx_count(group)
        if count == 0:
            continue
        fan = _uniform(rng, cfg.calyx_fan_rad)
        fan_angles = np.linspace(-fan, fan, count) if count > 1 else np.zeros(1)
        for fan_angle in fan_angles:
            central = _uniform(rng, cfg.deflection_range_rad(group))
            tilt = float(fan_angle) + _uniform(rng, (-cfg.calyx_jitter_rad, cfg.calyx_jitter_rad))
            in_plane = math.sin(central) * e_lat + math.cos(central) * e_z
            direction = math.cos(tilt) * in_plane + math.sin(tilt) * e_ap
            radius = _uniform(rng, cfg.infundibulum_radius_mm)
            length = _uniform(rng, cfg.infundibulum_length_mm)
            cup_radius = _uniform(rng, cfg.cup_radius_mm)
            wall = center + _ellipsoid_exit(center, axes, semi, direction) * direction
            end = wall + length * direction
            calyces.append(
                Calyx(
                    group=group,
                    infundibulum_start_mm=wall - radius * direction,
                    infundibulum_end_mm=end,
                    infundibulum_radius_mm=radius,
                    infundibulum_length_mm=length,
                    cup_center_mm=end,
                    cup_radius_mm=cup_radius,
                )
            )
            # Stone: uniform in the ball keeping target_clearance from the cup wall.
            unit = rng.normal(size=3)
            unit /= max(float(np.linalg.norm(unit)), 1e-12)
            reach = (cup_radius - cfg.target_clearance_mm) * float(rng.uniform()) ** (1.0 / 3.0)
            targets.append(end + reach * unit)

    return KidneyAnatomy(
        ureter_radius_mm=float(cfg.ureter_radius_mm),
        ureter_length_mm=float(cfg.ureter_length_mm),
        pelvis_center_mm=center,
        pelvis_semi_axes_mm=semi,
        pelvis_axes=axes,
        lateral_azimuth_rad=azimuth,
        calyces=tuple(calyces),
        targets_mm=np.array(targets),
        blend_radius_mm=float(cfg.blend_radius_mm),
        margin_mm=float(cfg.margin_mm),
    )
