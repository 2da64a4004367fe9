"""Device calibration of the helical FBG sensor: what one physical sensing tube really is.

Two per-grating quantities are never known exactly once a fiber has been glued into a groove:

* the strain transfer ``eta_s`` from the tube surface into the fiber core, and
* the true angle of the grating around the tube, ``theta_s + angle_offset_s``.

A :class:`Calibration` holds both (plus the Poisson ratio of the tube). The nominal calibration is
what a designer computes from the drawing; :meth:`Calibration.sample` draws one manufactured device.
Estimators built on the nominal values see the difference as model error, which is exactly what the
paper reports hurts model-based shape sensing.

Nominal strain transfer, ``NOMINAL_TRANSFER = 0.02``:
    The fiber (fused silica, E ~ 73 GPa) is glued with a silicone adhesive into a groove of a
    silicone tube (E ~ 1-5 MPa), so the tube cannot stretch the much stiffer fiber by the full
    surface strain; the soft adhesive layer shears and only a small fraction reaches the core. At
    the tightest bend (kappa_max = 133 1/m) the tube surface at r_t = 2 mm strains by
    kappa r_t cos^2(psi) ~ 0.23 along the fiber direction -- twenty times what a bare fiber survives
    (~1 % proof strain, and a fraction of that for long-term use). With eta = 0.02 the fiber sees
    ~4500 microstrain at the maximum bend: large against OFDR noise (~2 microstrain), yet well
    inside the fiber's safe strain (< 0.5 %). Real devices are calibrated; 0.02 sets the order.

Per-device spread (defaults of :meth:`Calibration.sample`):
    * ``transfer_std_rel = 0.08`` (8 % of eta): adhesive thickness and fill vary along a hand-glued
      0.3 x 0.4 mm groove, and strain transfer through a soft layer scales with its thickness and
      shear modulus; 5-10 % grating-to-grating variation is typical of bonded FBGs.
    * ``angle_std_rad = 3 deg``: the groove is machined, but the fiber can sit anywhere across its
      0.4 mm width and the OFDR sample positions along the fiber are registered to the tube only to
      ~0.1 mm; 0.1 mm on a 2 mm radius is ~3 deg, plus a little axial mis-registration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fbg_env.sensing.fiber_layout import FiberLayout

NOMINAL_TRANSFER = 0.02
"""Nominal strain transfer eta from tube surface to fiber (dimensionless); see module docstring."""

SILICONE_POISSON_RATIO = 0.49
"""Poisson ratio of silicone rubber (nearly incompressible, 0.47-0.5), dimensionless."""

DEFAULT_TRANSFER_STD_REL = 0.08
"""Default per-grating relative spread of eta between devices (dimensionless, 8 %)."""

DEFAULT_ANGLE_STD_RAD = math.radians(3.0)
"""Default per-grating spread of the grating angle between devices, rad (3 deg)."""

_MAX_CLIP_SIGMA = 3.0


def check_spread(transfer_std_rel: float, angle_std_rad: float) -> None:
    """Raise ValueError unless the device spreads are usable.

    ``transfer_std_rel`` (dimensionless) must lie in [0, 0.3] and ``angle_std_rad`` (rad) in
    [0, pi/4]; beyond that a "device" is no longer the design it claims to be.
    """
    if not (math.isfinite(transfer_std_rel) and 0.0 <= transfer_std_rel <= 0.3):
        raise ValueError(f"transfer_std_rel must lie in [0, 0.3], got {transfer_std_rel}")
    if not (math.isfinite(angle_std_rad) and 0.0 <= angle_std_rad <= math.pi / 4):
        raise ValueError(f"angle_std_rad must lie in [0, pi/4], got {angle_std_rad}")


def _readonly_vector(values: np.ndarray | float, size: int, name: str) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.ndim == 0:  # one value for every grating
        array = np.full(size, float(array))
    if array.ndim != 1:
        raise ValueError(f"Calibration.{name}: expected shape (M,), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"Calibration.{name} must be finite")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Calibration:
    """Per-grating parameters of one sensing device.

    Attributes:
        transfer: (M,) strain transfer eta_s from tube surface to fiber, dimensionless, > 0.
        angle_offset_rad: (M,) error of each grating's angle around the tube, rad (true angle is
            ``layout.angles_rad + angle_offset_rad``).
        poisson_ratio: Poisson ratio nu of the tube material, dimensionless, in [0, 0.5]
            (silicone ~0.49).
    """

    transfer: np.ndarray
    angle_offset_rad: np.ndarray
    poisson_ratio: float = SILICONE_POISSON_RATIO

    def __post_init__(self) -> None:
        transfer = np.array(self.transfer, dtype=np.float64)
        if transfer.ndim != 1:
            raise ValueError(f"Calibration.transfer: expected shape (M,), got {transfer.shape}")
        transfer = _readonly_vector(transfer, transfer.shape[0], "transfer")
        offset = _readonly_vector(self.angle_offset_rad, transfer.shape[0], "angle_offset_rad")
        if offset.shape != transfer.shape:
            raise ValueError(
                "Calibration: transfer and angle_offset_rad need the same shape (M,), got "
                f"{transfer.shape} and {offset.shape}"
            )
        if transfer.shape[0] < 1:
            raise ValueError("Calibration.transfer: needs at least one grating")
        if np.any(transfer <= 0.0):
            raise ValueError("Calibration.transfer must be > 0 for every grating")
        nu = self.poisson_ratio
        if isinstance(nu, bool) or not isinstance(nu, (int, float, np.floating, np.integer)):
            raise ValueError(f"Calibration.poisson_ratio must be a number, got {nu!r}")
        nu = float(nu)
        if not (math.isfinite(nu) and 0.0 <= nu <= 0.5):
            raise ValueError(f"Calibration.poisson_ratio must lie in [0, 0.5], got {nu}")
        object.__setattr__(self, "transfer", transfer)
        object.__setattr__(self, "angle_offset_rad", offset)
        object.__setattr__(self, "poisson_ratio", nu)

    @property
    def num_samples(self) -> int:
        """Number of gratings M."""
        return int(self.transfer.shape[0])

    def check_layout(self, layout: FiberLayout) -> None:
        """Raise ValueError unless this calibration has one entry per sample of ``layout``."""
        if self.num_samples != layout.num_samples:
            raise ValueError(
                f"Calibration has {self.num_samples} gratings but the layout has "
                f"num_samples={layout.num_samples}"
            )

    @classmethod
    def nominal(
        cls,
        layout: FiberLayout,
        transfer: float = NOMINAL_TRANSFER,
        poisson_ratio: float = SILICONE_POISSON_RATIO,
    ) -> Calibration:
        """The design values: the same ``transfer`` for every grating and no angle error."""
        m = layout.num_samples
        return cls(np.full(m, float(transfer)), np.zeros(m), poisson_ratio)

    @classmethod
    def sample(
        cls,
        layout: FiberLayout,
        rng: np.random.Generator,
        transfer_std_rel: float = DEFAULT_TRANSFER_STD_REL,
        angle_std_rad: float = DEFAULT_ANGLE_STD_RAD,
        transfer: float = NOMINAL_TRANSFER,
        poisson_ratio: float = SILICONE_POISSON_RATIO,
    ) -> Calibration:
        """Draw one manufactured device: independent Gaussian errors per grating.

        ``transfer_s = transfer * (1 + transfer_std_rel * z)`` and ``angle_offset_s =
        angle_std_rad * z'`` with z, z' standard normal clipped to +-3 sigma (so eta stays
        positive for any sensible spread). Draws transfer errors first, then angles.

        Args:
            layout: the fiber layout (gives M).
            rng: the only source of randomness.
            transfer_std_rel: relative std of eta, dimensionless, in [0, 0.3].
            angle_std_rad: std of the angle error, rad, in [0, pi/4].
            transfer: nominal eta, dimensionless, > 0.
            poisson_ratio: Poisson ratio of the tube, dimensionless.
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"Calibration.sample: rng must be a np.random.Generator, got {rng!r}")
        check_spread(transfer_std_rel, angle_std_rad)
        if not (math.isfinite(transfer) and transfer > 0.0):
            raise ValueError(f"transfer must be > 0, got {transfer}")
        m = layout.num_samples
        z_transfer = np.clip(rng.standard_normal(m), -_MAX_CLIP_SIGMA, _MAX_CLIP_SIGMA)
        z_angle = np.clip(rng.standard_normal(m), -_MAX_CLIP_SIGMA, _MAX_CLIP_SIGMA)
        return cls(
            transfer * (1.0 + transfer_std_rel * z_transfer),
            angle_std_rad * z_angle,
            poisson_ratio,
        )

    @classmethod
    def from_device_seed(
        cls,
        layout: FiberLayout,
        device_seed: int,
        transfer_std_rel: float = DEFAULT_TRANSFER_STD_REL,
        angle_std_rad: float = DEFAULT_ANGLE_STD_RAD,
    ) -> Calibration:
        """The device identified by ``device_seed``: :meth:`sample` with its own seeded rng."""
        return cls.sample(
            layout, np.random.default_rng(device_seed), transfer_std_rel, angle_std_rad
        )

    def to_dict(self) -> dict[str, object]:
        """JSON-safe dict (lists of floats)."""
        return {
            "transfer": self.transfer.tolist(),
            "angle_offset_rad": self.angle_offset_rad.tolist(),
            "poisson_ratio": self.poisson_ratio,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Calibration:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        unknown = sorted(set(data) - {"transfer", "angle_offset_rad", "poisson_ratio"})
        if unknown:
            raise ValueError(f"Calibration.from_dict: unknown keys {unknown}")
        return cls(**data)  # type: ignore[arg-type]
