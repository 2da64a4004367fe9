"""The helically wrapped single-core FBG sensor: ground-truth strain state in, M strains out.

:class:`FBGSensor` composes the fiber layout (:mod:`fbg_env.sensing.fiber_layout`), the helix
strain model (:mod:`fbg_env.sensing.strain_model`), one device calibration
(:mod:`fbg_env.sensing.calibration`) and the measurement errors
(:mod:`fbg_env.sensing.sensor_noise`).

Device calibration, three ways:

* ``FBGSensor()`` -- the ideal device: the nominal calibration (the estimators' assumption).
* ``FBGSensor(calibration=Calibration.from_device_seed(layout, 7))`` or
  ``FBGSensor.for_device(7)`` -- one fixed manufactured device, the same in every episode.
* ``FBGSensor(randomize_calibration=True)`` -- a new device drawn at every :meth:`FBGSensor.reset`
  from the episode generator (domain randomisation / many-device data sets).

In-situ calibration (``in_situ=CalibrationFixture()``,
:mod:`fbg_env.sensing.in_situ_calibration`): at every :meth:`reset` the sensor runs the routine
on its device (a few known bends before use) and from then on :meth:`measure` returns the
strains as the nominal device would have read them (:attr:`FBGSensor.in_situ_calibration`).

Randomness: every draw comes from the ``np.random.Generator`` passed to :meth:`reset` and
:meth:`measure`. At reset the order is: device calibration (if randomised), temperature offset (if
temperature errors are active), dead gratings (if dropout_probability > 0); the in-situ routine
(if enabled) reads from a child generator (``rng.spawn``), leaving the episode's stream and
temperature as they would be without it. Per measurement: the temperature step, then the noise.
"""

from __future__ import annotations

import math

import numpy as np

from fbg_env.sensing.calibration import (
    DEFAULT_ANGLE_STD_RAD,
    DEFAULT_TRANSFER_STD_REL,
    NOMINAL_TRANSFER,
    SILICONE_POISSON_RATIO,
    Calibration,
    check_spread,
)
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.in_situ_calibration import (
    CalibrationFixture,
    InSituCalibration,
    calibrate_in_situ,
)
from fbg_env.sensing.sensor_noise import SensorNoiseConfig, TemperatureDrift
from fbg_env.sensing.strain_model import HelixStrainModel
from fbg_env.sensing.wavelength import (
    DEFAULT_BRAGG_WAVELENGTH_NM,
    DEFAULT_PHOTOELASTIC,
    strain_to_wavelength_shift_pm,
)
from fbg_env.sim.ground_truth import CurvatureProfile


def _check_rng(rng: object, where: str) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"{where}: rng must be a np.random.Generator, got {type(rng).__name__}")
    return rng


def _checked_dt(dt_s: object, where: str) -> float:
    """``dt_s`` (the time since the previous measurement, s) as a float, else a ValueError
    naming ``where``: a number, finite and >= 0."""
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float, np.number)):
        raise ValueError(f"{where}: dt_s must be a number of seconds, got {dt_s!r}")
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"{where}: dt_s must be finite and >= 0, got {dt}")
    return dt


