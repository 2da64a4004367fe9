"""``oracle_contacts``: the oracle whose force distribution holds every contact, on hand-built
ground truths (the paper's Gaussian, sigma_f = 3 node spacings, written out here)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.oracle import OracleEstimator
from estimators.registry import CONTROL_EXPERIMENTS, default_estimators, make_estimator
from fbg_env.sim.ground_truth import Contact, CurvatureProfile, GroundTruth

M = 40
ARCS = np.linspace(3.0, 120.0, M)  # 3 mm spacing: sigma_f = 9 mm


def _contact(force_n: float, arc_mm: float) -> Contact:
    return Contact(
        force_n=force_n,
        point_world_mm=np.zeros(3),
        normal_world=np.array([1.0, 0.0, 0.0]),
        arc_mm=arc_mm,
        link_index=0,
        body="wall",
        force_world_n=np.array([force_n, 0.0, 0.0]),
    )


def _truth(*contacts: tuple[float, float]) -> GroundTruth:
    """A straight tube with ``(force N, arc mm)`` contacts, largest first (as the simulator
    sorts them)."""
    zeros = np.zeros(M)
    nodes = np.stack([zeros, zeros, ARCS], axis=1)
    return GroundTruth(
        node_arc_mm=ARCS,
        node_positions_base_mm=nodes,
        node_positions_world_mm=nodes,
        curvature_vector_per_m=np.zeros((M, 2)),
        curvature_per_m=zeros,
        bend_direction_rad=zeros,
        twist_rate_rad_per_m=zeros,
        axial_strain=zeros,
        tip_position_world_mm=np.array([0.0, 0.0, 120.0]),
        tip_position_base_mm=np.array([0.0, 0.0, 120.0]),
        tip_orientation_world=np.array([0.0, 0.0, 0.0, 1.0]),
        base_position_world_mm=np.zeros(3),
        base_orientation_world=np.array([0.0, 0.0, 0.0, 1.0]),
        contacts=tuple(_contact(f, a) for f, a in contacts),
        profile=CurvatureProfile.constant(120.0),
        time_s=0.0,
    )


def _gaussian(force_n: float, arc_mm: float) -> np.ndarray:
    return force_n * np.exp(-((ARCS - arc_mm) ** 2) / (2.0 * 9.0**2))


def test_the_distribution_is_the_sum_of_every_contacts_gaussian() -> None:
    truths = [_truth((0.4, 30.0), (0.3, 90.0), (0.05, 100.0)), _truth(), _truth((0.2, 60.0))]
    strains = np.zeros((3, M))
    every = make_estimator("oracle_contacts").estimate(strains, truth=truths)
    dominant = make_estimator("oracle").estimate(strains, truth=truths)
    expected = _gaussian(0.4, 30.0) + _gaussian(0.3, 90.0) + _gaussian(0.05, 100.0)
    np.testing.assert_allclose(every.force_distribution_n[0], expected, rtol=1e-12)
    np.testing.assert_allclose(dominant.force_distribution_n[0], _gaussian(0.4, 30.0), rtol=1e-12)
    np.testing.assert_array_equal(every.force_distribution_n[1], np.zeros(M))
    # one contact: both oracles agree
    np.testing.assert_allclose(every.force_distribution_n[2], dominant.force_distribution_n[2])
    # everything else is the oracle's: the dominant contact, the shape
    np.testing.assert_array_equal(every.force_n, [0.4, 0.0, 0.2])
    np.testing.assert_array_equal(every.force_location_mm, [30.0, 0.0, 60.0])
    np.testing.assert_array_equal(every.contact, dominant.contact)
    np.testing.assert_array_equal(every.tip_mm, dominant.tip_mm)


def test_oracle_contacts_is_named_and_kept_out_of_the_default_sweeps() -> None:
    estimator = make_estimator("oracle_contacts")
    assert isinstance(estimator, OracleEstimator) and estimator.all_contacts
    assert estimator.name == "oracle_contacts" and not make_estimator("oracle").all_contacts
    assert "oracle_contacts" in CONTROL_EXPERIMENTS
    assert "oracle_contacts" not in default_estimators() and "oracle" in default_estimators()
    with pytest.raises(TypeError, match="all_contacts must be a bool"):
        OracleEstimator(M, all_contacts=1)
