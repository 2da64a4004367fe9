"""FBGSensor: ideal path against closed forms, temperature, seeding, devices, dropout, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import CurvatureProfile

PSI = math.atan(2 * math.pi * 2.0 / 30.0)
R_T_M = 2.0e-3
ETA = 0.02
NU = 0.49
KAPPA_MAX = 1000.0 / 7.5
GAUGE_WIDTH_RAD = 2 * math.pi * 1.5 * math.cos(PSI) / 30.0
QUIET_WITH_TEMPERATURE = SensorNoiseConfig(white_noise_ue=0.0, curvature_noise_ue_per_inv_m=0.0)


def closed_form(
    layout: FiberLayout, kappa: float, phi: float, tau: float, eps_a: float
) -> np.ndarray:
    """Gauge-averaged helix strain of a constant state (µε), written out independently."""
    theta = layout.start_angle_rad + 2 * math.pi * layout.axial_positions_mm / 30.0
    w = GAUGE_WIDTH_RAD
    mean_cos = (np.sin(theta - phi + w / 2) - np.sin(theta - phi - w / 2)) / w
    c2, s2 = math.cos(PSI) ** 2, math.sin(PSI) ** 2
    return (
        1e6
        * ETA
        * (
            c2 * (eps_a - kappa * R_T_M * mean_cos)
            + R_T_M * tau * math.sin(PSI) * math.cos(PSI)
            - NU * eps_a * s2
        )
    )


@pytest.mark.parametrize(
    ("kappa", "phi", "tau", "eps_a"),
    [
        (KAPPA_MAX, 0.0, 0.0, 0.0),
        (KAPPA_MAX, math.pi / 2, 0.0, 0.0),
        (90.0, -2.0, 0.0, 0.0),
        (30.0, 3.0, 0.0, 0.0),
        (0.0, 0.0, 8.0, 0.0),  # pure twist
        (0.0, 0.0, 0.0, 0.02),  # pure axial strain
        (60.0, 1.0, -4.0, 0.005),
    ],
)
def test_noise_off_nominal_matches_closed_form(
    kappa: float, phi: float, tau: float, eps_a: float
) -> None:
    sensor = FBGSensor(noise=SensorNoiseConfig.off())
    rng = np.random.default_rng(0)
    sensor.reset(rng)
    profile = CurvatureProfile.constant(120.0, kappa, phi, tau, eps_a)
    measured = sensor.measure(profile, 0.05, rng)
    assert measured.shape == (40,) and measured.dtype == np.float64
    np.testing.assert_allclose(
        measured, closed_form(sensor.layout, kappa, phi, tau, eps_a), rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(sensor.ideal(profile), measured, rtol=0, atol=0)


def test_default_sensor_reads_a_few_thousand_microstrain_at_max_bend() -> None:
    sensor = FBGSensor()
    rng = np.random.default_rng(1)
    sensor.reset(rng)
    strains = sensor.measure(CurvatureProfile.constant(120.0, KAPPA_MAX, 0.0), 0.05, rng)
    assert 4000.0 < np.max(np.abs(strains)) < 4700.0  # well inside the ~1 % fiber limit
    assert sensor.nominal_calibration.poisson_ratio == pytest.approx(0.49)
    np.testing.assert_allclose(sensor.nominal_calibration.transfer, 0.02)


def test_temperature_shifts_all_samples_equally() -> None:
    sensor = FBGSensor(noise=QUIET_WITH_TEMPERATURE)
    rng = np.random.default_rng(5)
    profile = CurvatureProfile.constant(120.0, 70.0, 0.5, 2.0)
    sensor.reset(rng)
    ideal = sensor.ideal(profile)
    shifts = []
    for _ in range(20):
        residual = sensor.measure(profile, 0.1, rng) - ideal
        assert np.ptp(residual) < 1e-9
        assert residual[0] == pytest.approx(sensor.temperature_c * 13.0 / 1.2, abs=1e-9)
        shifts.append(residual[0])
    assert abs(shifts[0]) > 1e-3  # an offset was drawn
    assert np.ptp(shifts) > 1e-3  # and it drifts


def test_temperature_offset_spread_over_episodes() -> None:
    sensor = FBGSensor(noise=QUIET_WITH_TEMPERATURE)
    rng = np.random.default_rng(9)
    profile = CurvatureProfile.constant(120.0)
    offsets = []
    for _ in range(2000):
        sensor.reset(rng)
        offsets.append(sensor.measure(profile, 0.0, rng)[0])
    # 1 °C std x 10.83 µε/°C.
    assert np.std(offsets) == pytest.approx(13.0 / 1.2, rel=0.1)


def test_same_seed_same_strains_different_seed_differs() -> None:
    profile = CurvatureProfile.constant(120.0, 100.0, 1.0)

    def run(seed: int) -> np.ndarray:
        sensor = FBGSensor(
            randomize_calibration=True, noise=SensorNoiseConfig(dropout_probability=0.1)
        )
        rng = np.random.default_rng(seed)
        sensor.reset(rng)
        return np.stack([sensor.measure(profile, 0.05, rng) for _ in range(5)])

    a, b, c = run(42), run(42), run(43)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(np.nan_to_num(a), np.nan_to_num(c))


def test_library_never_touches_the_global_rng() -> None:
    # The legacy global generator is what careless code would draw from; it must stay untouched.
    np.random.seed(0)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    sensor = FBGSensor(randomize_calibration=True)
    rng = np.random.default_rng(3)
    sensor.reset(rng)
    sensor.measure(CurvatureProfile.constant(120.0, 50.0), 0.05, rng)
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_randomized_devices_spread_as_configured() -> None:
    sensor = FBGSensor(
        noise=SensorNoiseConfig.off(),
        randomize_calibration=True,
        transfer_std_rel=0.1,
        angle_std_rad=math.radians(4.0),
    )
    rng = np.random.default_rng(21)
    transfers, angles = [], []
    for _ in range(200):
        sensor.reset(rng)
        transfers.append(sensor.calibration.transfer)
        angles.append(sensor.calibration.angle_offset_rad)
    transfers, angles = np.array(transfers), np.array(angles)
    assert transfers.mean() == pytest.approx(0.02, rel=0.01)
    assert (transfers / 0.02 - 1).std() == pytest.approx(0.1, rel=0.1)
    assert angles.std() == pytest.approx(math.radians(4.0), rel=0.1)
    # The nominal calibration an estimator sees stays the design one.
    np.testing.assert_array_equal(sensor.nominal_calibration.angle_offset_rad, 0.0)
    # The device changes the strains away from the nominal closed form.
    profile = CurvatureProfile.constant(120.0, KAPPA_MAX, 0.0)
    error = sensor.ideal(profile) - closed_form(sensor.layout, KAPPA_MAX, 0.0, 0.0, 0.0)
    assert np.max(np.abs(error)) > 100.0


def test_fixed_device_by_seed() -> None:
    a, b, c = FBGSensor.for_device(7), FBGSensor.for_device(7), FBGSensor.for_device(8)
    np.testing.assert_array_equal(a.calibration.transfer, b.calibration.transfer)
    assert not np.allclose(a.calibration.transfer, c.calibration.transfer)
    rng = np.random.default_rng(0)
    a.reset(rng)  # a fixed device is not redrawn at reset
    np.testing.assert_array_equal(a.calibration.transfer, b.calibration.transfer)
    device = Calibration.from_device_seed(FiberLayout(), 7)
    np.testing.assert_array_equal(device.angle_offset_rad, a.calibration.angle_offset_rad)
    data = device.to_dict()
    np.testing.assert_array_equal(Calibration.from_dict(data).transfer, device.transfer)


def test_dropout_gives_nan_at_the_expected_rate() -> None:
    sensor = FBGSensor(noise=SensorNoiseConfig(dropout_probability=0.3))
    rng = np.random.default_rng(17)
    profile = CurvatureProfile.constant(120.0, 40.0)
    dead_counts = []
    for _ in range(300):
        sensor.reset(rng)
        first = sensor.measure(profile, 0.05, rng)
        second = sensor.measure(profile, 0.05, rng)
        dead = sensor.dead_gratings
        np.testing.assert_array_equal(np.isnan(first), dead)
        np.testing.assert_array_equal(np.isnan(second), dead)  # dead for the whole episode
        assert np.all(np.isfinite(first[~dead]))
        dead_counts.append(dead.sum())
    assert np.sum(dead_counts) / (300 * 40) == pytest.approx(0.3, rel=0.1)
    assert np.all(np.isnan(sensor.wavelength_shift_pm(first)) == np.isnan(first))


def test_no_dropout_by_default() -> None:
    sensor = FBGSensor()
    rng = np.random.default_rng(0)
    for _ in range(50):
        sensor.reset(rng)
        assert np.all(np.isfinite(sensor.measure(CurvatureProfile.constant(120.0), 0.05, rng)))


def test_wavelength_output() -> None:
    sensor = FBGSensor(noise=SensorNoiseConfig.off())
    strains = sensor.ideal(CurvatureProfile.constant(120.0, 100.0, 0.2))
    np.testing.assert_allclose(sensor.wavelength_shift_pm(strains), 1.209 * strains, rtol=1e-12)
    np.testing.assert_allclose(
        sensor.wavelength_shift_pm(strains[None]), 1.209 * strains[None], rtol=1e-12
    )
    with pytest.raises(ValueError, match=r"\(\.\.\., 40\)"):
        sensor.wavelength_shift_pm(strains[:39])


def test_bad_inputs_raise() -> None:
    sensor = FBGSensor()
    rng = np.random.default_rng(0)
    profile = CurvatureProfile.constant(120.0)
    with pytest.raises(RuntimeError, match="reset"):
        sensor.measure(profile, 0.05, rng)
    sensor.reset(rng)
    with pytest.raises(ValueError, match="CurvatureProfile"):
        sensor.measure(np.zeros(40), 0.05, rng)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dt_s"):
        sensor.measure(profile, float("nan"), rng)
    with pytest.raises(ValueError, match="dt_s"):
        sensor.measure(profile, -0.01, rng)
    with pytest.raises(ValueError, match="Generator"):
        sensor.measure(profile, 0.05, 3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Generator"):
        sensor.reset(np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_samples"):
        FBGSensor(calibration=Calibration.nominal(FiberLayout(num_samples=20)))
    with pytest.raises(ValueError, match="transfer_std_rel"):
        FBGSensor(transfer_std_rel=-0.1)
    with pytest.raises(ValueError, match="photoelastic"):
        FBGSensor(photoelastic=1.5)
    with pytest.raises(ValueError, match="transfer"):
        Calibration(np.array([0.02, -0.01, 0.02]), np.zeros(3))
    with pytest.raises(ValueError, match="angle_offset_rad"):
        Calibration(np.full(3, 0.02), np.full(3, np.inf))
    with pytest.raises(ValueError, match="poisson_ratio"):
        Calibration(np.full(3, 0.02), np.zeros(3), poisson_ratio=0.7)
    with pytest.raises(ValueError, match=r"\(M,\)"):
        Calibration(np.full((3, 2), 0.02), np.zeros(3))
    # A profile with non-finite values cannot even be built.
    with pytest.raises(ValueError, match="finite"):
        CurvatureProfile.constant(120.0, float("nan"))


def test_in_situ_routine_at_reset_makes_the_device_read_as_the_nominal_one() -> None:
    """``FBGSensor(in_situ=...)``: every reset fits the new device, and measure returns what the
    nominal device would read (exactly, for a constant bend without noise); ``ideal`` stays the
    device's own strains. Without the option nothing changes."""
    from fbg_env.sensing.in_situ_calibration import CalibrationFixture

    plain = FBGSensor(noise=SensorNoiseConfig.off(), randomize_calibration=True)
    sensor = FBGSensor(
        noise=SensorNoiseConfig.off(), randomize_calibration=True, in_situ=CalibrationFixture()
    )
    assert sensor.in_situ_calibration is None
    bend = CurvatureProfile.uniform(sensor.layout.tube_length_mm, np.array([25.0, -40.0]))
    wanted = sensor.model.strains(bend, sensor.nominal_calibration)
    fits = []
    for seed in (0, 1):
        plain.reset(np.random.default_rng(seed))
        sensor.reset(np.random.default_rng(seed))
        fits.append(sensor.in_situ_calibration)
        np.testing.assert_array_equal(sensor.calibration.transfer, plain.calibration.transfer)
        raw = plain.measure(bend, 0.05, np.random.default_rng(0))
        assert np.abs(raw - wanted).mean() > 5.0
        np.testing.assert_array_equal(sensor.ideal(bend), raw)
        np.testing.assert_allclose(
            sensor.measure(bend, 0.05, np.random.default_rng(0)), wanted, rtol=0, atol=1e-8
        )
    assert fits[0] is not fits[1]  # a new device, a new fit
    with pytest.raises(ValueError, match="in_situ must be a CalibrationFixture"):
        FBGSensor(in_situ=True)
    # the routine leaves the episode as it would be without it: the generator's stream and the
    # temperature (noise on)
    noisy = FBGSensor(randomize_calibration=True, in_situ=CalibrationFixture())
    quiet = FBGSensor(randomize_calibration=True)
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    noisy.reset(a)
    quiet.reset(b)
    assert noisy.temperature_c == quiet.temperature_c != 0.0
    assert a.random() == b.random()
