"""Typed configuration of the ureteroscope chain: geometry, stiffness, actuation limits, contact.

Numbers and where they come from
--------------------------------
* Geometry (paper, Sec. II-A): a 3 mm ureteroscope inside a sensing tube of 4 mm outer diameter
  (radius 2 mm, the collision radius here) and 120 mm length.
* Bending section (our choice): the distal 40 mm bend under tendon actuation. 270 deg over 40 mm
  is a bend radius of 40 / (1.5 pi) = 8.49 mm: under the 10 mm the paper asks for and above its
  7.5 mm minimum radius (curvature 118 1/m against the paper's 133 1/m maximum).
* Bending stiffness (our estimate; the paper gives none). The passive shaft is a steel-braided
  polymer tube of ~3 mm diameter: I = pi d^4 / 64 = 4.0e-12 m^4 and an effective modulus of
  ~2.5 GPa (polymer ~0.5 GPa stiffened by the braid) give EI = 1e-2 N*m^2. The active section is
  a chain of vertebrae in a thin sheath, 20x softer: 5e-4 N*m^2, the middle of the 1e-4..1e-3
  range of our design notes; holding 270 deg then takes 5e-4 * 118 = 0.059 N*m of tendon moment
  (~40 N at a 1.5 mm tendon offset, the order of real ureteroscope tendon loads). We chose the
  shaft stiffer than the 1e-3 of the design notes because a 120 mm cantilever at 1e-3 deflects
  ~100 mm under the paper's 0.5 N probe load, which no probe keeps contact with; at 1e-2 a 0.5 N
  load 90 mm out bends the shaft by ~20 mm and its base curvature (4.5 1/m, ~150 microstrain) is
  well above the sensor noise.
* Dynamics (our choice): a ureteroscope in irrigation fluid moves quasi-statically. Joint torques
  are linearly implicit (see :mod:`fbg_env.sim.scope`), damped in proportion to stiffness and to
  mass (fluid drag), and segment masses and inertias are set for fast, stable settling (~0.1 s after
  a step change) rather than to the tube's true 40 mg per segment: only equilibria and their slow
  evolution matter for the sensor and the task.
* Actuator limits (our choice): a tendon drive does not push with unbounded force when the tip
  is blocked, nor does an insertion drive. Beyond 0.01 N*m of net moment per bending joint
  (~0.5-1 N at the 10-20 mm levers of the bending section) the tendon drive yields, and insertion
  stalls above 1.5 N of axial resistance. Both keep contacts in the range where soft tissue (and
  the simulation) behaves; the task's force limit (0.5 N) sits well inside them.
* Contact: the tissue law lives with the scene (:mod:`fbg_env.sim.tissue`, the kidney wall, the
  sheath and the probe); ``contact_stiffness_n_m`` and ``contact_damping_ns_m`` here are the
  pybullet-mesh reference contact's (``ScopeSimulator(contact="mesh")``), the first version's.
* Substep (measured, ``benchmarks/compare_contact_models.py``): with the contact's stiffness in
  the same substep's implicit solve, 25 ms substeps (2 per 50 ms control step) stay within
  0.36 mm (tip) and 0.027 N (largest contact force) RMS of 5 ms ones over a scripted kidney
  trajectory, at 2.7x their speed; 50 ms ones drift by 0.12 N RMS, 12.5 ms ones halve the error
  at 2.1x the speed of 5 ms ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

#: Mechanical limits from the paper: minimum bend radius of the ureteroscope, mm.
PAPER_MIN_BEND_RADIUS_MM = 7.5


@dataclass(frozen=True)
class ScopeConfig:
    """Geometry, stiffness, actuation and contact parameters of the scope chain.

    Attributes:
        tube_length_mm: length of the sensing tube (the simulated chain), mm.
        tube_radius_mm: outer radius of the sensing tube, the collision radius, mm.
        segment_length_mm: length of one rigid segment of the bending section, mm.
        shaft_segment_length_mm: length of one rigid segment of the stiffer passive shaft, mm.
        bending_length_mm: length of the distal tendon-driven bending section, mm.
        bending_stiffness_nm2: EI of the bending section, N*m^2.
        shaft_stiffness_nm2: EI of the passive shaft behind it, N*m^2.
        relaxation_time_s: stiffness-proportional damping time (damping = this * stiffness), s.
        drag_rate_per_s: mass-proportional damping rate (viscous drag of the irrigation fluid), 1/s.
        segment_mass_kg: mass of one segment (scaled down, see module docs), kg.
        segment_inertia_kg_mm2: principal inertia of one segment, kg*mm^2.
        max_bend_rad: tendon deflection limit, +/- rad (270 deg).
        min_bend_radius_mm: smallest allowed bend radius of the bending section at full bend, mm.
        insertion_range_mm: (min, max) insertion of the tube base along the entry axis, mm.
        roll_range_rad: (min, max) roll of the scope about the entry axis, rad.
        max_insertion_speed_mm_s: insertion rate limit, mm/s.
        max_roll_rate_rad_s: roll rate limit, rad/s.
        max_bend_rate_rad_s: tendon bend rate limit, rad/s.
        max_push_moment_nm: largest net moment the tendon drive exerts at a bending joint held
            away from its commanded shape (the drive's series compliance yields beyond it), N*m.
        max_insertion_force_n: insertion stalls while the walls resist the tube along the entry
            axis with more than this (a friction drive slips), N.
        contact_stiffness_n_m: normal stiffness of the pybullet-mesh reference contact, N/m.
        contact_damping_ns_m: normal damping of the pybullet-mesh reference contact, N*s/m.
        physics_timestep_s: physics substep, s (25 ms; the mesh reference needs 10 ms).
    """

    tube_length_mm: float = 120.0
    tube_radius_mm: float = 2.0
    segment_length_mm: float = 4.0
    shaft_segment_length_mm: float = 8.0
    bending_length_mm: float = 40.0
    bending_stiffness_nm2: float = 5.0e-4
    shaft_stiffness_nm2: float = 1.0e-2
    relaxation_time_s: float = 0.005
    drag_rate_per_s: float = 20.0
    segment_mass_kg: float = 1.0e-3
    segment_inertia_kg_mm2: float = 2.0
    max_bend_rad: float = 1.5 * math.pi
    min_bend_radius_mm: float = PAPER_MIN_BEND_RADIUS_MM
    insertion_range_mm: tuple[float, float] = (0.0, 60.0)
    roll_range_rad: tuple[float, float] = (-math.pi, math.pi)
    max_insertion_speed_mm_s: float = 10.0
    max_roll_rate_rad_s: float = math.pi / 2
    max_bend_rate_rad_s: float = math.pi / 2
    max_push_moment_nm: float = 0.01
    max_insertion_force_n: float = 1.5
    contact_stiffness_n_m: float = 1000.0
    contact_damping_ns_m: float = 10.0
    physics_timestep_s: float = 0.025

    def __post_init__(self) -> None:
        positive = (
            "tube_length_mm",
            "tube_radius_mm",
            "segment_length_mm",
            "shaft_segment_length_mm",
            "bending_length_mm",
            "bending_stiffness_nm2",
            "shaft_stiffness_nm2",
            "relaxation_time_s",
            "drag_rate_per_s",
            "segment_mass_kg",
            "segment_inertia_kg_mm2",
            "max_bend_rad",
            "min_bend_radius_mm",
            "max_insertion_speed_mm_s",
            "max_roll_rate_rad_s",
            "max_bend_rate_rad_s",
            "contact_stiffness_n_m",
            "max_push_moment_nm",
            "max_insertion_force_n",
            "physics_timestep_s",
        )
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise ValueError(f"ScopeConfig.{f.name} must be finite, got {value!r}")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"ScopeConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("contact_damping_ns_m",):
            if getattr(self, name) < 0:
                raise ValueError(f"ScopeConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("insertion_range_mm", "roll_range_rad"):
            low, high = getattr(self, name)
            if not low < high:
                raise ValueError(f"ScopeConfig.{name} must be (min, max) with min < max")
        if self.bending_length_mm >= self.tube_length_mm:
            raise ValueError(
                f"ScopeConfig.bending_length_mm ({self.bending_length_mm}) must be shorter than "
                f"tube_length_mm ({self.tube_length_mm})"
            )
        for name, length, piece in (
            ("segment_length_mm", self.bending_length_mm, self.segment_length_mm),
            ("shaft_segment_length_mm", self.shaft_length_mm, self.shaft_segment_length_mm),
        ):
            count = length / piece
            if abs(count - round(count)) > 1e-9 or round(count) < 1:
                raise ValueError(
                    f"ScopeConfig.{name} ({piece} mm) must divide its section ({length} mm) into "
                    "a whole number of segments"
                )
        if self.min_bend_radius_mm < PAPER_MIN_BEND_RADIUS_MM:
            raise ValueError(
                f"ScopeConfig.min_bend_radius_mm must be >= {PAPER_MIN_BEND_RADIUS_MM} mm "
                f"(the scope's mechanical limit), got {self.min_bend_radius_mm}"
            )
        if self.bend_radius_at_max_mm < self.min_bend_radius_mm:
            raise ValueError(
                "ScopeConfig.max_bend_rad: bending_length_mm / max_bend_rad = "
                f"{self.bend_radius_at_max_mm:.2f} mm is below min_bend_radius_mm = "
                f"{self.min_bend_radius_mm} mm"
            )

    # ------------------------------------------------------------------ derived
    @property
    def shaft_length_mm(self) -> float:
        """Length of the passive shaft behind the bending section, mm."""
        return self.tube_length_mm - self.bending_length_mm

    @property
    def num_bending_segments(self) -> int:
        return round(self.bending_length_mm / self.segment_length_mm)

    @property
    def num_shaft_segments(self) -> int:
        return round(self.shaft_length_mm / self.shaft_segment_length_mm)

    @property
    def num_segments(self) -> int:
        return self.num_shaft_segments + self.num_bending_segments

    def piece_lengths_mm(self) -> list[float]:
        """Length of the tube piece each joint stands for, proximal to distal, mm."""
        return [self.shaft_segment_length_mm] * self.num_shaft_segments + [
            self.segment_length_mm
        ] * self.num_bending_segments

    @property
    def max_rates(self) -> np.ndarray:
        """The actuators' rate limits in :class:`~fbg_env.sim.simulator.ActuatorState` order:
        (insertion mm/s, roll rad/s, bend rad/s), a new (3,) float64 array."""
        return np.array(
            [self.max_insertion_speed_mm_s, self.max_roll_rate_rad_s, self.max_bend_rate_rad_s]
        )

    @property
    def bend_radius_at_max_mm(self) -> float:
        return self.bending_length_mm / self.max_bend_rad

    @property
    def bending_start_mm(self) -> float:
        """Arc position where the bending section begins, mm from the proximal end."""
        return self.tube_length_mm - self.bending_length_mm

    def joint_stiffness_mn_mm(self) -> list[float]:
        """Spring stiffness k = EI / piece length of each of the chain's joints, mN*mm/rad."""
        to_mn_mm2 = 1e9  # N*m^2 -> mN*mm^2
        ei = [self.shaft_stiffness_nm2] * self.num_shaft_segments + [
            self.bending_stiffness_nm2
        ] * self.num_bending_segments
        return [e * to_mn_mm2 / piece for e, piece in zip(ei, self.piece_lengths_mm(), strict=True)]
