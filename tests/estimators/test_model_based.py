"""ModelBasedEstimator (paper II-B triplets): exact inversion, bias, devices, dead gratings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.model_based import ModelBasedEstimator, grating_sensitivities, triplet_indices
from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import CurvatureProfile

LAYOUT = FiberLayout()
TUBE_MM = LAYOUT.tube_length_mm


def ideal_strains(profile: CurvatureProfile, calibration: Calibration | None = None) -> np.ndarray:
    sensor = FBGSensor(LAYOUT, noise=SensorNoiseConfig.off(), calibration=calibration)
    sensor.reset(np.random.default_rng(0))
    return sensor.measure(profile, 0.05, np.random.default_rng(0))


def arc_point(kappa_per_m: float, phi: float, s_mm: float) -> np.ndarray:
    radius = 1000.0 / kappa_per_m
    lateral = radius * (1.0 - math.cos(s_mm / radius))
    return np.array(
        [lateral * math.cos(phi), lateral * math.sin(phi), radius * math.sin(s_mm / radius)]
    )


@pytest.fixture(scope="module")
def estimator() -> ModelBasedEstimator:
    return ModelBasedEstimator(LAYOUT)


def test_triplets_are_consecutive_with_full_triplets_at_the_ends() -> None:
    idx = triplet_indices(6)
    np.testing.assert_array_equal(idx[0], [0, 1, 2])
    np.testing.assert_array_equal(idx[3], [2, 3, 4])
    np.testing.assert_array_equal(idx[5], [3, 4, 5])


def test_sensitivities_reproduce_the_sensor(estimator: ModelBasedEstimator) -> None:
    sens = grating_sensitivities(LAYOUT, Calibration.nominal(LAYOUT))
    c = np.array([30.0, -12.0])
    profile = CurvatureProfile.constant(TUBE_MM, float(np.hypot(*c)), math.atan2(c[1], c[0]))
    np.testing.assert_allclose(sens @ c, ideal_strains(profile), rtol=1e-12)


@pytest.mark.parametrize("kappa", [1.0, 20.0, 75.0, 133.0])
@pytest.mark.parametrize("phi", [0.0, 0.7, 2.5, -1.9])
@pytest.mark.parametrize(
    ("axial", "twist", "temperature_ue"), [(0.0, 0.0, 0.0), (2e-3, 15.0, 40.0)]
)
def test_noise_free_constant_bend_is_inverted_exactly(
    estimator: ModelBasedEstimator,
    kappa: float,
    phi: float,
    axial: float,
    twist: float,
    temperature_ue: float,
) -> None:
    profile = CurvatureProfile.constant(
        TUBE_MM, kappa, phi, twist_rate_rad_per_m=twist, axial_strain=axial
    )
    strains = ideal_strains(profile) + temperature_ue  # common-mode temperature as apparent strain
    est = estimator.estimate(strains)
    np.testing.assert_allclose(est.curvature_per_m, kappa, rtol=1e-6)
    wrapped = np.angle(np.exp(1j * (est.bend_direction_rad - phi)))
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-6)
    np.testing.assert_array_equal(est.twist_rate_rad_per_m, 0.0)
    if twist == 0.0:
        # The curvature is exact, so the integrated shape is the closed-form arc to rounding
        # (the integrator is exact for piecewise-constant curvature): 1e-6 mm, well under 0.1 mm.
        expected = np.stack([arc_point(kappa, phi, s) for s in estimator.node_arc_mm])
        assert np.max(np.linalg.norm(est.node_positions_mm[0] - expected, axis=-1)) < 1e-6
        assert np.linalg.norm(est.tip_mm[0] - arc_point(kappa, phi, TUBE_MM)) < 1e-6


def test_bias_absorbs_axial_strain_twist_and_temperature(estimator: ModelBasedEstimator) -> None:
    base = ideal_strains(CurvatureProfile.constant(TUBE_MM, 50.0, 1.0))
    biased = (
        ideal_strains(
            CurvatureProfile.constant(
                TUBE_MM, 50.0, 1.0, twist_rate_rad_per_m=10.0, axial_strain=1e-3
            )
        )
        + 25.0
    )
    c0, bias0, _ = estimator.solve(base)
    c1, bias1, _ = estimator.solve(biased)
    np.testing.assert_allclose(c1, c0, rtol=1e-9)
    np.testing.assert_allclose(bias0, 0.0, atol=1e-9)
    expected = biased - base  # the same for every grating: a pure bias
    np.testing.assert_allclose(bias1[0], expected, rtol=1e-9)


def test_no_force_and_shapes(estimator: ModelBasedEstimator) -> None:
    est = estimator.estimate(np.zeros((3, LAYOUT.num_samples)))
    assert est.batch_size == 3
    assert not est.has_force
    assert np.all(np.isnan(est.force_n)) and np.all(np.isnan(est.force_location_mm))
    assert np.all(np.isnan(est.force_distribution_n))
    assert not est.contact.any()
    assert est.node_positions_mm.shape == (3, 40, 3) and est.tip_mm.shape == (3, 3)
    np.testing.assert_allclose(est.tip_mm, [[0.0, 0.0, TUBE_MM]] * 3)


def test_batch_matches_rows(estimator: ModelBasedEstimator) -> None:
    rng = np.random.default_rng(3)
    rows = np.stack(
        [
            ideal_strains(CurvatureProfile.constant(TUBE_MM, k, p))
            for k, p in rng.uniform(0, 3, (5, 2)) * [40, 2]
        ]
    )
    batch = estimator.estimate(rows)
    for i, row in enumerate(rows):
        single = estimator.estimate(row)
        np.testing.assert_allclose(batch.curvature_per_m[i], single.curvature_per_m[0], rtol=1e-12)
        np.testing.assert_allclose(batch.tip_mm[i], single.tip_mm[0], atol=1e-9)


def test_device_calibration_error_degrades_the_estimate(estimator: ModelBasedEstimator) -> None:
    """The paper's point: the nominal model misreads a manufactured device."""
    profile = CurvatureProfile.constant(TUBE_MM, 60.0, 0.4)
    nominal = estimator.estimate(ideal_strains(profile))
    rng = np.random.default_rng(11)
    errors, tip_errors = [], []
    for _ in range(5):
        device = Calibration.sample(LAYOUT, rng)
        est = estimator.estimate(ideal_strains(profile, device))
        errors.append(np.mean(np.abs(est.curvature_per_m - 60.0)))
        tip_errors.append(np.linalg.norm(est.tip_mm[0] - nominal.tip_mm[0]))
    nominal_error = np.mean(np.abs(nominal.curvature_per_m - 60.0))
    assert nominal_error < 1e-9
    assert min(errors) > 0.5  # 1/m: several % of the curvature, on every device
    assert min(tip_errors) > 0.5  # mm
    # Larger device spread, larger error.
    wide = Calibration.sample(
        LAYOUT, np.random.default_rng(11), transfer_std_rel=0.2, angle_std_rad=0.2
    )
    narrow = Calibration.sample(
        LAYOUT, np.random.default_rng(11), transfer_std_rel=0.02, angle_std_rad=0.01
    )
    err_wide = np.mean(
        np.abs(estimator.estimate(ideal_strains(profile, wide)).curvature_per_m - 60)
    )
    err_narrow = np.mean(
        np.abs(estimator.estimate(ideal_strains(profile, narrow)).curvature_per_m - 60)
    )
    assert err_wide > 3 * err_narrow