class FBGSensor:
    """M strains (µε) of the helical FBG fiber, with noise, temperature and device errors.

    Args:
        layout: fiber geometry; default :class:`FiberLayout()` (40 samples on a 120 mm tube).
        noise: error sources; default :class:`SensorNoiseConfig()`; ``SensorNoiseConfig.off()``
            for ideal strains.
        calibration: the device; None = the nominal calibration. Ignored once ``reset`` draws a
            new device when ``randomize_calibration`` is set.
        gauge_points: quadrature points per gauge for the gauge average (>= 1).
        randomize_calibration: draw a new device calibration at every :meth:`reset`.
        transfer_std_rel: relative per-grating std of the strain transfer for drawn devices.
        angle_std_rad: per-grating std of the angle error for drawn devices, rad.
        nominal_transfer: design strain transfer eta (dimensionless) of the nominal calibration.
        poisson_ratio: Poisson ratio of the tube (silicone ~0.49) for the nominal/drawn devices.
        bragg_wavelength_nm: Bragg wavelength for :meth:`wavelength_shift_pm`, nm.
        photoelastic: photo-elastic coefficient p_e for :meth:`wavelength_shift_pm`.
        in_situ: the in-situ calibration routine's fixture, run at every :meth:`reset`; None
            (default): none, the strains as the device reads them.
    """

    def __init__(
        self,
        layout: FiberLayout | None = None,
        noise: SensorNoiseConfig | None = None,
        calibration: Calibration | None = None,
        gauge_points: int = 5,
        *,
        randomize_calibration: bool = False,
        transfer_std_rel: float = DEFAULT_TRANSFER_STD_REL,
        angle_std_rad: float = DEFAULT_ANGLE_STD_RAD,
        nominal_transfer: float = NOMINAL_TRANSFER,
        poisson_ratio: float = SILICONE_POISSON_RATIO,
        bragg_wavelength_nm: float = DEFAULT_BRAGG_WAVELENGTH_NM,
        photoelastic: float = DEFAULT_PHOTOELASTIC,
        in_situ: CalibrationFixture | None = None,
    ) -> None:
        layout = FiberLayout() if layout is None else layout
        noise = SensorNoiseConfig() if noise is None else noise
        if not isinstance(layout, FiberLayout):
            raise ValueError(f"FBGSensor: layout must be a FiberLayout, got {layout!r}")
        if not isinstance(noise, SensorNoiseConfig):
            raise ValueError(f"FBGSensor: noise must be a SensorNoiseConfig, got {noise!r}")
        self._layout = layout
        self._noise = noise
        self._model = HelixStrainModel(layout, gauge_points)
        self._nominal = Calibration.nominal(layout, nominal_transfer, poisson_ratio)
        if calibration is None:
            calibration = self._nominal
        elif not isinstance(calibration, Calibration):
            raise ValueError(f"FBGSensor: calibration must be a Calibration, got {calibration!r}")
        calibration.check_layout(layout)
        self._calibration = calibration
        self.randomize_calibration = bool(randomize_calibration)
        self.transfer_std_rel = float(transfer_std_rel)
        self.angle_std_rad = float(angle_std_rad)
        check_spread(self.transfer_std_rel, self.angle_std_rad)
        # Validates both values (raises ValueError) and fixes the wavelength conversion.
        strain_to_wavelength_shift_pm(0.0, bragg_wavelength_nm, photoelastic)
        self.bragg_wavelength_nm = float(bragg_wavelength_nm)
        self.photoelastic = float(photoelastic)
        self._temperature = TemperatureDrift.from_config(noise)
        self._dead = np.zeros(layout.num_samples, dtype=bool)
        self._any_dead = False
        self._apparent_ue_per_c = noise.apparent_strain_ue_per_c
        self._was_reset = False
        if in_situ is not None and not isinstance(in_situ, CalibrationFixture):
            raise ValueError(f"FBGSensor: in_situ must be a CalibrationFixture, got {in_situ!r}")
        self.in_situ = in_situ
        self._in_situ: InSituCalibration | None = None

    @classmethod
    def for_device(
        cls,
        device_seed: int,
        layout: FiberLayout | None = None,
        noise: SensorNoiseConfig | None = None,
        gauge_points: int = 5,
        transfer_std_rel: float = DEFAULT_TRANSFER_STD_REL,
        angle_std_rad: float = DEFAULT_ANGLE_STD_RAD,
    ) -> FBGSensor:
        """A sensor with the fixed device calibration identified by ``device_seed``."""
        layout = FiberLayout() if layout is None else layout
        calibration = Calibration.from_device_seed(
            layout, device_seed, transfer_std_rel, angle_std_rad
        )
        return cls(layout, noise, calibration, gauge_points)

    # ------------------------------------------------------------------ properties
    @property
    def layout(self) -> FiberLayout:
        return self._layout

    @property
    def noise(self) -> SensorNoiseConfig:
        return self._noise

    @property
    def model(self) -> HelixStrainModel:
        """The ideal strain model (gauge points precomputed)."""
        return self._model

    @property
    def num_samples(self) -> int:
        """Number of strains M per measurement."""
        return self._layout.num_samples

    @property
    def calibration(self) -> Calibration:
        """The calibration of the device currently simulated (truth, not for estimators)."""
        return self._calibration

    @property
    def nominal_calibration(self) -> Calibration:
        """The design calibration: what an estimator may assume."""
        return self._nominal

    @property
    def temperature_c(self) -> float:
        """Current temperature deviation from the zeroing temperature, °C (0 when inactive)."""
        return self._temperature.temperature_c if self._noise.temperature_active else 0.0

    @property
    def temperature_strain_ue(self) -> float:
        """Current common-mode apparent strain from temperature, µε."""
        return self._apparent_ue_per_c * self.temperature_c

    @property
    def in_situ_calibration(self) -> InSituCalibration | None:
        """The current device's in-situ fit (None without the routine or before a reset)."""
        return self._in_situ

    @property
    def dead_gratings(self) -> np.ndarray:
        """(M,) bool, True where the grating reads NaN this episode."""
        return self._dead.copy()

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: draw the device (if randomised), temperature offset, dead gratings."""
        _check_rng(rng, "FBGSensor.reset")
        if self.randomize_calibration:
            self._calibration = Calibration.sample(
                self._layout,
                rng,
                self.transfer_std_rel,
                self.angle_std_rad,
                transfer=float(np.mean(self._nominal.transfer)),
                poisson_ratio=self._nominal.poisson_ratio,
            )
        if self._noise.temperature_active:
            self._temperature.reset(rng)
        p = self._noise.dropout_probability
        if self._noise.enabled and p > 0.0:
            self._dead = rng.random(self.num_samples) < p
        else:
            self._dead = np.zeros(self.num_samples, dtype=bool)
        self._any_dead = bool(self._dead.any())
        self._was_reset = True
        self._in_situ = None  # the routine reads the device as it is
        if self.in_situ is not None:
            self._in_situ = self._run_in_situ(rng)

    def _run_in_situ(self, rng: np.random.Generator) -> InSituCalibration:
        """The in-situ routine on the current device. Its readings draw from a child of ``rng``
        (``Generator.spawn``: the episode's own stream is not advanced, so the episode is the
        one it would be without the routine), and the temperature walk is put back where the
        reset left it (the routine runs before use, not during the episode)."""
        try:
            child = rng.spawn(1)[0]
        except (TypeError, ValueError) as error:
            raise ValueError(
                "FBGSensor: the in-situ routine needs a generator made from a seed "
                f"(np.random.default_rng(seed) or a gymnasium env's np_random): {error}"
            ) from error
        temperature = self._temperature.temperature_c
        fit = calibrate_in_situ(self, child, self.in_situ)
        self._temperature.restore(temperature)
        return fit

    def ideal(self, profile: CurvatureProfile) -> np.ndarray:
        """Noise-free gauge-averaged strains (M,) µε with the current device calibration."""
        return self._model.strains(profile, self._calibration)

    def measure(
        self, profile: CurvatureProfile, dt_s: float, rng: np.random.Generator
    ) -> np.ndarray:
        """One measurement (M,) float64 µε; NaN on dead gratings.

        Args:
            profile: the tube's true strain state.
            dt_s: time since the previous measurement (advances the temperature drift), s, >= 0.
            rng: source of the noise and drift draws.
        """
        if not self._was_reset:
            raise RuntimeError("FBGSensor.measure: call reset(rng) first")
        _check_rng(rng, "FBGSensor.measure")
        dt_s = _checked_dt(dt_s, "FBGSensor.measure")
        strains, kappa = self._model.evaluate(profile, self._calibration)
        noise = self._noise
        if noise.enabled:
            if noise.temperature_enabled:
                strains += self._apparent_ue_per_c * self._temperature.step(dt_s, rng)
            if noise.white_noise_ue > 0.0 or noise.curvature_noise_ue_per_inv_m > 0.0:
                std = np.hypot(noise.white_noise_ue, noise.curvature_noise_ue_per_inv_m * kappa)
                strains += std * rng.standard_normal(self.num_samples)
            if noise.dropout_probability > 0.0 and self._any_dead:
                strains[self._dead] = np.nan
        if self._in_situ is not None:
            return self._in_situ.correct(strains)
        return strains

    def wavelength_shift_pm(self, strains_ue: np.ndarray) -> np.ndarray:
        """Bragg wavelength shifts (pm) of strains (..., M) in µε (paper eq. 2); NaN stays NaN."""
        values = np.asarray(strains_ue, dtype=np.float64)
        if values.ndim < 1 or values.shape[-1] != self.num_samples:
            raise ValueError(
                f"FBGSensor.wavelength_shift_pm: expected strains of shape (..., "
                f"{self.num_samples}), got {values.shape}"
            )
        return strain_to_wavelength_shift_pm(values, self.bragg_wavelength_nm, self.photoelastic)
