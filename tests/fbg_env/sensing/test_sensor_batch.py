"""SensorBatch: N sensors measured in one call, each row its own sensor's measure to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_batch import SensorBatch
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import CurvatureProfile


def _profile(rng: np.random.Generator, knots: np.ndarray) -> CurvatureProfile:
    """A bent, twisted and stretched tube on the given knots (mm)."""
    n = knots.shape[0]
    return CurvatureProfile(
        arc_mm=knots,
        curvature_vector_per_m=rng.normal(0.0, 40.0, (n, 2)),
        twist_rate_rad_per_m=rng.normal(0.0, 2.0, n),
        axial_strain=rng.normal(0.0, 1e-4, n),
    )


def _sensors(
    noise: SensorNoiseConfig, count: int, in_situ: CalibrationFixture | None = None
) -> list[FBGSensor]:
    return [
        FBGSensor(noise=noise, randomize_calibration=True, in_situ=in_situ) for _ in range(count)
    ]


@pytest.mark.parametrize(
    ("noise", "in_situ"),
    [
        (SensorNoiseConfig(dropout_probability=0.2), None),  # noise, temperature, dead gratings
        (SensorNoiseConfig(temperature_enabled=False), None),
        (SensorNoiseConfig.off(), None),
        (SensorNoiseConfig(dropout_probability=0.2), CalibrationFixture()),
        (SensorNoiseConfig.off(), CalibrationFixture()),
    ],
)
def test_each_row_is_its_sensors_own_measurement_bit_for_bit(
    noise: SensorNoiseConfig, in_situ: CalibrationFixture | None
) -> None:
    """Four devices (each drawn at reset), through new devices at a second reset, for all rows
    and for a subset in another order: the same strains, NaN included, and the same draws
    left in each generator as measuring one sensor at a time; with the in-situ routine too."""
    knots = np.linspace(0.0, 120.0, 24)
    alone, together = _sensors(noise, 4, in_situ), _sensors(noise, 4, in_situ)
    batch = SensorBatch(together)
    rng = np.random.default_rng(3)
    for episode in range(2):
        gens_alone = [np.random.default_rng(10 * episode + k) for k in range(4)]
        gens_together = [np.random.default_rng(10 * episode + k) for k in range(4)]
        for sensor, gen in zip(alone, gens_alone, strict=True):
            sensor.reset(gen)
        for sensor, gen in zip(together, gens_together, strict=True):
            sensor.reset(gen)
        for rows in ([0, 1, 2, 3], [2, 0], [3, 1, 0, 2]):
            profiles = [_profile(rng, knots) for _ in rows]
            got = batch.measure(rows, profiles, 0.05, [gens_together[i] for i in rows])
            for k, i in enumerate(rows):
                expected = alone[i].measure(profiles[k], 0.05, gens_alone[i])
                np.testing.assert_array_equal(got[k], expected)
                assert got[k].tobytes() == expected.tobytes()  # -0.0 and NaN too
        for a, b in zip(gens_alone, gens_together, strict=True):
            assert a.random() == b.random()  # the same number of draws
    if noise.dropout_probability > 0:
        assert any(sensor.dead_gratings.any() for sensor in together)
    assert all(
        (sensor.in_situ_calibration is not None) == (in_situ is not None) for sensor in together
    )


def test_bad_batches_and_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="at least one"):
        SensorBatch([])
    with pytest.raises(TypeError, match="FBGSensors"):
        SensorBatch([FBGSensor(), "sensor"])
    with pytest.raises(ValueError, match="same layout"):
        SensorBatch([FBGSensor(), FBGSensor(layout=FiberLayout(num_samples=20))])
    with pytest.raises(ValueError, match="same layout"):
        SensorBatch([FBGSensor(), FBGSensor(noise=SensorNoiseConfig.off())])
    batch = SensorBatch([FBGSensor(), FBGSensor()])
    profile = _profile(np.random.default_rng(0), np.linspace(0.0, 120.0, 8))
    gen = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="reset"):
        batch.measure([0], [profile], 0.05, [gen])
    for sensor in batch.sensors:
        sensor.reset(gen)
    with pytest.raises(ValueError, match="1 rows, 2 profiles"):
        batch.measure([0], [profile, profile], 0.05, [gen])
    with pytest.raises(ValueError, match="dt_s must be finite"):
        batch.measure([0], [profile], -1.0, [gen])
    with pytest.raises(ValueError, match="dt_s must be a number"):
        batch.measure([0], [profile], "0.05", [gen])
    with pytest.raises(ValueError, match=r"np\.random\.Generator"):
        batch.measure([0], [profile], 0.05, [3])
