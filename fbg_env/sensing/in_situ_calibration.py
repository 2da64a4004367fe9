"""In-situ calibration of one device: a few known bends before use, then strains as the nominal
device would have measured them.

Each grating's strain transfer and angle (:mod:`fbg_env.sensing.calibration`) differ from the
design by a few per cent and degrees. Under a bend that is constant over a grating, its strain
is linear in the curvature vector (c_x, c_y) (1/m, material frame;
:mod:`fbg_env.sensing.strain_model`)::

    m_s = -(P_s c_x + Q_s c_y) + b_s + noise,

where (P_s, Q_s) (µε per 1/m) hold the device's transfer and angle and b_s the common-mode and
axial terms. The routine lays the tube in a rigid groove of known constant curvature (a
:class:`CalibrationFixture`: one straight pose and ``directions`` poses rolled evenly about the
tube's axis), averages ``repeats`` readings per pose, and fits (P_s, Q_s, b_s) per grating by
least squares. Because every pose bends the whole tube, every grating is calibrated, not only the
bending section's.

The correction then maps a measurement to the nominal device's: per grating, the local curvature
vector is fitted from the ``window`` gratings around it with the fitted (P, Q) and a free bias,
and the device's bending term is swapped for the nominal one::

    n_s = m_s + (P_s - P0_s) c_x + (Q_s - Q0_s) c_y.

That is one (M, M) matrix per device (:attr:`InSituCalibration.correction`). Its error is the
fitted curvature's error times the device's deviation from the design (a tenth of the bending
term for the default spread), so a curvature changing within the window (a contact) leaves a
small residual.

The temperature changes after the routine (irrigation inside the patient), so it cannot be
calibrated away; it is compensated in every measurement instead
(``CalibrationFixture.compensate_temperature``): a temperature change is the same apparent
strain on every grating (:mod:`fbg_env.sensing.sensor_noise`), and the median over the windows
of the fitted bias (the nominal operator's least-squares offset of each window, as above) is
subtracted. Measured once (a one-off script on the kidney test sets' in-situ strains, temperature
offsets of 1 and 5 degC, 11 and 54 µε std): the estimate is off by 0.9 µε (std) with windows of
7, 0.7 µε with 9, 0.8-1.1 µε with 13. It assumes most windows see a nearly constant curvature,
as a scope's do (a straight shaft, a bent bending section); a tube bent on short scales
everywhere biases it (tested).

Units: µε, 1/m, mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.strain_model import HelixStrainModel
from fbg_env.sim.ground_truth import CurvatureProfile
from fbg_env.utils.validation import checked_bool, checked_int


@dataclass(frozen=True)
class CalibrationFixture:
    """The known bends of the in-situ routine.

    Attributes:
        curvature_per_m: curvature of the fixture's groove, 1/m (default 50: a 20 mm radius,
            within the bending section's range and far from the fiber's strain limit).
        directions: bent poses, rolled evenly about the tube axis (>= 2; default 6, 60 deg
            apart), besides one straight pose.
        repeats: readings averaged per pose (>= 1; default 10, half a second at 20 Hz).
        window: gratings in the local curvature fit of the correction, odd and >= 3 (default 7:
            about 21 mm of tube and 220 deg of helix. Measured once (a one-off script) on 300
            shapes of the kidney test set with a device of 2.5x the default spread: the
            device's strain error of 23 µε drops to 25, 6.6, 3.6 and 4.5 µε with windows of 3,
            5, 7 and 9; three gratings, 73 deg of helix, make an ill-posed fit that amplifies
            noise 12x).
        reading_interval_s: time between readings, s (the temperature drifts meanwhile).
        compensate_temperature: subtract the common mode from every corrected measurement
            (see the module docstring; default True).
    """

    curvature_per_m: float = 50.0
    directions: int = 6
    repeats: int = 10
    window: int = 7
    reading_interval_s: float = 0.05
    compensate_temperature: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.curvature_per_m) and self.curvature_per_m > 0.0):
            raise ValueError(
                f"CalibrationFixture.curvature_per_m must be > 0 (1/m), got {self.curvature_per_m}"
            )
        for name, low in (("directions", 2), ("repeats", 1), ("window", 3)):
            value = checked_int(getattr(self, name), f"CalibrationFixture.{name}", minimum=low)
            object.__setattr__(self, name, value)
        if self.window % 2 == 0:
            raise ValueError(f"CalibrationFixture.window must be odd, got {self.window}")
        flag = checked_bool(
            self.compensate_temperature, "CalibrationFixture.compensate_temperature"
        )
        object.__setattr__(self, "compensate_temperature", flag)
        if not (math.isfinite(self.reading_interval_s) and self.reading_interval_s >= 0.0):
            raise ValueError(
                "CalibrationFixture.reading_interval_s must be >= 0 (s), got "
                f"{self.reading_interval_s}"
            )

    def curvature_vectors(self) -> np.ndarray:
        """(K + 1, 2) curvature vectors of the poses, 1/m: straight first, then the bends."""
        angles = 2.0 * np.pi * np.arange(self.directions) / self.directions
        bends = self.curvature_per_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        return np.vstack([np.zeros((1, 2)), bends])


def bend_operator(model: HelixStrainModel, calibration: Calibration) -> np.ndarray:
    """(M, 2) (P_s, Q_s) of a device, µε per 1/m: minus its noise-free strains under a unit
    constant curvature along x and along y."""
    return -np.stack(
        [
            model.strains(CurvatureProfile.uniform(model.layout.tube_length_mm, unit), calibration)
            for unit in np.eye(2)
        ],
        axis=1,
    )


def _window(index: int, size: int, count: int) -> np.ndarray:
    """``size`` consecutive grating indices around ``index``, shifted to stay inside 0..count-1."""
    start = min(max(index - size // 2, 0), count - size)
    return np.arange(start, start + size)


def _window_designs(operator: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """(M, window, 3) least-squares designs ``[-P, -Q, 1]`` of each window's gratings under the
    bend ``operator`` (M, 2): strains = design @ (c_x, c_y, offset)."""
    rows = -operator[windows]
    return np.concatenate([rows, np.ones((*windows.shape, 1))], axis=2)


def _reads_dead(dead: np.ndarray, transposed: np.ndarray) -> np.ndarray:
    """Where an output of ``values @ transposed`` takes a dead (NaN) input: ``dead`` (..., M)
    against the map's nonzero pattern."""
    return (dead.astype(np.float64) @ (transposed != 0.0)) > 0


