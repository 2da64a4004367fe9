"""integrate_shape against closed forms: arc, straight tube, pure twist, shape errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.shape_integration import integrate_shape

ARCS = np.linspace(1.0, 118.0, 40)
TIP = 120.0


def arc_point(kappa_per_m: float, phi: float, s_mm: float) -> np.ndarray:
    """Closed-form point at arc s (mm) of a planar arc bending toward (cos phi, sin phi)."""
    if kappa_per_m == 0.0:
        return np.array([0.0, 0.0, s_mm])
    radius = 1000.0 / kappa_per_m
    lateral = radius * (1.0 - math.cos(s_mm / radius))
    return np.array(
        [lateral * math.cos(phi), lateral * math.sin(phi), radius * math.sin(s_mm / radius)]
    )


@pytest.mark.parametrize("kappa", [5.0, 40.0, 133.0])
@pytest.mark.parametrize("phi", [0.0, 1.0, -2.5])
def test_constant_curvature_gives_the_arc(kappa: float, phi: float) -> None:
    shape = (1, ARCS.size)
    nodes, tip = integrate_shape(
        np.full(shape, kappa), np.full(shape, phi), np.zeros(shape), ARCS, TIP
    )
    expected = np.stack([arc_point(kappa, phi, s) for s in ARCS])
    np.testing.assert_allclose(nodes[0], expected, atol=1e-9)
    np.testing.assert_allclose(tip[0], arc_point(kappa, phi, TIP), atol=1e-9)


def test_zero_curvature_is_the_z_axis() -> None:
    zeros = np.zeros((2, ARCS.size))
    nodes, tip = integrate_shape(zeros, zeros, zeros, ARCS, TIP)
    np.testing.assert_allclose(nodes[..., :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(nodes[..., 2], np.broadcast_to(ARCS, (2, ARCS.size)))
    np.testing.assert_allclose(tip, [[0.0, 0.0, TIP]] * 2)


def test_pure_twist_leaves_the_centreline_straight() -> None:
    zeros = np.zeros((1, ARCS.size))
    nodes, tip = integrate_shape(zeros, zeros, np.full_like(zeros, 50.0), ARCS, TIP)
    np.testing.assert_allclose(nodes[0, :, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(tip[0], [0.0, 0.0, TIP], atol=1e-12)


def test_wrong_shapes_raise() -> None:
    good = np.zeros((1, ARCS.size))
    with pytest.raises(ValueError, match="share shape"):
        integrate_shape(good, np.zeros((1, 3)), good, ARCS, TIP)
    with pytest.raises(ValueError, match="share shape"):
        integrate_shape(good, good, good, ARCS[:-1], TIP)
    with pytest.raises(ValueError, match="increase"):
        integrate_shape(good, good, good, ARCS[::-1], TIP)
    with pytest.raises(ValueError, match="tip_arc_mm"):
        integrate_shape(good, good, good, ARCS, 100.0)
