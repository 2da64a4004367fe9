"""Many sensors measured at once: :meth:`FBGSensor.measure
<fbg_env.sensing.sensor.FBGSensor.measure>` of N devices as array code over the N.

The native vector env (:mod:`fbg_env.envs.ureteroscope_vector`) measures its sub-envs' sensors
in one :meth:`SensorBatch.measure` call. Each row is the bits its sensor's own ``measure`` gives:

* the ideal strains are each device's cached linear maps (``HelixStrainModel``'s operators for
  its calibration) applied as numpy's stacked matrix products, which numpy computes matrix by
  matrix with the same BLAS call as one sensor's vector-matrix products (the test holds the
  rows equal bit for bit);
* the noise takes each sensor's draws from its own generator in its own order (the temperature
  step, then the M normal draws), and adds them element by element as ``measure`` does.

A sensor with an in-situ calibration (``FBGSensor(in_situ=...)``) has its row corrected by it,
as its ``measure`` does.

Every sensor must share one layout, gauge count and noise configuration (the sub-envs of one
vector env do); the devices (calibrations) may differ, and each one's operators are restacked
only when its calibration changes (a new device at reset).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fbg_env.sensing.sensor import FBGSensor, _check_rng, _checked_dt
from fbg_env.sim.ground_truth import CurvatureProfile


class SensorBatch:
    """Measures ``sensors`` together (see the module docstring).

    Args:
        sensors: the sensors, one per row, with equal layouts, gauge points and noise settings.
    """

    def __init__(self, sensors: Sequence[FBGSensor]) -> None:
        self.sensors = list(sensors)
        if not self.sensors:
            raise ValueError("SensorBatch needs at least one sensor")
        for sensor in self.sensors:
            if not isinstance(sensor, FBGSensor):
                raise TypeError(f"SensorBatch takes FBGSensors, got {type(sensor).__name__}")
        first = self.sensors[0]
        for sensor in self.sensors[1:]:
            if (
                sensor.layout != first.layout
                or sensor.model.gauge_points != first.model.gauge_points
                or sensor.noise != first.noise
            ):
                raise ValueError(
                    "SensorBatch: every sensor needs the same layout, gauge points and noise"
                )
        self._sources: list[tuple | None] = [None] * len(self.sensors)
        self._curv: np.ndarray | None = None
        self._axial: np.ndarray | None = None
        self._twist: np.ndarray | None = None
        self._mean: np.ndarray | None = None

    def measure(
        self,
        rows: Sequence[int],
        profiles: Sequence[CurvatureProfile],
        dt_s: float,
        rngs: Sequence[np.random.Generator],
    ) -> np.ndarray:
        """One measurement (len(rows), M) float64 µε of sensors ``rows``, of ``profiles`` (one
        each, all on the same knots), ``dt_s`` s after the previous one, drawn from ``rngs``
        (one each): row k is ``sensors[rows[k]].measure(profiles[k], dt_s, rngs[k])``."""
        if not len(rows) == len(profiles) == len(rngs):
            raise ValueError(
                f"{len(rows)} rows, {len(profiles)} profiles and {len(rngs)} generators"
            )
        dt_s = _checked_dt(dt_s, "SensorBatch.measure")
        sensors = [self.sensors[i] for i in rows]
        for sensor, rng in zip(sensors, rngs, strict=True):
            if not sensor._was_reset:
                raise RuntimeError("SensorBatch.measure: reset every sensor first")
            _check_rng(rng, "SensorBatch.measure")
        self._load_operators(rows, profiles)
        count, knots = len(rows), profiles[0].arc_mm.shape[0]
        if count == len(self.sensors) and list(rows) == list(range(count)):
            index = slice(None)  # every sensor in order: the stacks as they are, no copy
        else:
            index = np.asarray(rows, dtype=np.int64)
        curv = np.stack([profile.curvature_vector_per_m for profile in profiles])
        axial = np.stack([profile.axial_strain for profile in profiles])
        twist = np.stack([profile.twist_rate_rad_per_m for profile in profiles])
        # HelixStrainModel.evaluate, its products stacked (numpy's matrix by matrix).
        strains = np.matmul(curv.reshape(count, 1, 2 * knots), self._curv[index])[:, 0]
        strains += np.matmul(axial[:, None, :], self._axial[index])[:, 0]
        strains += np.matmul(twist[:, None, :], self._twist[index])[:, 0]
        mean = np.matmul(np.swapaxes(curv, 1, 2), self._mean[index])
        kappa = np.hypot(mean[:, 0], mean[:, 1])
        noise = sensors[0].noise
        if not noise.enabled:
            return self._in_situ_corrected(sensors, strains)
        if noise.temperature_enabled:
            drift = np.array(
                [
                    sensor._temperature.step(dt_s, rng)
                    for sensor, rng in zip(sensors, rngs, strict=True)
                ]
            )
            strains += (sensors[0]._apparent_ue_per_c * drift)[:, None]
        if noise.white_noise_ue > 0.0 or noise.curvature_noise_ue_per_inv_m > 0.0:
            std = np.hypot(noise.white_noise_ue, noise.curvature_noise_ue_per_inv_m * kappa)
            draws = np.stack([rng.standard_normal(strains.shape[1]) for rng in rngs])
            strains += std * draws
        if noise.dropout_probability > 0.0:
            for k, sensor in enumerate(sensors):
                if sensor._any_dead:
                    strains[k, sensor._dead] = np.nan
        return self._in_situ_corrected(sensors, strains)

    @staticmethod
    def _in_situ_corrected(sensors: Sequence[FBGSensor], strains: np.ndarray) -> np.ndarray:
        """Each row corrected by its sensor's in-situ calibration, if it has one (row by row:
        the single sensor's own product, so the bits are its ``measure``'s)."""
        for k, sensor in enumerate(sensors):
            if sensor.in_situ_calibration is not None:
                strains[k] = sensor.in_situ_calibration.correct(strains[k])
        return strains

    def _load_operators(self, rows: Sequence[int], profiles: Sequence[CurvatureProfile]) -> None:
        """Each row's strain operators for its sensor's current calibration, restacked where
        they changed (``HelixStrainModel._batch_operators`` caches them per sensor)."""
        for i, profile in zip(rows, profiles, strict=True):
            sensor = self.sensors[i]
            ops = sensor.model._batch_operators(profile.arc_mm, sensor.calibration)
            if ops is self._sources[i]:
                continue
            if self._curv is None or self._curv.shape[1:] != ops[2].shape:
                count = len(self.sensors)
                self._axial = np.zeros((count, *ops[0].shape))
                self._twist = np.zeros((count, *ops[1].shape))
                self._curv = np.zeros((count, *ops[2].shape))
                self._mean = np.zeros((count, *ops[3].shape))
                self._sources = [None] * count
            self._axial[i], self._twist[i], self._curv[i], self._mean[i] = ops
            self._sources[i] = ops
