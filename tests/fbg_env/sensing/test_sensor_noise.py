"""Noise configuration, noise statistics, and the temperature random walk."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig, TemperatureDrift
from fbg_env.sim.ground_truth import CurvatureProfile

KAPPA_MAX = 1000.0 / 7.5


def test_defaults_are_the_documented_physics() -> None:
    cfg = SensorNoiseConfig()
    assert cfg.enabled and cfg.temperature_enabled and cfg.temperature_active
    assert cfg.white_noise_ue == 2.0
    assert cfg.dropout_probability == 0.0
    # 13 pm/°C over 1.2 pm/µε: one degree reads as ~10.8 µε.
    assert cfg.apparent_strain_ue_per_c == pytest.approx(10.83, abs=0.01)
    # At the tightest bend the noise std is sqrt(2^2 + 6.67^2) ~ 6.96 µε.
    assert float(cfg.noise_std_ue(KAPPA_MAX)) == pytest.approx(6.96, abs=0.01)
    off = SensorNoiseConfig.off()
    assert not off.enabled and not off.temperature_active


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"white_noise_ue": -1.0}, "white_noise_ue"),
        ({"white_noise_ue": float("nan")}, "white_noise_ue"),
        ({"curvature_noise_ue_per_inv_m": -0.1}, "curvature_noise_ue_per_inv_m"),
        ({"temperature_offset_std_c": float("inf")}, "temperature_offset_std_c"),
        ({"temperature_drift_std_c_per_sqrt_s": -1e-3}, "temperature_drift_std_c_per_sqrt_s"),
        ({"temperature_sensitivity_pm_per_c": 0.0}, "temperature_sensitivity_pm_per_c"),
        ({"strain_sensitivity_pm_per_ue": -1.2}, "strain_sensitivity_pm_per_ue"),
        ({"dropout_probability": 1.5}, "dropout_probability"),
        ({"dropout_probability": -0.1}, "dropout_probability"),
        ({"enabled": "yes"}, "enabled"),
        ({"temperature_enabled": 1}, "temperature_enabled"),
        ({"white_noise_ue": True}, "white_noise_ue"),
    ],
)
def test_invalid_config_raises_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SensorNoiseConfig(**kwargs)


def test_config_dict_round_trip() -> None:
    cfg = SensorNoiseConfig(white_noise_ue=3.0, dropout_probability=0.1)
    assert SensorNoiseConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown"):
        SensorNoiseConfig.from_dict({"shot_noise": 1.0})


def _residuals(noise: SensorNoiseConfig, profile: CurvatureProfile, n: int) -> np.ndarray:
    sensor = FBGSensor(noise=noise)
    rng = np.random.default_rng(1234)
    sensor.reset(rng)
    ideal = sensor.ideal(profile)
    return np.stack([sensor.measure(profile, 0.05, rng) - ideal for _ in range(n)])


def test_white_noise_std_matches_config() -> None:
    noise = SensorNoiseConfig(
        white_noise_ue=2.0, curvature_noise_ue_per_inv_m=0.0, temperature_enabled=False
    )
    res = _residuals(noise, CurvatureProfile.constant(120.0), 2000)
    assert res.std() == pytest.approx(2.0, rel=0.1)
    assert abs(res.mean()) < 0.05
    # Every grating has the same noise level, and neighbours are uncorrelated.
    np.testing.assert_allclose(res.std(axis=0), 2.0, rtol=0.1)
    assert abs(np.corrcoef(res[:, 3], res[:, 4])[0, 1]) < 0.1


def test_curvature_noise_grows_with_bend() -> None:
    noise = SensorNoiseConfig(
        white_noise_ue=0.0, curvature_noise_ue_per_inv_m=0.05, temperature_enabled=False
    )
    bent = _residuals(noise, CurvatureProfile.constant(120.0, KAPPA_MAX, 0.4), 2000)
    assert bent.std() == pytest.approx(0.05 * KAPPA_MAX, rel=0.1)  # 6.67 µε
    half = _residuals(noise, CurvatureProfile.constant(120.0, KAPPA_MAX / 2, 2.0), 2000)
    assert half.std() == pytest.approx(0.05 * KAPPA_MAX / 2, rel=0.1)
    straight = _residuals(noise, CurvatureProfile.constant(120.0), 10)
    assert np.all(straight == 0.0)


def test_white_and_curvature_noise_add_in_quadrature() -> None:
    noise = SensorNoiseConfig(
        white_noise_ue=4.0, curvature_noise_ue_per_inv_m=0.05, temperature_enabled=False
    )
    res = _residuals(noise, CurvatureProfile.constant(120.0, KAPPA_MAX, 0.0), 2000)
    assert res.std() == pytest.approx(math.hypot(4.0, 0.05 * KAPPA_MAX), rel=0.1)  # 7.78 µε


def test_curvature_noise_follows_the_local_curvature() -> None:
    # Bend only on the distal half: proximal gratings keep the white level only.
    arc = np.array([0.0, 55.0, 65.0, 120.0])
    curv = np.array([[0.0, 0.0], [0.0, 0.0], [120.0, 0.0], [120.0, 0.0]])
    profile = CurvatureProfile(arc, curv, np.zeros(4), np.zeros(4))
    noise = SensorNoiseConfig(
        white_noise_ue=1.0, curvature_noise_ue_per_inv_m=0.05, temperature_enabled=False
    )
    res = _residuals(noise, profile, 3000)
    z = FBGSensor().layout.axial_positions_mm
    assert res[:, z < 54.0].std() == pytest.approx(1.0, rel=0.1)
    assert res[:, z > 66.0].std() == pytest.approx(math.hypot(1.0, 6.0), rel=0.1)


def test_temperature_offset_and_drift_statistics() -> None:
    drift = TemperatureDrift(offset_std_c=1.5, drift_std_c_per_sqrt_s=0.2)
    rng = np.random.default_rng(7)
    offsets = np.array([drift.reset(rng) for _ in range(4000)])
    assert offsets.std() == pytest.approx(1.5, rel=0.1)
    drift.reset(rng)
    temps = np.array([drift.step(0.25, rng) for _ in range(4000)])
    steps = np.diff(temps)
    assert steps.std() == pytest.approx(0.2 * math.sqrt(0.25), rel=0.1)  # 0.1 °C per step
    assert drift.step(0.0, rng) == temps[-1]  # no time, no drift
    with pytest.raises(ValueError, match="dt_s"):
        drift.step(-0.1, rng)
    with pytest.raises(ValueError, match="offset_std_c"):
        TemperatureDrift(-1.0, 0.1)
    drift.restore(0.75)  # the walk goes on from where it is put back
    assert drift.temperature_c == 0.75 and drift.step(0.0, rng) == 0.75
    with pytest.raises(ValueError, match="expected a finite"):
        drift.restore(float("nan"))


def test_limits_of_the_settings_are_accepted() -> None:
    """Sensitivities below 1 pm are positive, a dead fiber (dropout 1) and noiseless
    temperature (zero stds) are allowed; ``off()`` switches every source off, temperature
    included."""
    config = SensorNoiseConfig(
        temperature_sensitivity_pm_per_c=0.5, strain_sensitivity_pm_per_ue=0.8
    )
    assert config.apparent_strain_ue_per_c == pytest.approx(0.625)
    assert SensorNoiseConfig(dropout_probability=1.0).dropout_probability == 1.0
    off = SensorNoiseConfig.off()
    assert (off.enabled, off.temperature_enabled, off.temperature_active) == (False, False, False)
    still = TemperatureDrift(0.0, 0.0)
    assert (
        still.reset(np.random.default_rng(0)) == 0.0
        and still.step(1.0, np.random.default_rng(1)) == 0.0
    )
    for name in ("offset_std_c", "drift_std_c_per_sqrt_s"):
        with pytest.raises(ValueError, match=rf"^TemperatureDrift\.{name} must be finite and >= 0"):
            TemperatureDrift(**{"offset_std_c": 1.0, "drift_std_c_per_sqrt_s": 0.1, name: -1.0})


def test_the_walk_adds_scaled_draws_of_the_generator_and_none_at_dt_zero() -> None:
    """A new walk starts at 0 °C; each step of dt > 0 adds drift * sqrt(dt) times the
    generator's next normal draw; a step of dt = 0 draws nothing (the stream is untouched)."""
    drift = TemperatureDrift(offset_std_c=1.0, drift_std_c_per_sqrt_s=0.3)
    assert drift.temperature_c == 0.0
    rng = np.random.default_rng(9)
    mirror = np.random.default_rng(9)
    expected = 1.0 * mirror.standard_normal()
    assert drift.reset(rng) == expected
    for dt in (0.05, 0.2):
        expected += 0.3 * math.sqrt(dt) * mirror.standard_normal()
        assert drift.step(dt, rng) == pytest.approx(expected, rel=1e-15)
    state = rng.bit_generator.state
    assert drift.step(0.0, rng) == pytest.approx(expected, rel=1e-15)
    assert rng.bit_generator.state == state
