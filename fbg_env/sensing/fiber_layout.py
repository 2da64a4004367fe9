"""Geometry of the single-core FBG fiber wound helically on the sensing tube.

The fiber lies in a helical groove on the outer surface of the silicone tube (radius ``r_t``,
pitch ``h_s``). Strain samples (OFDR gauges) are spaced evenly *along the fiber*; this module turns
that into where each sample sits *on the tube*: its axial position ``z_s`` (mm from the proximal end
of the tube, which is also the arc length used by
:class:`~fbg_env.sim.ground_truth.CurvatureProfile`) and its angle ``theta_s`` around the tube in
the material frame (rad, from x toward y).

Helix relations (``psi`` is the helix angle between the fiber and the tube axis)::

    tan(psi)       = 2 pi r_t / h_s
    fiber per turn = sqrt(h_s^2 + (2 pi r_t)^2)
    R_f            = (r_t^2 + (h_s / 2 pi)^2) / r_t        (paper eq. 1, fiber bend radius)
    dz/ds          = cos(psi),   theta = theta_0 + 2 pi z / h_s

With the defaults (r_t = 2 mm, h_s = 30 mm): psi ~ 22.7 deg, 32.5 mm of fiber per turn,
R_f ~ 13.4 mm, and 40 samples 3.3 mm apart along the fiber span ~118.7 mm of the 120 mm tube.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property
from numbers import Real
from typing import Any

import numpy as np

from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.validation import checked_int

_FLOAT_FIELDS = (
    "sample_spacing_mm",
    "pitch_mm",
    "tube_radius_mm",
    "tube_length_mm",
    "start_angle_rad",
    "gauge_length_mm",
    "min_fiber_bend_radius_mm",
)
_POSITIVE_FIELDS = (
    "sample_spacing_mm",
    "pitch_mm",
    "tube_radius_mm",
    "tube_length_mm",
    "gauge_length_mm",
    "min_fiber_bend_radius_mm",
)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _as_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"FiberLayout.{name} must be a real number, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise ValueError(f"FiberLayout.{name} must be finite, got {value!r}")
    return result


@dataclass(frozen=True)
class FiberLayout:
    """Where the M strain samples of the helical fiber sit on the tube.

    Attributes:
        num_samples: number of strain samples (gratings / OFDR gauges) M, >= 3.
        sample_spacing_mm: distance between neighbouring samples measured along the fiber, mm.
        pitch_mm: helix pitch h_s (axial advance per turn), mm.
        tube_radius_mm: radius r_t of the helix (outer radius of the tube), mm; default the
            :class:`~fbg_env.sim.scope_config.ScopeConfig`'s.
        tube_length_mm: length of the sensing tube, mm; default the ScopeConfig's.
        start_angle_rad: angle theta_0 of the fiber at the proximal tube end (z = 0), rad, in the
            material frame from x toward y.
        gauge_length_mm: length of fiber over which each sample averages strain (OFDR gauge), mm.
        first_sample_mm: axial position of sample 0, mm from the proximal end; ``None`` centres the
            samples on the tube.
        min_fiber_bend_radius_mm: smallest bend radius the fiber tolerates without losing
            reflectivity (paper: 6 mm), mm; the layout is rejected when R_f falls below it.
    """

    num_samples: int = 40
    sample_spacing_mm: float = 3.3
    pitch_mm: float = 30.0
    tube_radius_mm: float = ScopeConfig.tube_radius_mm
    tube_length_mm: float = ScopeConfig.tube_length_mm
    start_angle_rad: float = 0.0
    gauge_length_mm: float = 1.5
    first_sample_mm: float | None = None
    min_fiber_bend_radius_mm: float = 6.0

    def __post_init__(self) -> None:
        n = checked_int(self.num_samples, "FiberLayout.num_samples", minimum=3)
        object.__setattr__(self, "num_samples", n)
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, _as_float(name, getattr(self, name)))
        for name in _POSITIVE_FIELDS:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"FiberLayout.{name} must be > 0, got {getattr(self, name)}")
        if self.first_sample_mm is not None:
            object.__setattr__(
                self, "first_sample_mm", _as_float("first_sample_mm", self.first_sample_mm)
            )
            if self.first_sample_mm < 0.0:
                raise ValueError(
                    f"FiberLayout.first_sample_mm must be >= 0 (on the tube), got "
                    f"{self.first_sample_mm}"
                )
        if self.fiber_bend_radius_mm < self.min_fiber_bend_radius_mm:
            raise ValueError(
                f"FiberLayout.pitch_mm={self.pitch_mm} with tube_radius_mm={self.tube_radius_mm} "
                f"bends the fiber to R_f={self.fiber_bend_radius_mm:.3f} mm, below "
                f"min_fiber_bend_radius_mm={self.min_fiber_bend_radius_mm}"
            )
        span = (self.num_samples - 1) * self.axial_spacing_mm
        first = self._first_sample_mm()
        if first < 0.0 or first + span > self.tube_length_mm:
            raise ValueError(
                f"FiberLayout: {self.num_samples} samples (num_samples) at "
                f"sample_spacing_mm={self.sample_spacing_mm} span {span:.3f} mm of tube from "
                f"first_sample_mm={first:.3f}, beyond tube_length_mm={self.tube_length_mm}"
            )
        if self.gauge_length_mm * self.cos_helix > self.tube_length_mm:
            raise ValueError(
                f"FiberLayout.gauge_length_mm={self.gauge_length_mm} is longer than the tube"
            )

    @classmethod
    def for_scope(cls, scope: ScopeConfig, **fields_: Any) -> FiberLayout:
        """The layout of the fiber wound on ``scope``'s tube (its length and radius, mm).

        ``fields_`` set any other field. Without ``num_samples``, the default count (40) is kept
        when it fits on the tube and otherwise the most samples that fit at
        ``sample_spacing_mm`` (a shorter tube carries fewer gratings). Raises TypeError if
        ``scope`` is not a ScopeConfig, ValueError if not even 3 samples fit.
        """
        if not isinstance(scope, ScopeConfig):
            raise TypeError(f"scope must be a ScopeConfig, got {type(scope).__name__}")
        for name in ("tube_length_mm", "tube_radius_mm"):
            if name in fields_:
                raise ValueError(f"FiberLayout.for_scope: {name} comes from the scope")
        geometry = {
            **fields_,
            "tube_length_mm": scope.tube_length_mm,
            "tube_radius_mm": scope.tube_radius_mm,
        }
        if "num_samples" not in geometry and geometry.get("first_sample_mm") is None:
            probe = cls(**{**geometry, "num_samples": 3})
            fitting = math.floor(scope.tube_length_mm / probe.axial_spacing_mm) + 1
            geometry["num_samples"] = max(3, min(cls.num_samples, fitting))
        return cls(**geometry)

    # ------------------------------------------------------------------ helix geometry
    @property
    def helix_angle_rad(self) -> float:
        """Angle psi between fiber and tube axis, rad: tan(psi) = 2 pi r_t / h_s."""
        return math.atan2(2.0 * math.pi * self.tube_radius_mm, self.pitch_mm)

    @property
    def cos_helix(self) -> float:
        """cos(psi) = axial advance per mm of fiber (dimensionless)."""
        return self.pitch_mm / self.fiber_length_per_turn_mm

    @property
    def fiber_length_per_turn_mm(self) -> float:
        """Fiber length of one helix turn, sqrt(h_s^2 + (2 pi r_t)^2), mm."""
        return math.hypot(self.pitch_mm, 2.0 * math.pi * self.tube_radius_mm)

    @property
    def fiber_bend_radius_mm(self) -> float:
        """Bend radius of the wound fiber R_f = (r_t^2 + (h_s / 2 pi)^2) / r_t, mm (paper eq. 1)."""
        r = self.tube_radius_mm
        return (r * r + (self.pitch_mm / (2.0 * math.pi)) ** 2) / r

    @property
    def axial_spacing_mm(self) -> float:
        """Axial distance between neighbouring samples along the tube, spacing * cos(psi), mm."""
        return self.sample_spacing_mm * self.cos_helix

    @property
    def fiber_length_mm(self) -> float:
        """Fiber length between the first and the last sample centre, mm."""
        return (self.num_samples - 1) * self.sample_spacing_mm

    def _first_sample_mm(self) -> float:
        if self.first_sample_mm is not None:
            return self.first_sample_mm
        return 0.5 * (self.tube_length_mm - (self.num_samples - 1) * self.axial_spacing_mm)

    # ------------------------------------------------------------------ sample positions
    @cached_property
    def axial_positions_mm(self) -> np.ndarray:
        """(M,) axial position z_s of each sample centre, mm from the proximal tube end."""
        index = np.arange(self.num_samples, dtype=np.float64)
        return _readonly(self._first_sample_mm() + index * self.axial_spacing_mm)

    @cached_property
    def angles_rad(self) -> np.ndarray:
        """(M,) angle theta_s = theta_0 + 2 pi z_s / h_s of each sample centre, rad (unwrapped)."""
        return _readonly(self.angle_at(self.axial_positions_mm))

    def angle_at(self, axial_mm: np.ndarray | float) -> np.ndarray:
        """Angle (rad, unwrapped) of the fiber where it passes axial position ``axial_mm`` (mm)."""
        z = np.asarray(axial_mm, dtype=np.float64)
        return self.start_angle_rad + (2.0 * math.pi / self.pitch_mm) * z

    @staticmethod
    def _check_num_points(num_points: int) -> int:
        return checked_int(num_points, "gauge num_points", minimum=1)

    def gauge_offsets_mm(self, num_points: int = 5) -> np.ndarray:
        """(P,) offsets of the gauge quadrature points from the sample centre, along the fiber, mm.

        The gauge averages strain uniformly over ``gauge_length_mm`` of fiber. The points are the
        Gauss-Legendre nodes of that interval (not equally spaced): with weights
        :meth:`gauge_weights` they reproduce the uniform average of a smooth strain field almost
        exactly (5 points integrate polynomials of degree 9 exactly; for a constant bend the
        error against the closed-form average is ~1e-16), where equally spaced points would be off
        by ~1e-4 relative. ``num_points=1`` gives the centre point.
        """
        p = self._check_num_points(num_points)
        nodes, _ = np.polynomial.legendre.leggauss(p)
        return _readonly(0.5 * self.gauge_length_mm * nodes)

    def gauge_weights(self, num_points: int = 5) -> np.ndarray:
        """(P,) quadrature weights of the gauge points, summing to 1 (dimensionless)."""
        p = self._check_num_points(num_points)
        _, weights = np.polynomial.legendre.leggauss(p)
        return _readonly(0.5 * weights)

    def gauge_points(self, num_points: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Axial positions (M, P) in mm and angles (M, P) in rad of each sample's gauge points.

        The gauge runs along the helix, so its axial extent is ``gauge_length_mm * cos(psi)`` and
        its angular extent ``2 pi gauge_length_mm cos(psi) / h_s``. Points are spread over the
        gauge as described in :meth:`gauge_offsets_mm`; average with :meth:`gauge_weights`.
        """
        offsets = self.gauge_offsets_mm(num_points) * self.cos_helix
        axial = self.axial_positions_mm[:, None] + offsets[None, :]
        return _readonly(axial), _readonly(self.angle_at(axial))

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict of the fields (Python int / float / None only)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FiberLayout:
        """Rebuild a layout from :meth:`to_dict` output; unknown keys raise ValueError.

        Missing keys take their default values.
        """
        if not isinstance(data, dict):
            raise ValueError(f"FiberLayout.from_dict expects a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"FiberLayout.from_dict: unknown keys {unknown}")
        return cls(**data)
