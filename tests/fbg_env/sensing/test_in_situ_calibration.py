"""The in-situ calibration routine: the fit recovers the device, the correction gives the
nominal device's strains, dead gratings and bad arguments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.sensing.in_situ_calibration import (
    CalibrationFixture,
    InSituCalibration,
    bend_operator,
    calibrate_in_situ,
)
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import CurvatureProfile


def _device(noise: SensorNoiseConfig | None = None, seed: int = 3) -> FBGSensor:
    sensor = FBGSensor(
        noise=noise,
        randomize_calibration=True,
        transfer_std_rel=0.2,
        angle_std_rad=math.radians(8.0),
    )
    sensor.reset(np.random.default_rng(seed))
    return sensor


def _varying_profile() -> CurvatureProfile:
    """A shape like a kidney's: bends of 20-40 mm wavelength and a kink at 90 mm (a contact)."""
    arc = np.linspace(0.0, 120.0, 121)
    curvature = np.stack([30 * np.sin(arc / 20), 40 * np.cos(arc / 13) + 20 * (arc > 90)], 1)
    return CurvatureProfile(arc, curvature, np.zeros(arc.size), np.zeros(arc.size))


def test_noise_free_fit_is_the_device_and_corrects_a_constant_bend_exactly() -> None:
    sensor = _device(SensorNoiseConfig.off())
    fit = calibrate_in_situ(sensor, np.random.default_rng(0))
    np.testing.assert_allclose(
        fit.bend_operator, bend_operator(sensor.model, sensor.calibration), rtol=1e-9, atol=1e-9
    )
    nominal = bend_operator(sensor.model, sensor.nominal_calibration)
    assert np.abs(fit.bend_operator - nominal).max() > 0.1 * np.abs(nominal).max()  # a real device
    bend = CurvatureProfile.uniform(sensor.layout.tube_length_mm, np.array([-20.0, 35.0]))
    measured = sensor.ideal(bend)
    wanted = sensor.model.strains(bend, sensor.nominal_calibration)
    assert np.abs(measured - wanted).mean() > 20.0  # µε: the device reads it differently
    np.testing.assert_allclose(fit.correct(measured), wanted, rtol=0, atol=1e-8)


def test_the_nominal_device_is_left_as_it_is() -> None:
    sensor = FBGSensor(noise=SensorNoiseConfig.off())
    sensor.reset(np.random.default_rng(0))
    fit = calibrate_in_situ(sensor, np.random.default_rng(0))
    np.testing.assert_allclose(fit.correction, np.eye(sensor.num_samples), rtol=0, atol=1e-9)


DEVICE_ONLY = CalibrationFixture(compensate_temperature=False)


def test_with_noise_the_fit_is_close_and_a_curved_shape_reads_nearly_nominal() -> None:
    sensor = _device()
    fit = calibrate_in_situ(sensor, np.random.default_rng(1), DEVICE_ONLY)
    true = bend_operator(sensor.model, sensor.calibration)
    assert np.abs(fit.bend_operator - true).max() < 2e-3 * np.abs(true).max()
    profile = _varying_profile()
    measured = sensor.ideal(profile)
    wanted = sensor.model.strains(profile, sensor.nominal_calibration)
    raw = np.abs(measured - wanted).mean()
    assert np.abs(fit.correct(measured) - wanted).mean() < raw / 3.0
    # the correction does not amplify the sensor's noise
    assert np.linalg.norm(fit.correction, axis=1).mean() < 1.1
    # same device and seed, same fit (the routine's readings advance the sensor's temperature,
    # so a second routine on the same sensor reads other values)
    again = calibrate_in_situ(_device(), np.random.default_rng(1), DEVICE_ONLY)
    np.testing.assert_array_equal(again.correction, fit.correction)
    other = calibrate_in_situ(_device(), np.random.default_rng(2), DEVICE_ONLY)
    assert not np.array_equal(other.correction, fit.correction)


def test_a_three_grating_window_is_ill_posed() -> None:
    """73 deg of helix cannot separate a bend from the common mode: the fit amplifies noise."""
    sensor = _device(SensorNoiseConfig.off())
    narrow = calibrate_in_situ(sensor, np.random.default_rng(0), CalibrationFixture(window=3))
    wide = calibrate_in_situ(sensor, np.random.default_rng(0))
    assert np.linalg.norm(narrow.correction, axis=1).mean() > 3.0
    assert np.linalg.norm(wide.correction, axis=1).mean() < 1.1


