"""Kidney collecting systems drawn from clinical measurements.

:func:`sample_kidney` draws a :class:`~fbg_env.anatomy.KidneyAnatomy` (ureter and UPJ, a pelvis
distended by irrigation, major calyces, infundibula, minor-calyx cups and one target stone per
cup) from the distributions of :class:`KidneyConfig`. Every number comes from the caller's
generator; the same generator state and config give the same kidney.

Clinical measurements and what is drawn from them
-------------------------------------------------

Each quantity: the measurement (source) -> what is drawn here.

* Lower-pole infundibulopelvic angle (IPA): 75.8 +/- 15.3 deg on 3D CT of 52 collecting systems;
  in ureteroscopy patients median 55 deg, range 7-122 deg -> normal of the CT figures truncated
  to [30, 120] deg (``lower_ipa_deg``; pin it for a study).
* Lower infundibulum: width 4.25 +/- 1.66 mm and length 11.95 +/- 6.52 mm on IVU, longer than
  22 mm in 9.7 % of kidneys; diameter 7.5 +/- 2.9 mm on CT -> width normal of the IVU figures,
  truncated to [2.5, 9] mm (often narrower than the 4 mm tube); length log-normal of that mean
  and SD (7 % above 22 mm), truncated to [4, 30] mm.
* Other infundibula: diameter 7.5 +/- 2.9 mm on CT -> normal, truncated to [4.5, 12] mm; lengths
  as the lower pole's.
* Minor calyces: 8 in 51 % of kidneys, 7 in 30 % (range 4-18); 2.37 +/- 0.75 in the lower pole
  -> a total of 5-10 with those weights; 1-4 in the lower pole (mean 2.37, SD 0.73); the rest
  split between the upper and middle groups.
* Major calyces: 2-3 -> one trunk per group with calyces (upper, lower, and middle when it has
  any), 8-11 mm wide.
* Pelvis: AP diameter about 5-17 mm undistended, larger under irrigation at 30-40 mmHg (a pig
  UPJ's cross-section grows from about 20 to 73 mm^2 under pressure) -> distended ellipsoid,
  semi-axes lateral 12-16, antero-posterior 8-12, axial 11-15 mm.
* Ureter: about 4.3 mm (95 % <= 6.9 mm) -> a 3 mm lumen radius, the access sheath's, which the
  4 mm tube passes.
* Kidney length about 110 mm -> not drawn (see "Where the calyces are").
* Scope deflection 270-275 deg both ways -> ``ScopeConfig.max_bend_rad`` (270 deg).

The IPA is the angle between the ureteropelvic axis and the lower infundibulum's axis, so the
lower infundibulum points ``180 deg - IPA`` away from the scope's entry axis: a steep (small) IPA
needs a large deflection, the clinical marker of a difficult lower pole. Upper infundibula point
15-45 deg from the entry axis (cranially), middle ones 70-100 deg (laterally).

Where the calyces are
---------------------
Clinically the scope reaches a calyx by its active deflection plus the passive bending of its
shaft against the pelvis. The simulated scope bends actively only over its distal bending
section, as a near constant-curvature arc. Each minor calyx is therefore placed where that arc
(``ScopeConfig.bending_length_mm``, starting a drawn height above the UPJ: ``bend_start_mm``,
for the lower pole ``lower_bend_start_mm``, which reaches down into the proximal ureter) faces
it: the infundibulum follows the arc's last ``length`` mm, so its chord points at the drawn
angle, and the major calyx follows the arc from where it leaves the pelvis (for a lower calyx
placed from below the UPJ, from the proximal ureter: a UPJ funnel toward the lower pole). The
collecting system is thereby coherent and every calyx has a free-space approach at its final
pose, while what makes calyces hard clinically stays: steep IPAs need retroflexion (bends beyond
180 deg), long narrow lower infundibula (often narrower than the 4 mm tube) must be dilated by
the tube, and the approach, which the controller has to find, drags the tube along the UPJ,
the pelvis and the other calyces. The price is a craniocaudal extent of the collecting system of
~50-70 mm rather than the ~80 mm inside a 110 mm kidney.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbg_env.anatomy.kidney import ENTRY_AXIS, GROUPS, Calyx, KidneyAnatomy
from fbg_env.sim.scope_config import ScopeConfig

__all__ = ["KidneyConfig", "TruncatedNormal", "sample_kidney"]


@dataclass(frozen=True)
class TruncatedNormal:
    """A normal distribution (``mean``, ``sd``) truncated to ``[low, high]`` (any unit);
    ``sd = 0`` pins the value at ``mean``. With ``log_normal`` the mean and SD are those of a
    log-normal variable (the skewed infundibular lengths)."""

    mean: float
    sd: float
    low: float
    high: float
    log_normal: bool = False

    def __post_init__(self) -> None:
        values = (self.mean, self.sd, self.low, self.high)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ValueError(f"TruncatedNormal: expected finite numbers, got {values!r}")
        if self.sd < 0 or self.low > self.high or not self.low <= self.mean <= self.high:
            raise ValueError(
                "TruncatedNormal: need sd >= 0 and low <= mean <= high, got "
                f"mean={self.mean}, sd={self.sd}, low={self.low}, high={self.high}"
            )
        if self.log_normal and self.low <= 0:
            raise ValueError(f"TruncatedNormal: a log-normal needs low > 0, got {self.low}")

    @classmethod
    def pinned(cls, value: float) -> TruncatedNormal:
        """Always ``value``."""
        return cls(float(value), 0.0, float(value), float(value))

    def draw(self, rng: np.random.Generator) -> float:
        """One value (rejection sampling; at most 1000 tries, then the clipped draw)."""
        if self.sd == 0.0:
            return float(self.mean)
        if self.log_normal:
            sigma2 = math.log1p((self.sd / self.mean) ** 2)
            mu, sigma = math.log(self.mean) - sigma2 / 2.0, math.sqrt(sigma2)
        value = self.mean
        for _ in range(1000):
            value = (
                float(rng.lognormal(mu, sigma))
                if self.log_normal
                else float(rng.normal(self.mean, self.sd))
            )
            if self.low <= value <= self.high:
                return value
        return float(np.clip(value, self.low, self.high))


def _probabilities(name: str, table: dict[int, float]) -> None:
    if not table or any(not isinstance(k, int) or k < 0 or p < 0 for k, p in table.items()):
        raise ValueError(f"KidneyConfig.{name}: expected {{count >= 0: probability >= 0}}")
    if not math.isclose(sum(table.values()), 1.0, abs_tol=1e-9):
        raise ValueError(f"KidneyConfig.{name}: probabilities must sum to 1, got {table!r}")


def _pair(name: str, value: tuple[float, float], low: float = -math.inf) -> None:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"KidneyConfig.{name}: expected a (low, high) pair, got {value!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi):
        raise ValueError(f"KidneyConfig.{name}: need finite {low} <= low <= high, got {value!r}")


@dataclass(frozen=True)
class KidneyConfig:
    """Distributions :func:`sample_kidney` draws from (sources in the module docstring).

    Lengths in mm, angles in degrees where the name says ``deg``. Pairs ``(low, high)`` are
    uniform; :class:`TruncatedNormal` fields are truncated normals (``TruncatedNormal.pinned``
    fixes one, e.g. the IPA for a study).

    Attributes:
        lower_ipa_deg: lower-pole infundibulopelvic angle, deg.
        lower_calyx_jitter_deg: each lower calyx's angle differs from the IPA's by
            ``U(-jitter, jitter)``, deg.
        upper_deflection_deg, middle_deflection_deg: angle of those infundibula from the entry
            axis, deg.
        lower_infundibulum_width_mm: lower infundibulum lumen diameter, mm.
        infundibulum_width_mm: the other infundibula's lumen diameter, mm.
        infundibulum_length_mm: infundibulum length (chord from the major calyx to the cup), mm.
        minor_calyx_counts: probability of each total number of minor calyces.
        lower_calyx_counts: probability of each number of lower-pole minor calyces.
        major_calyx_width_mm: lumen diameter of a major calyx, mm.
        cup_radius_mm: minor-calyx cup radius, mm.
        bend_start_mm: height above the UPJ of the start of the scope's bending section when it
            faces an upper or middle calyx, mm (the arc that places the calyx, see the module
            docstring).
        lower_bend_start_mm: the same for the lower pole, mm. Below 0 the bending section starts
            in the proximal ureter, and the lower major calyx opens from there: a UPJ funnel
            toward the lower pole, the path the clinical scope's passive (secondary) deflection
            takes.
        fan_deg: half-angle over which a group's calyces spread about the entry axis
            (anterior to posterior), deg.
        pelvis_lateral_semi_axis_mm, pelvis_ap_semi_axis_mm, pelvis_axial_semi_axis_mm: the
            distended pelvis ellipsoid, mm.
        pelvis_lateral_offset_mm: its centre's offset from the ureter axis toward the kidney's
            lateral side, mm (its wall passes through the UPJ).
        lateral_azimuth_rad: azimuth of the lateral side about the entry axis, rad.
        ureter_radius_mm: ureter (access sheath) lumen radius, mm.
        ureter_length_mm: straight ureter below the UPJ, mm (holds the whole 120 mm tube).
        target_clearance_mm: least distance of a target stone from its cup's wall, mm.
        blend_radius_mm: smooth-union width between primitives, mm.
        margin_mm: extra space around the lumen in ``KidneyAnatomy.bounds_mm``, mm.
    """

    lower_ipa_deg: TruncatedNormal = TruncatedNormal(75.8, 15.3, 30.0, 120.0)
    lower_calyx_jitter_deg: float = 8.0
    upper_deflection_deg: tuple[float, float] = (15.0, 45.0)
    middle_deflection_deg: tuple[float, float] = (70.0, 100.0)
    lower_infundibulum_width_mm: TruncatedNormal = TruncatedNormal(4.25, 1.66, 2.5, 9.0)
    infundibulum_width_mm: TruncatedNormal = TruncatedNormal(7.5, 2.9, 4.5, 12.0)
    infundibulum_length_mm: TruncatedNormal = TruncatedNormal(11.95, 6.52, 4.0, 30.0, True)
    minor_calyx_counts: tuple[tuple[int, float], ...] = (
        (5, 0.045),
        (6, 0.05),
        (7, 0.30),
        (8, 0.51),
        (9, 0.06),
        (10, 0.035),
    )
    lower_calyx_counts: tuple[tuple[int, float], ...] = ((1, 0.10), (2, 0.48), (3, 0.37), (4, 0.05))
    major_calyx_width_mm: tuple[float, float] = (8.0, 11.0)
    cup_radius_mm: tuple[float, float] = (4.0, 5.0)
    bend_start_mm: tuple[float, float] = (0.0, 10.0)
    lower_bend_start_mm: tuple[float, float] = (-8.0, 6.0)
    fan_deg: tuple[float, float] = (15.0, 30.0)
    pelvis_lateral_semi_axis_mm: tuple[float, float] = (12.0, 16.0)
    pelvis_ap_semi_axis_mm: tuple[float, float] = (8.0, 12.0)
    pelvis_axial_semi_axis_mm: tuple[float, float] = (11.0, 15.0)
    pelvis_lateral_offset_mm: tuple[float, float] = (3.0, 7.0)
    lateral_azimuth_rad: tuple[float, float] = (-math.pi, math.pi)
    ureter_radius_mm: float = 3.0
    ureter_length_mm: float = 130.0
    target_clearance_mm: float = 2.5
    blend_radius_mm: float = 2.0
    margin_mm: float = 3.0

    def __post_init__(self) -> None:
        for name in ("lower_ipa_deg", "lower_infundibulum_width_mm", "infundibulum_width_mm",
                     "infundibulum_length_mm"):  # fmt: skip
            if not isinstance(getattr(self, name), TruncatedNormal):
                raise ValueError(f"KidneyConfig.{name}: expected a TruncatedNormal")
        if self.lower_ipa_deg.low <= 0.0 or self.lower_ipa_deg.high >= 180.0:
            raise ValueError("KidneyConfig.lower_ipa_deg: must lie within (0, 180) deg")
        if self.lower_infundibulum_width_mm.low <= 0 or self.infundibulum_width_mm.low <= 0:
            raise ValueError("KidneyConfig: infundibulum widths must be > 0")
        _pair("upper_deflection_deg", self.upper_deflection_deg, 0.0)
        _pair("middle_deflection_deg", self.middle_deflection_deg, 0.0)
        for name in ("major_calyx_width_mm", "cup_radius_mm", "pelvis_lateral_semi_axis_mm",
                     "pelvis_ap_semi_axis_mm", "pelvis_axial_semi_axis_mm"):  # fmt: skip
            _pair(name, getattr(self, name), 1e-9)
        for name in ("bend_start_mm", "fan_deg", "pelvis_lateral_offset_mm"):
            _pair(name, getattr(self, name), 0.0)
        _pair("lower_bend_start_mm", self.lower_bend_start_mm)
        _pair("lateral_azimuth_rad", self.lateral_azimuth_rad, -2 * math.pi)
        if self.pelvis_lateral_offset_mm[1] >= self.pelvis_lateral_semi_axis_mm[0]:
            raise ValueError(
                "KidneyConfig.pelvis_lateral_offset_mm: must stay below the smallest "
                "pelvis_lateral_semi_axis_mm"
            )
        _probabilities("minor_calyx_counts", dict(self.minor_calyx_counts))
        _probabilities("lower_calyx_counts", dict(self.lower_calyx_counts))
        if min(k for k, _ in self.minor_calyx_counts) < max(k for k, _ in self.lower_calyx_counts):
            raise ValueError(
                "KidneyConfig.minor_calyx_counts: every total must hold the largest lower-pole "
                "count"
            )
        for name in ("ureter_radius_mm", "ureter_length_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"KidneyConfig.{name}: must be > 0")
        for name in ("lower_calyx_jitter_deg", "target_clearance_mm", "blend_radius_mm",
                     "margin_mm"):  # fmt: skip
            if not getattr(self, name) >= 0:
                raise ValueError(f"KidneyConfig.{name}: must be >= 0")
        if self.target_clearance_mm >= self.cup_radius_mm[0]:
            raise ValueError(
                "KidneyConfig.target_clearance_mm: must be below the smallest cup_radius_mm"
            )


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    lo, hi = float(bounds[0]), float(bounds[1])
    return lo if lo == hi else float(rng.uniform(lo, hi))


def _categorical(rng: np.random.Generator, table: tuple[tuple[int, float], ...]) -> int:
    counts = np.array([k for k, _ in table])
    weights = np.array([p for _, p in table], dtype=np.float64)
    return int(counts[rng.choice(len(counts), p=weights / weights.sum())])


def _arc_point(bending_mm: float, bend_rad: float, arc_mm: np.ndarray) -> np.ndarray:
    """(lateral, axial) of points ``arc_mm`` (K,) along a bending section of ``bending_mm``
    bent uniformly by ``bend_rad``, from its start, mm."""
    kappa = max(bend_rad, 1e-9) / bending_mm
    angle = kappa * np.asarray(arc_mm, dtype=np.float64)
    return np.stack([(1.0 - np.cos(angle)) / kappa, np.sin(angle) / kappa], axis=-1)


def _pelvis_depth(
    point: np.ndarray, center: np.ndarray, axes: np.ndarray, semi: np.ndarray
) -> float:
    """How far inside (> 0) the pelvis ellipsoid ``point`` is, in units of its radius (1 - k0)."""
    local = (point - center) @ axes
    return 1.0 - float(np.sqrt(np.sum((local / semi) ** 2)))


def sample_kidney(
    rng: np.random.Generator, config: KidneyConfig | None = None, scope: ScopeConfig | None = None
) -> KidneyAnatomy:
    """Draw a collecting system (see the module docstring); every random number from ``rng``.

    Args:
        rng: the caller's generator (e.g. the env's ``np_random``).
        config: the distributions; ``KidneyConfig()`` by default.
        scope: the scope whose bending section places the calyces (``ScopeConfig()``).

    Returns:
        The :class:`~fbg_env.anatomy.KidneyAnatomy` (mm, rad), calyces ordered upper, middle,
        lower.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    cfg = KidneyConfig() if config is None else config
    if not isinstance(cfg, KidneyConfig):
        raise ValueError(f"config: expected a KidneyConfig, got {type(cfg).__name__}")
    scope = ScopeConfig() if scope is None else scope
    bending = float(scope.bending_length_mm)

    azimuth = _uniform(rng, cfg.lateral_azimuth_rad)
    e_lat = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    e_z = np.array(ENTRY_AXIS)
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
    height = semi[2] * math.sqrt(1.0 - (offset / semi[0]) ** 2)  # the wall crosses the UPJ
    center = offset * e_lat + height * e_z

    total = _categorical(rng, cfg.minor_calyx_counts)
    lower = _categorical(rng, cfg.lower_calyx_counts)
    upper = (total - lower + 1) // 2
    counts = {"upper": upper, "middle": total - lower - upper, "lower": lower}
    ipa = math.radians(cfg.lower_ipa_deg.draw(rng))

    calyces: list[Calyx] = []
    targets: list[np.ndarray] = []
    for group in GROUPS:
        count = counts[group]
        if count == 0:
            continue
        fan = math.radians(_uniform(rng, cfg.fan_deg))
        spread = np.linspace(-fan, fan, count) if count > 1 else np.zeros(1)
        major_radius = _uniform(rng, cfg.major_calyx_width_mm) / 2.0
        for fan_angle in spread:
            if group == "lower":
                jitter = math.radians(cfg.lower_calyx_jitter_deg)
                chord = math.pi - ipa + _uniform(rng, (-jitter, jitter))
                width = cfg.lower_infundibulum_width_mm.draw(rng)
            else:
                chord = math.radians(_uniform(rng, getattr(cfg, f"{group}_deflection_deg")))
                width = cfg.infundibulum_width_mm.draw(rng)
            length = min(cfg.infundibulum_length_mm.draw(rng), 0.75 * bending)
            # The arc's chord over its last `length` mm points at `chord` from the entry axis.
            bend = min(chord / (1.0 - length / (2.0 * bending)), float(scope.max_bend_rad))
            lift = _uniform(rng, cfg.lower_bend_start_mm if group == "lower" else cfg.bend_start_mm)
            cup_radius = _uniform(rng, cfg.cup_radius_mm)
            plane = math.cos(fan_angle) * e_lat + math.sin(fan_angle) * e_ap
            # Arc samples every ~3 mm (a 3 mm chord sags < 0.15 mm at the 8.5 mm least bend
            # radius), one of them exactly where the infundibulum starts.
            neck = max(round((bending - length) / 3.0), 1)
            samples = np.concatenate(
                [
                    np.linspace(0.0, bending - length, neck + 1),
                    np.linspace(bending - length, bending, max(round(length / 3.0), 2) + 1)[1:],
                ]
            )
            local = _arc_point(bending, bend, samples)
            path = local[:, :1] * plane + (local[:, 1:] + lift) * e_z
            # The major calyx: the arc from where it leaves the pelvis to the infundibulum. An arc
            # that starts below the UPJ (the lower pole's) leaves at once: its major calyx opens
            # from the proximal ureter, a funnel of the UPJ toward the lower pole.
            inside = [_pelvis_depth(p, center, axes, semi) > 0.15 for p in path[: neck + 1]]
            first_out = next((i for i, flag in enumerate(inside) if not flag), neck)
            start = max(first_out - 1, 0)
            calyces.append(
                Calyx(
                    group=group,
                    infundibulum_start_mm=path[neck],
                    infundibulum_end_mm=path[-1],
                    infundibulum_radius_mm=width / 2.0,
                    infundibulum_length_mm=float(np.linalg.norm(path[-1] - path[neck])),
                    cup_center_mm=path[-1],
                    cup_radius_mm=cup_radius,
                    lumen_path_mm=path[start:],
                    lumen_radii_mm=np.where(
                        np.arange(start, len(path) - 1) < neck, major_radius, width / 2.0
                    ),
                )
            )
            unit = rng.normal(size=3)
            unit /= max(float(np.linalg.norm(unit)), 1e-12)
            reach = (cup_radius - cfg.target_clearance_mm) * float(rng.uniform()) ** (1.0 / 3.0)
            targets.append(path[-1] + reach * unit)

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
        lower_ipa_rad=ipa,
    )
