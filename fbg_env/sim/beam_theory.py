"""Closed-form small-deflection beam results used to check and drive the chain (Euler-Bernoulli)."""

from __future__ import annotations

import numpy as np

from fbg_env.sim.scope_config import ScopeConfig


def bending_stiffness_at(config: ScopeConfig, arc_mm: np.ndarray) -> np.ndarray:
    """EI (N*m^2) of the tube at arc positions ``arc_mm`` (mm from the proximal end)."""
    arc = np.asarray(arc_mm, dtype=np.float64)
    return np.where(
        arc >= config.bending_start_mm, config.bending_stiffness_nm2, config.shaft_stiffness_nm2
    )


def cantilever_compliance_mm_per_n(
    config: ScopeConfig, load_arc_mm: float, samples: int = 2001
) -> float:
    """Lateral deflection (mm) per N of a point load at ``load_arc_mm`` on the tube clamped at its
    proximal end: delta / F = integral_0^a (a - s)^2 / EI(s) ds (unit-load method)."""
    a = float(load_arc_mm)
    if not 0.0 < a <= config.tube_length_mm:
        raise ValueError(f"load_arc_mm must be in (0, {config.tube_length_mm}], got {a}")
    s = np.linspace(0.0, a, samples)
    integrand = ((a - s) / 1000.0) ** 2 / bending_stiffness_at(config, s)
    return float(np.trapezoid(integrand, s / 1000.0) * 1000.0)
