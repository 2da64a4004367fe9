"""Measurement errors of the OFDR-interrogated FBG fiber: noise, temperature, dead gratings.

Per sample s, the measured strain is ``ideal_s + eps_T + n_s`` (or NaN if grating s is dead):

* ``n_s ~ N(0, sigma_s^2)`` with ``sigma_s^2 = white_noise_ue^2 +
  (curvature_noise_ue_per_inv_m * |kappa_s|)^2``: the interrogator's white noise plus spectral
  distortion of the reflected peak under large bends (the paper's noisier strains at large
  deflection), independent between samples and steps. ``|kappa_s|`` is the local curvature at
  the sample (1/m): the magnitude of the gauge-averaged curvature vector.
* ``eps_T = (temperature_sensitivity_pm_per_c / strain_sensitivity_pm_per_ue) * dT``: temperature as
  an apparent strain, the same on every grating (common mode). ``dT`` (°C, relative to the
  temperature at which the sensor was zeroed) starts each episode at a draw of
  N(0, temperature_offset_std_c^2) and then random-walks with std
  ``temperature_drift_std_c_per_sqrt_s * sqrt(dt)`` per step of ``dt`` seconds.
* Dropout: at reset each grating dies independently with ``dropout_probability`` and then reads NaN
  for the whole episode (a broken or faded grating, a fault-injection option).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from fbg_env.utils.validation import checked_bool

_NON_NEGATIVE = (
    "white_noise_ue",
    "curvature_noise_ue_per_inv_m",
    "temperature_offset_std_c",
    "temperature_drift_std_c_per_sqrt_s",
)
_POSITIVE = ("temperature_sensitivity_pm_per_c", "strain_sensitivity_pm_per_ue")


@dataclass(frozen=True)
class SensorNoiseConfig:
    """Switchable error sources of the strain measurement (see module docstring).

    Attributes:
        enabled: master switch; False gives the ideal strains (no noise, temperature or dropout).
        white_noise_ue: std of white noise per sample and step, µε. Default 2 µε: OFDR strain
            resolution is about ±1.6 µε over a 1.5 mm gauge.
        curvature_noise_ue_per_inv_m: growth of the noise std with local curvature, µε per 1/m.
            Default 0.05: at kappa_max = 133 1/m it adds ~6.7 µε (spectral distortion of the peak
            when the grating is bent tightly).
        temperature_enabled: switch for the temperature (common-mode) error.
        temperature_offset_std_c: std of the episode's initial temperature offset from the zeroing
            temperature, °C. Default 1 °C: the sensor is zeroed in situ, irrigation fluid then
            changes the tube temperature by about a degree.
        temperature_drift_std_c_per_sqrt_s: random-walk intensity of the temperature, °C/sqrt(s).
            Default 0.02 °C/sqrt(s): ~0.15 °C (~1.7 µε) over a minute, a slow drift.
        temperature_sensitivity_pm_per_c: Bragg shift per °C, pm/°C. Default 13 pm/°C: bare silica
            fiber at 1550 nm (thermo-optic + expansion; bonding to silicone would raise it).
        strain_sensitivity_pm_per_ue: Bragg shift per µε, pm/µε. Default 1.2 pm/µε, i.e.
            lambda (1 - p_e) = 1550 nm * 0.78 (paper eq. 2). Apparent strain: 13 / 1.2 ~ 10.8 µε/°C.
        dropout_probability: probability that a grating is dead for an episode (drawn at reset;
            NaN output), in [0, 1]. Default 0.
    """

    enabled: bool = True
    white_noise_ue: float = 2.0
    curvature_noise_ue_per_inv_m: float = 0.05
    temperature_enabled: bool = True
    temperature_offset_std_c: float = 1.0
    temperature_drift_std_c_per_sqrt_s: float = 0.02
    temperature_sensitivity_pm_per_c: float = 13.0
    strain_sensitivity_pm_per_ue: float = 1.2
    dropout_probability: float = 0.0

    def __post_init__(self) -> None:
        for name in ("enabled", "temperature_enabled"):
            flag = checked_bool(getattr(self, name), f"SensorNoiseConfig.{name}")
            object.__setattr__(self, name, flag)
        for name in (*_NON_NEGATIVE, *_POSITIVE, "dropout_probability"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"SensorNoiseConfig.{name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"SensorNoiseConfig.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"SensorNoiseConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        for name in _POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"SensorNoiseConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_probability <= 1.0:
            raise ValueError(
                f"SensorNoiseConfig.dropout_probability must lie in [0, 1], got "
                f"{self.dropout_probability}"
            )

    @classmethod
    def off(cls) -> SensorNoiseConfig:
        """No error source at all: the sensor returns ideal strains."""
        return cls(enabled=False, temperature_enabled=False)

    @property
    def apparent_strain_ue_per_c(self) -> float:
        """Apparent strain of a 1 °C temperature change, µε/°C."""
        return self.temperature_sensitivity_pm_per_c / self.strain_sensitivity_pm_per_ue

    @property
    def temperature_active(self) -> bool:
        """True when temperature errors are applied."""
        return self.enabled and self.temperature_enabled

    def noise_std_ue(self, curvature_per_m: np.ndarray) -> np.ndarray:
        """Std of the random noise (µε) at local curvature ``|kappa|`` (1/m), any shape."""
        kappa = np.abs(np.asarray(curvature_per_m, dtype=np.float64))
        return np.hypot(self.white_noise_ue, self.curvature_noise_ue_per_inv_m * kappa)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict of the fields."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorNoiseConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError, missing keys take defaults."""
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"SensorNoiseConfig.from_dict: unknown keys {unknown}")
        return cls(**data)