def test_calibrated_model_inverts_its_own_device_exactly() -> None:
    device = Calibration.from_device_seed(LAYOUT, 5)
    profile = CurvatureProfile.constant(TUBE_MM, 60.0, 0.4)
    est = ModelBasedEstimator(LAYOUT, device).estimate(ideal_strains(profile, device))
    np.testing.assert_allclose(est.curvature_per_m, 60.0, rtol=1e-6)


@pytest.mark.parametrize("dead", [[5], [0], [39], [0, 1], [10, 11, 12], [20, 22, 38, 39]])
def test_dead_gratings_give_finite_flagged_output(
    estimator: ModelBasedEstimator, dead: list[int]
) -> None:
    profile = CurvatureProfile.constant(TUBE_MM, 40.0, -0.8, axial_strain=1e-3)
    strains = ideal_strains(profile)
    strains[dead] = np.nan
    good = ideal_strains(profile)
    batch = np.stack([strains, good])
    est = estimator.estimate(batch)
    for field in (est.curvature_per_m, est.bend_direction_rad, est.node_positions_mm, est.tip_mm):
        assert np.all(np.isfinite(field))
    expected = np.zeros((2, 40), dtype=bool)
    expected[0, dead] = True
    np.testing.assert_array_equal(est.dead_gratings, expected)
    # A constant bend is still recovered: every triplet of valid gratings sees the same state.
    np.testing.assert_allclose(est.curvature_per_m, 40.0, rtol=1e-6)


def test_too_few_valid_gratings_report_straight(estimator: ModelBasedEstimator) -> None:
    strains = np.full(40, np.nan)
    strains[[3, 4]] = 100.0
    est = estimator.estimate(strains)
    np.testing.assert_array_equal(est.curvature_per_m, 0.0)
    assert np.all(np.isfinite(est.tip_mm))
    assert est.dead_gratings.sum() == 38


def test_noise_degrades_gracefully(estimator: ModelBasedEstimator) -> None:
    """With the default sensor noise (nominal device) the curvature error stays small."""
    sensor = FBGSensor(LAYOUT)
    rng = np.random.default_rng(2)
    sensor.reset(rng)
    profile = CurvatureProfile.constant(TUBE_MM, 60.0, 0.4)
    strains = np.stack([sensor.measure(profile, 0.05, rng) for _ in range(200)])
    est = estimator.estimate(strains)
    rms = np.sqrt(np.mean((est.curvature_per_m - 60.0) ** 2))
    assert rms < 3.0  # 1/m (measured ~1 1/m: noise amplified by the 37 deg triplet spread)
    assert np.all(np.linalg.norm(est.tip_mm - arc_point(60.0, 0.4, TUBE_MM), axis=-1) < 10.0)


@pytest.mark.parametrize(
    "bad", [np.zeros(39), np.zeros((2, 41)), np.zeros((2, 3, 40)), np.full(40, np.inf)]
)
def test_bad_strains_raise(estimator: ModelBasedEstimator, bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="strains"):
        estimator.estimate(bad)


def test_singular_layout_is_rejected() -> None:
    # Samples exactly one pitch apart sit at one angle: no triplet can be inverted.
    per_turn = FiberLayout().fiber_length_per_turn_mm
    layout = FiberLayout(num_samples=3, sample_spacing_mm=per_turn, gauge_length_mm=1e-3)
    with pytest.raises(ValueError, match="singular"):
        ModelBasedEstimator(layout)
