"""The estimator interface, re-exported from :mod:`fbg_env.estimation.interface` (the
environment owns the seam), plus the paper's Gaussian force distribution shared by the
implementations.

Units: mm, N, 1/m, rad, rad/m, microstrain.
"""

from __future__ import annotations

import functools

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
    force = _nan_to_num(force_n)
    location = _nan_to_num(location_mm)
    sigma = sigma_nodes * _mean_spacing_mm(np.asarray(node_arc_mm, dtype=np.float64).tobytes())
    offset = node_arc_mm[None, :] - location[:, None]
    return force[:, None] * np.exp(-(offset**2) / (2.0 * sigma**2))


def _nan_to_num(values: np.ndarray) -> np.ndarray:
    """``np.nan_to_num`` of ``values`` as float64: the array itself when every value is finite
    (the common case, at a fifth of ``nan_to_num``'s time)."""
    array = np.asarray(values, dtype=np.float64)
    return array if np.isfinite(array).all() else np.nan_to_num(array)


@functools.lru_cache(maxsize=16)
def _mean_spacing_mm(node_arc_bytes: bytes) -> float:
    """Mean spacing (mm) of the float64 node arcs (mm) whose bytes are ``node_arc_bytes`` (a
    layout's arcs are the same every call: computed once)."""
    return float(np.mean(np.diff(np.frombuffer(node_arc_bytes, dtype=np.float64))))