@dataclass(frozen=True)
class InSituCalibration:
    """One device's in-situ fit and the correction it gives.

    Attributes:
        bend_operator: (M, 2) fitted (P_s, Q_s), µε per 1/m.
        bias_ue: (M,) fitted offset of each grating during the routine, µε.
        nominal_operator: (M, 2) the nominal device's (P0_s, Q0_s), µε per 1/m.
        correction: (M, M) the matrix that maps a measurement to the nominal device's.
        window: gratings in each local curvature fit.
        correction_t: (M, M) its transpose, contiguous: what the products multiply by (a
            measurement (M,) is ``strains @ correction_t``, in one sensor and in a batch).
        common_mode_t: (M, M) transposed map from corrected strains to each window's fitted
            offset under the nominal operator, µε (its median is the common mode removed), or
            None: no temperature compensation.
    """

    bend_operator: np.ndarray
    bias_ue: np.ndarray
    nominal_operator: np.ndarray
    correction: np.ndarray
    window: int
    correction_t: np.ndarray
    common_mode_t: np.ndarray | None = None

    @classmethod
    def from_operators(
        cls,
        fitted: np.ndarray,
        bias_ue: np.ndarray,
        nominal: np.ndarray,
        window: int,
        compensate_temperature: bool = True,
    ) -> InSituCalibration:
        """The correction of a device with bend operator ``fitted`` (M, 2) against ``nominal``
        (M, 2), with local curvature fits over ``window`` gratings, and (optionally) the
        temperature compensation's window offsets under ``nominal``."""
        fitted = np.asarray(fitted, dtype=np.float64)
        nominal = np.asarray(nominal, dtype=np.float64)
        m = fitted.shape[0]
        if fitted.shape != (m, 2) or nominal.shape != (m, 2) or m < window:
            raise ValueError(
                f"InSituCalibration: operators must be (M, 2) with M >= window={window}, got "
                f"{fitted.shape} and {nominal.shape}"
            )
        correction = np.eye(m)
        offsets = np.zeros((m, m))
        delta = fitted - nominal
        windows = np.stack([_window(s, window, m) for s in range(m)])  # (M, window)
        # every window's least-squares fit of (c_x, c_y, offset) in one stacked pinv (the same
        # bits as one pinv per window, a twentieth of the time): (M, 3, window) each
        local = np.linalg.pinv(_window_designs(fitted, windows))
        nominal_fit = np.linalg.pinv(_window_designs(nominal, windows))
        for s, cols in enumerate(windows):
            correction[s, cols] += delta[s] @ local[s, :2]  # strains -> (c_x, c_y) -> the swap
            offsets[s, cols] = nominal_fit[s, 2]  # strains -> the window's offset
        transposed = np.ascontiguousarray(correction.T)
        common = np.ascontiguousarray(offsets.T) if compensate_temperature else None
        for array in (fitted, nominal, correction, transposed, common):
            if array is not None:
                array.setflags(write=False)
        bias = np.array(bias_ue, dtype=np.float64)
        bias.setflags(write=False)
        return cls(fitted, bias, nominal, correction, int(window), transposed, common)

    def correct(self, strains_ue: np.ndarray) -> np.ndarray:
        """Strains (M,) or (B, M), µε, as the nominal device would have read them, less the
        common mode when the temperature is compensated.

        A grating whose window holds a dead (NaN) grating keeps its raw reading; dead gratings
        stay NaN (the common mode is the median over the windows without one).
        """
        strains = np.asarray(strains_ue, dtype=np.float64)
        if strains.shape == self.correction.shape[:1] and not math.isnan(strains.sum()):
            # one measurement, no dead grating (every env step): the same values as below with
            # a tenth of the calls (the median of M values sorted: np.median's middle values)
            corrected = strains @ self.correction_t
            if self.common_mode_t is None:
                return corrected
            offsets = corrected @ self.common_mode_t
            offsets.sort()
            k = offsets.shape[0] // 2
            median = offsets[k] if offsets.shape[0] % 2 else 0.5 * (offsets[k - 1] + offsets[k])
            return corrected - median
        corrected = self._device_corrected(strains)
        if self.common_mode_t is None:
            return corrected
        dead = np.isnan(corrected)
        if not dead.any():
            offsets = corrected @ self.common_mode_t
            return corrected - np.median(offsets, axis=-1, keepdims=True)
        offsets = np.nan_to_num(corrected) @ self.common_mode_t
        offsets = np.where(_reads_dead(dead, self.common_mode_t), np.nan, offsets)
        return corrected - np.nanmedian(offsets, axis=-1, keepdims=True)

    def _device_corrected(self, strains_ue: np.ndarray) -> np.ndarray:
        """:meth:`correct` without the temperature compensation."""
        strains = np.asarray(strains_ue, dtype=np.float64)
        m = self.correction.shape[0]
        if strains.shape[-1:] != (m,) or strains.ndim > 2:
            raise ValueError(
                f"InSituCalibration.correct: expected strains of shape (M,) or (B, M) with "
                f"M={m}, got {strains.shape}"
            )
        dead = np.isnan(strains)
        if not dead.any():
            return strains @ self.correction_t
        corrected = np.nan_to_num(strains) @ self.correction_t
        return np.where(_reads_dead(dead, self.correction_t), strains, corrected)


