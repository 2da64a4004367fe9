"""Paper eq. 2: strain <-> Bragg wavelength shift."""

from __future__ import annotations

import numpy as np
import pytest

from fbg_env.sensing.wavelength import strain_to_wavelength_shift_pm, wavelength_shift_to_strain_ue


def test_known_sensitivity_at_1550_nm() -> None:
    # lambda (1 - p_e) = 1550 nm * 0.78 = 1209 nm -> 1.209 pm per microstrain.
    assert float(strain_to_wavelength_shift_pm(1000.0)) == pytest.approx(1209.0, rel=1e-12)
    assert float(wavelength_shift_to_strain_ue(1.209)) == pytest.approx(1.0, rel=1e-12)
    # At 1310 nm with p_e = 0.2: 1.048 pm/µε.
    shift = strain_to_wavelength_shift_pm(1.0, bragg_wavelength_nm=1310.0, photoelastic=0.2)
    assert float(shift) == pytest.approx(1.048, rel=1e-12)


def test_round_trip_is_exact_to_rounding() -> None:
    rng = np.random.default_rng(0)
    strains = rng.normal(0, 3000, size=(5, 40))
    back = wavelength_shift_to_strain_ue(
        strain_to_wavelength_shift_pm(strains, 1545.0, 0.21), 1545.0, 0.21
    )
    assert back.shape == strains.shape
    np.testing.assert_allclose(back, strains, rtol=1e-14, atol=1e-12)
    shifts = rng.normal(0, 3000, size=7)
    np.testing.assert_allclose(
        strain_to_wavelength_shift_pm(wavelength_shift_to_strain_ue(shifts)), shifts, rtol=1e-14
    )


def test_nan_passes_through() -> None:
    out = strain_to_wavelength_shift_pm(np.array([1.0, np.nan]))
    assert np.isfinite(out[0]) and np.isnan(out[1])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"bragg_wavelength_nm": 0.0}, "bragg_wavelength_nm"),
        ({"bragg_wavelength_nm": float("nan")}, "bragg_wavelength_nm"),
        ({"photoelastic": 1.0}, "photoelastic"),
        ({"photoelastic": -0.1}, "photoelastic"),
    ],
)
def test_bad_parameters_raise(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        strain_to_wavelength_shift_pm(1.0, **kwargs)
    with pytest.raises(ValueError, match=name):
        wavelength_shift_to_strain_ue(1.0, **kwargs)
