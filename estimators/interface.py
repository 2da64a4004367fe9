"""The estimator interface, re-exported from :mod:`fbg_env.estimation.interface` (the
environment owns the seam), plus the paper's Gaussian force distribution shared by the
implementations.

Units: mm, N, 1/m, rad, rad/m, microstrain.
"""

from __future__ import annotations

import numpy as np

from fbg_env.estimation.interface import CONTACT_THRESHOLD_N, Estimate, Estimator

__all__ = ["CONTACT_THRESHOLD_N", "Estimate", "Estimator", "gaussian_force_distribution"]


def gaussian_force_distribution(
    force_n: np.ndarray, location_mm: np.ndarray, node_arc_mm: np.ndarray, sigma_nodes: float = 3.0
) -> np.ndarray:
    """The paper's force distribution: f_i = F_c exp(-(x_i - x_c)^2 / (2 sigma_f^2)).

    ``sigma_nodes`` is sigma_f in node spacings (the paper's 3). Returns (B, M) N; zero where the
    force is zero or NaN.
    """
    force = np.nan_to_num(np.asarray(force_n, dtype=np.float64))
    location = np.nan_to_num(np.asarray(location_mm, dtype=np.float64))
    spacing = float(np.mean(np.diff(node_arc_mm)))
    sigma = sigma_nodes * spacing
    offset = node_arc_mm[None, :] - location[:, None]
    return force[:, None] * np.exp(-(offset**2) / (2.0 * sigma**2))
