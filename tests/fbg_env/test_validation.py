"""The shared bool check and the public entry points that use it."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.oracle import OracleEstimator
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.utils.validation import BoolArgumentError, checked_bool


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