def calibrate_in_situ(
    sensor: object, rng: np.random.Generator, fixture: CalibrationFixture | None = None
) -> InSituCalibration:
    """Run the in-situ routine on ``sensor`` (an :class:`~fbg_env.sensing.sensor.FBGSensor`,
    already reset to its device): measure every pose of ``fixture`` ``repeats`` times (noise
    and temperature drift from ``rng``, in that order), fit (P_s, Q_s, b_s) per grating by least
    squares, and build the correction against the sensor's nominal calibration. A dead grating
    keeps the nominal operator (and a NaN bias); the correction leaves its neighbours raw."""
    from fbg_env.sensing.sensor import FBGSensor  # the sensor module imports this one

    if not isinstance(sensor, FBGSensor):
        raise ValueError(f"calibrate_in_situ: sensor must be an FBGSensor, got {sensor!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"calibrate_in_situ: rng must be a np.random.Generator, got {rng!r}")
    fixture = CalibrationFixture() if fixture is None else fixture
    if not isinstance(fixture, CalibrationFixture):
        raise ValueError(
            f"calibrate_in_situ: fixture must be a CalibrationFixture, got {fixture!r}"
        )
    vectors = fixture.curvature_vectors()
    readings = np.empty((vectors.shape[0], sensor.num_samples))
    for k, vector in enumerate(vectors):
        profile = CurvatureProfile.uniform(sensor.layout.tube_length_mm, vector)
        samples = [
            sensor.measure(profile, fixture.reading_interval_s, rng) for _ in range(fixture.repeats)
        ]
        readings[k] = np.mean(samples, axis=0)
    dead = np.isnan(readings).any(axis=0)
    design = np.column_stack([-vectors, np.ones(vectors.shape[0])])
    solution, *_ = np.linalg.lstsq(design, np.nan_to_num(readings), rcond=None)  # (3, M)
    nominal = bend_operator(sensor.model, sensor.nominal_calibration)
    fitted = np.where(dead[:, None], nominal, solution[:2].T)  # a dead grating: the design
    bias = np.where(dead, np.nan, solution[2])
    return InSituCalibration.from_operators(
        fitted, bias, nominal, fixture.window, fixture.compensate_temperature
    )