class TemperatureDrift:
    """Temperature deviation dT (°C) from the zeroing temperature: offset at reset, then a walk.

    Args:
        offset_std_c: std of the offset drawn at :meth:`reset`, °C.
        drift_std_c_per_sqrt_s: random-walk intensity, °C/sqrt(s).
    """

    def __init__(self, offset_std_c: float, drift_std_c_per_sqrt_s: float) -> None:
        for name, value in (
            ("offset_std_c", offset_std_c),
            ("drift_std_c_per_sqrt_s", drift_std_c_per_sqrt_s),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TemperatureDrift.{name} must be finite and >= 0, got {value}")
        self.offset_std_c = float(offset_std_c)
        self.drift_std_c_per_sqrt_s = float(drift_std_c_per_sqrt_s)
        self._temperature_c = 0.0

    @classmethod
    def from_config(cls, config: SensorNoiseConfig) -> TemperatureDrift:
        return cls(config.temperature_offset_std_c, config.temperature_drift_std_c_per_sqrt_s)

    @property
    def temperature_c(self) -> float:
        """Current deviation from the zeroing temperature, °C."""
        return self._temperature_c

    def restore(self, temperature_c: float) -> None:
        """Put the walk back at ``temperature_c`` (°C), e.g. after a calibration routine that
        ran outside the episode (:meth:`FBGSensor.reset
        <fbg_env.sensing.sensor.FBGSensor.reset>` with ``in_situ``)."""
        if not math.isfinite(temperature_c):
            raise ValueError(f"TemperatureDrift.restore: expected a finite °C, got {temperature_c}")
        self._temperature_c = float(temperature_c)

    def reset(self, rng: np.random.Generator) -> float:
        """Draw the episode's initial offset (one normal draw); returns it, °C."""
        self._temperature_c = self.offset_std_c * float(rng.standard_normal())
        return self._temperature_c

    def step(self, dt_s: float, rng: np.random.Generator) -> float:
        """Advance the walk by ``dt_s`` seconds (one normal draw if dt_s > 0); returns dT, °C."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"TemperatureDrift.step: dt_s must be finite and >= 0, got {dt_s}")
        if dt_s > 0.0:
            scale = self.drift_std_c_per_sqrt_s * math.sqrt(dt_s)
            self._temperature_c += scale * float(rng.standard_normal())
        return self._temperature_c