def test_batches_and_dead_gratings() -> None:
    sensor = _device(SensorNoiseConfig.off())
    fit = calibrate_in_situ(sensor, np.random.default_rng(0), DEVICE_ONLY)
    rows = np.stack([sensor.ideal(_varying_profile()), sensor.ideal(CurvatureProfile.uniform(
        sensor.layout.tube_length_mm, np.array([10.0, 0.0])))])  # fmt: skip
    batch = fit.correct(rows)
    for i in range(2):
        np.testing.assert_allclose(batch[i], fit.correct(rows[i]), rtol=0, atol=1e-9)
    dead = rows[0].copy()
    dead[20] = np.nan
    out = fit.correct(dead)
    assert np.isnan(out[20]) and np.isfinite(np.delete(out, 20)).all()
    touched = fit.correction[:, 20] != 0.0
    touched[20] = False
    np.testing.assert_array_equal(out[touched], dead[touched])  # raw where the window is dead
    far = ~touched
    far[20] = False
    np.testing.assert_allclose(out[far], fit.correct(rows[0])[far], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="expected strains of shape"):
        fit.correct(np.zeros(39))


def test_the_temperature_is_compensated_in_every_measurement() -> None:
    """The same shape at temperature offsets 5 degC apart (54 µε of common mode) reads the same
    to about a microstrain after the compensation, and the device correction is unchanged by it;
    with dead gratings the common mode comes from the windows that read."""
    sensor = _device(SensorNoiseConfig.off())
    fit = calibrate_in_situ(sensor, np.random.default_rng(0))
    plain = calibrate_in_situ(sensor, np.random.default_rng(0), DEVICE_ONLY)
    np.testing.assert_array_equal(fit.correction, plain.correction)
    apparent = SensorNoiseConfig().apparent_strain_ue_per_c
    shape = sensor.ideal(_varying_profile())
    cold, warm = fit.correct(shape), fit.correct(shape + 5.0 * apparent)
    assert np.abs(plain.correct(shape + 5.0 * apparent) - plain.correct(shape)).mean() > 50.0
    assert np.abs(warm - cold).max() < 1e-6  # a pure common mode is removed exactly
    # on a scope's shape (a straight shaft, the bending section bent; no temperature) the
    # common mode found is small: most windows see a constant curvature. A curvature varying
    # everywhere biases it (by 51 µε on the shape above).
    arc = np.linspace(0.0, 120.0, 121)
    bent = np.clip((arc - 75.0) / 10.0, 0.0, 1.0)[:, None] * np.array([[30.0, -45.0]])
    scope = CurvatureProfile(arc, bent, np.zeros(arc.size), np.zeros(arc.size))
    straight_and_bent = sensor.ideal(scope)
    assert np.abs(fit.correct(straight_and_bent) - plain.correct(straight_and_bent)).max() < 2.0
    dead = straight_and_bent + 5.0 * apparent
    dead[[3, 30]] = np.nan
    out = fit.correct(dead)
    assert np.isnan(out[[3, 30]]).all() and np.isfinite(np.delete(out, [3, 30])).all()
    far = np.abs(np.arange(40)[:, None] - np.array([3, 30])[None, :]).min(axis=1) > 7
    expected = fit.correct(straight_and_bent)
    assert np.abs(out[far] - expected[far]).max() < 2.0


def test_a_device_with_dead_gratings_is_calibrated_where_it_reads() -> None:
    sensor = FBGSensor(noise=SensorNoiseConfig(dropout_probability=0.1), randomize_calibration=True)
    sensor.reset(np.random.default_rng(4))
    dead = sensor.dead_gratings
    assert 0 < dead.sum() < sensor.num_samples
    fit = calibrate_in_situ(sensor, np.random.default_rng(0))
    nominal = bend_operator(sensor.model, sensor.nominal_calibration)
    np.testing.assert_array_equal(fit.bend_operator[dead], nominal[dead])
    assert np.isnan(fit.bias_ue[dead]).all() and np.isfinite(fit.bias_ue[~dead]).all()
    true = bend_operator(sensor.model, sensor.calibration)
    assert np.abs(fit.bend_operator[~dead] - true[~dead]).max() < 2e-3 * np.abs(true).max()


def test_bad_arguments() -> None:
    sensor = _device()
    with pytest.raises(ValueError, match="rng must be"):
        calibrate_in_situ(sensor, 0)
    with pytest.raises(ValueError, match="sensor must be an FBGSensor"):
        calibrate_in_situ(object(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="fixture must be"):
        calibrate_in_situ(sensor, np.random.default_rng(0), fixture={"window": 5})
    for kwargs, message in (
        ({"curvature_per_m": 0.0}, "curvature_per_m must be > 0"),
        ({"directions": 1}, "directions must be an int >= 2"),
        ({"repeats": 0}, "repeats must be an int >= 1"),
        ({"window": 6}, "window must be odd"),
        ({"reading_interval_s": -1.0}, "reading_interval_s must be >= 0"),
        ({"compensate_temperature": 1}, "compensate_temperature must be a bool"),
    ):
        with pytest.raises(ValueError, match=message):
            CalibrationFixture(**kwargs)
    with pytest.raises(ValueError, match="operators must be"):
        InSituCalibration.from_operators(np.zeros((5, 2)), np.zeros(5), np.zeros((5, 2)), 7)
