"""The shared bool and int checks and the public entry points that use them."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.oracle import OracleEstimator
from estimators.training.config import TrainConfig
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.utils.validation import (
    BoolArgumentError,
    IntArgumentError,
    checked_bool,
    checked_int,
)


def test_checked_bool_takes_bools_and_returns_python_bools() -> None:
    assert checked_bool(True, "flag") is True
    assert checked_bool(np.bool_(False), "flag") is False
    assert checked_bool(None, "flag", allow_none=True) is None


@pytest.mark.parametrize("value", [1, 0, "yes", 1.0, np.array([True]), None])
def test_checked_bool_rejects_what_is_not_a_bool(value) -> None:
    with pytest.raises(BoolArgumentError, match=r"flag must be a bool, got"):
        checked_bool(value, "flag")


def test_the_error_is_a_type_error_and_a_value_error() -> None:
    for kind in (TypeError, ValueError):
        with pytest.raises(kind, match="a bool or None"):
            checked_bool(1, "flag", allow_none=True)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: SensorNoiseConfig(enabled=1), "SensorNoiseConfig.enabled"),
        (lambda: SensorNoiseConfig(temperature_enabled="no"), "temperature_enabled"),
        (lambda: CalibrationFixture(compensate_temperature=0), "compensate_temperature"),
        (lambda: OracleEstimator(40, all_contacts=1), "all_contacts"),
    ],
)
def test_entry_points_name_the_flag(make, name: str) -> None:
    with pytest.raises(BoolArgumentError, match=name):
        make()


def test_numpy_bools_are_stored_as_python_bools() -> None:
    config = SensorNoiseConfig(enabled=np.bool_(True))
    assert config.enabled is True
    assert OracleEstimator(40, all_contacts=np.bool_(True)).all_contacts is True
    fixture = CalibrationFixture(compensate_temperature=np.bool_(False))
    assert fixture.compensate_temperature is False


def test_checked_int_takes_integers_in_range_and_returns_python_ints() -> None:
    assert checked_int(3, "n", minimum=3) == 3
    value = checked_int(np.int64(7), "n", minimum=0)
    assert value == 7 and type(value) is int
    assert checked_int(-5, "n") == -5  # no minimum: any int
    assert checked_int(None, "n", minimum=1, allow_none=True) is None


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        (True, {}, "n must be an int, got True"),
        (2.0, {"minimum": 1}, "n must be an int >= 1, got 2.0"),
        ("4", {"minimum": 1}, "n must be an int >= 1, got '4'"),
        (0, {"minimum": 1}, "n must be an int >= 1, got 0"),
        (None, {"minimum": 0}, "n must be an int >= 0, got None"),
        (-1, {"minimum": 0, "allow_none": True}, "n must be an int >= 0 or None, got -1"),
    ],
)
def test_checked_int_names_the_range_it_expected(value, kwargs, message: str) -> None:
    with pytest.raises(IntArgumentError) as error:
        checked_int(value, "n", **kwargs)
    assert str(error.value) == message
    assert isinstance(error.value, TypeError) and isinstance(error.value, ValueError)


def test_entry_points_store_numpy_integers_as_ints() -> None:
    config = TrainConfig(seed=np.int64(4), batch_size=np.int32(64))
    assert type(config.seed) is int and type(config.batch_size) is int
    assert type(CalibrationFixture(repeats=np.int64(3)).repeats) is int
    assert type(FiberLayout(num_samples=np.int64(12)).num_samples) is int
    from fbg_env.envs.observation import ObservationScales

    scales = ObservationScales(curvature_bins=np.int64(4), force_profile_bins=np.int32(2))
    assert type(scales.curvature_bins) is int and type(scales.force_profile_bins) is int
    with pytest.raises(IntArgumentError, match=r"TrainConfig\.seed must be an int >= 0"):
        TrainConfig(seed=-1)
    with pytest.raises(IntArgumentError, match=r"FiberLayout\.num_samples must be an int >= 3"):
        FiberLayout(num_samples=2)
