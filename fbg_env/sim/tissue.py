"""Contact laws: how hard tissue, the access sheath and the probe push back on the tube.

A law maps the indentation ``depth`` (mm: how far the 2 mm-radius tube surface reaches past the
undeformed wall, measured along the wall normal) to a force. Distributed contacts (kidney wall,
sheath) are a *line load* along the tube, N per mm of tube, integrated by the contact model over
elements of the tube's centreline; a point contact (the probe) is a force in N. Either way:

    load(depth) = stiffness * depth * (1 + (depth / stiffening_depth_mm)^2),   depth > 0

a linear spring that stiffens cubically once the indentation passes ``stiffening_depth_mm``,
plus Kelvin-Voigt damping ``relaxation_time_s * dload/ddepth * ddepth/dt`` and regularised
Coulomb friction ``-friction * normal * v_t / sqrt(|v_t|^2 + slip_speed^2)``. A straight
capsule pressed by ``depth`` onto a flat wall over a length ``L`` therefore carries
``L * load(depth)`` (see :meth:`ContactLaw.flat_wall_force_n`; a test checks the simulator
against it).

Why these numbers (the kidney wall, :data:`WALL_LAW`)
-----------------------------------------------------
===============================  ==========================  =====================================
parameter                        value                       source / reasoning
===============================  ==========================  =====================================
wall thickness                   1 mm                        collecting-system wall on ultrasound:
                                                             1.0 +- 0.19 mm
irrigation pressure              30-40 mmHg (4.7 kPa)        the limit surgeons accept in
                                                             ureteroscopy; it distends the wall
wall distension                  mm, not tenths              pig ureter cross-section 20 -> 73 mm^2
                                                             at the UPJ under pressure (radius
                                                             2.5 -> 4.8 mm)
``stiffness``                    0.01 N/mm per mm (10 kPa)   Laplace: a distended wall of radius
                                                             R = 10 mm carries a tension
                                                             T = p R = 0.047 N/mm; a line load over
                                                             the 4 mm tube width that indents it
                                                             by d over a ~5 mm span meets
                                                             ~T d / span^2 * width = 0.0075 d N/mm
``stiffening_depth_mm``          1 mm                        the wall thickness: beyond it the wall
                                                             is pressed into the parenchyma
``relaxation_time_s``            0.01 s                      soft-tissue viscoelasticity (our
                                                             choice, fast against 0.05 s control)
``friction``                     0.1                         wet mucosa on a hydrophilic scope
``slip_speed_mm_s``              0.5 mm/s                    regularisation (our choice)
injury threshold                 ureter: 6-7 N               so the task's 0.5 N (the paper's
                                                             validated range) is conservative
===============================  ==========================  =====================================

With these, 0.3 N over 8 mm of tube indents the wall 1.2 mm, 0.5 N 1.6 mm, 1 N 2.1 mm: the wall
gives way by millimetres at a few tenths of a newton and stiffens beyond, as the facts ask. The
old pybullet walls (1000 N/m per contact point) gave way by 0.3 mm at 0.3 N.

The access sheath (:data:`SHEATH_LAW`) is a reinforced polymer tube, effectively rigid: what gives
is the sensing tube's own 0.5 mm silicone wall (E ~ 2 MPa over a ~1 mm contact band), a linear
0.5 N/mm per mm, 50x the kidney wall; it is hydrophilic (friction 0.05). The paper's probe
(:data:`PROBE_LAW`) is a rigid indenter on a force sensor:
a point contact of 1 N/mm (1000 N/m, the old contact stiffness), linear, with a textured tip
(friction 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class ContactLaw:
    """A compliant contact law (see the module docstring for the formula and the sources).

    Attributes:
        stiffness: initial stiffness: N/mm per mm of indentation for a line load (N/mm^2), N/mm
            for a point contact.
        stiffening_depth_mm: indentation at which the cubic term doubles the linear one, mm
            (``math.inf``: linear).
        relaxation_time_s: Kelvin-Voigt damping time (damping = this * load stiffness), s.
        friction: Coulomb friction coefficient.
        slip_speed_mm_s: sliding speed below which friction is regularised (viscous), mm/s.
    """

    stiffness: float
    stiffening_depth_mm: float = math.inf
    relaxation_time_s: float = 0.01
    friction: float = 0.1
    slip_speed_mm_s: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"ContactLaw.{f.name}: expected a number, got {value!r}")
            if math.isnan(value) or value < 0:
                raise ValueError(f"ContactLaw.{f.name}: must be >= 0, got {value!r}")
        for name in ("stiffness", "stiffening_depth_mm", "slip_speed_mm_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ContactLaw.{name}: must be > 0, got {getattr(self, name)!r}")
        if math.isinf(self.stiffness):
            raise ValueError("ContactLaw.stiffness: must be finite")

    @property
    def cubic(self) -> float:
        """Coefficient of ``depth^3`` relative to the linear term, 1/mm^2 (0 for a linear law)."""
        return 0.0 if math.isinf(self.stiffening_depth_mm) else self.stiffening_depth_mm**-2

    def load(self, depth_mm: np.ndarray | float) -> np.ndarray:
        """Load at indentation ``depth_mm`` (mm): N/mm for a line law, N for a point law; zero
        where the tube does not reach the wall (depth <= 0)."""
        d = np.maximum(np.asarray(depth_mm, dtype=np.float64), 0.0)
        return self.stiffness * d * (1.0 + self.cubic * d * d)

    def load_stiffness(self, depth_mm: np.ndarray | float) -> np.ndarray:
        """d load / d depth at ``depth_mm`` (N/mm^2 or N/mm); zero out of contact."""
        d = np.asarray(depth_mm, dtype=np.float64)
        return np.where(d > 0, self.stiffness * (1.0 + 3.0 * self.cubic * d * d), 0.0)

    def depth_for_load(self, load: float) -> float:
        """Indentation (mm) at which the law carries ``load`` (N/mm or N): the cubic's root."""
        if not load >= 0:
            raise ValueError(f"load must be >= 0, got {load!r}")
        if self.cubic == 0.0:
            return load / self.stiffness
        # c d^3 + d - load / k = 0 has one real root (Cardano, discriminant > 0).
        p, r = 1.0 / self.cubic, load / (self.stiffness * self.cubic)
        root = math.sqrt((r / 2.0) ** 2 + (p / 3.0) ** 3)
        return math.copysign(abs(r / 2.0 + root) ** (1 / 3), r / 2.0 + root) + math.copysign(
            abs(r / 2.0 - root) ** (1 / 3), r / 2.0 - root
        )

    def flat_wall_force_n(self, depth_mm: float, length_mm: float) -> float:
        """Closed form: force (N) of a straight tube pressed ``depth_mm`` into a flat wall
        along ``length_mm`` of its length (a line law)."""
        return float(length_mm * self.load(depth_mm))


#: The collecting-system wall and ureter (line load; module docstring for the sources).
WALL_LAW = ContactLaw(stiffness=0.01, stiffening_depth_mm=1.0, relaxation_time_s=0.01, friction=0.1)
#: The ureteral access sheath: a polymer tube, hydrophilic; its stiffness is that of the soft
#: sensing tube's own silicone wall pressed on it (line load, linear).
SHEATH_LAW = ContactLaw(stiffness=0.5, relaxation_time_s=0.005, friction=0.05)
#: The paper's rigid probe on its force sensor (point contact, N/mm).
PROBE_LAW = ContactLaw(stiffness=1.0, relaxation_time_s=0.005, friction=1.0, slip_speed_mm_s=5.0)
