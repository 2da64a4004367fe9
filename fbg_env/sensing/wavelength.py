"""Bragg wavelength shift <-> strain at constant temperature (paper eq. 2).

    eps = d_lambda / (lambda (1 - p_e))

with ``lambda`` the Bragg wavelength and ``p_e`` the effective photo-elastic (strain) coefficient
of the fiber (~0.22 for silica). At 1550 nm one microstrain shifts the peak by
1550 nm * 0.78 * 1e-6 ~ 1.21 pm. NaN entries (dead gratings) pass through unchanged.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_BRAGG_WAVELENGTH_NM = 1550.0
"""Bragg wavelength of the gratings, nm (C-band interrogators)."""

DEFAULT_PHOTOELASTIC = 0.22
"""Effective photo-elastic coefficient p_e of silica fiber, dimensionless."""


def _scale_pm_per_ue(bragg_wavelength_nm: float, photoelastic: float) -> float:
    """Wavelength shift per microstrain, pm/µε: lambda[nm] * 1e3 pm/nm * (1 - p_e) * 1e-6."""
    if not (math.isfinite(bragg_wavelength_nm) and bragg_wavelength_nm > 0.0):
        raise ValueError(f"bragg_wavelength_nm must be finite and > 0, got {bragg_wavelength_nm}")
    if not (math.isfinite(photoelastic) and 0.0 <= photoelastic < 1.0):
        raise ValueError(f"photoelastic must lie in [0, 1), got {photoelastic}")
    return bragg_wavelength_nm * (1.0 - photoelastic) * 1e-3


def strain_to_wavelength_shift_pm(
    strain_ue: np.ndarray | float,
    bragg_wavelength_nm: float = DEFAULT_BRAGG_WAVELENGTH_NM,
    photoelastic: float = DEFAULT_PHOTOELASTIC,
) -> np.ndarray:
    """Bragg wavelength shift (pm) caused by fiber strain ``strain_ue`` (µε), any shape."""
    scale = _scale_pm_per_ue(bragg_wavelength_nm, photoelastic)
    return np.asarray(strain_ue, dtype=np.float64) * scale


def wavelength_shift_to_strain_ue(
    shift_pm: np.ndarray | float,
    bragg_wavelength_nm: float = DEFAULT_BRAGG_WAVELENGTH_NM,
    photoelastic: float = DEFAULT_PHOTOELASTIC,
) -> np.ndarray:
    """Fiber strain (µε) from the Bragg wavelength shift ``shift_pm`` (pm), any shape (eq. 2)."""
    scale = _scale_pm_per_ue(bragg_wavelength_nm, photoelastic)
    return np.asarray(shift_pm, dtype=np.float64) / scale
