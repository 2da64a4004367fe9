"""Temporal smoothing of any estimator's output with Kalman filters (the ``+kalman`` estimators).

Tracked channels (each an independent scalar filter, per batch row):

* the curvature vector ``(c_x, c_y)`` of every node (2M channels, 1/m),
* the contact force magnitude (N) and the contact location along the tube (mm).

The shape is re-integrated from the smoothed curvature vectors with
:func:`~estimators.shape_integration.integrate_shape` (the base estimator's twist rate is passed
through unsmoothed). The curvature *vector* is filtered rather than (kappa, phi_b) because it is
continuous through a straight tube, where phi_b jumps.

Motion model: constant velocity (white-noise acceleration) per channel, state ``(value, rate)``.
The agent commands *rates* (insertion, roll, bend) that it typically holds for several steps, so the
curvature follows ramps of up to ~40 1/m/s (90 deg/s over a 40 mm bending section). A random-walk
filter smooth enough to help lags such a ramp by ``v dt (1 - K) / K`` every step; the
constant-velocity model follows a ramp without steady-state lag and still averages noise.
``Q = filterpy.common.Q_discrete_white_noise(2, dt, sigma_a^2)`` with per-group acceleration
std ``sigma_a`` (:class:`ProcessNoise`).

Measurement noise ``R`` per channel is the base estimator's mean squared validation residual
(:func:`residual_variances` -> :class:`ResidualStats`), never a guess: a noisier estimator is
smoothed more.

Missing measurements: a channel whose base value is NaN (estimators without force), and the
location while the base estimator reports no contact, are predicted but not updated. A channel
never measured since :meth:`KalmanSmoothedEstimator.reset` reports the base value (NaN for a
shape-only base, so force stays "not available").

Implementation: the filters are independent 2-state filters with the same F and H, so the core
predict/update runs vectorised over all (row, channel) pairs in numpy, using filterpy's equations
(predict ``P = F P F' + Q``; update with the Joseph form ``P = (I-KH) P (I-KH)' + K R K'``).
``backend="filterpy"`` runs the same filters through ``filterpy.kalman.predict`` / ``update`` one
(row, channel) at a time (the reference the tests compare against; exact to rounding, ~100x slower
at M = 40: one dense block-diagonal ``KalmanFilter`` of dimension 164 costs ~60 ms per step here).

Units: mm, N, 1/m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import predict as filterpy_predict
from filterpy.kalman import update as filterpy_update

from estimators.interface import (
    CONTACT_THRESHOLD_N,
    Estimate,
    Estimator,
    gaussian_force_distribution,
)
from estimators.residual_stats import RESIDUALS_FORMAT_VERSION, ResidualStats, residual_variances
from estimators.shape_integration import ShapeIntegrator
from fbg_env.envs.task import DEFAULT_CONTROL_PERIOD_S
from fbg_env.sim.ground_truth import GroundTruth

#: Smallest measurement variance used (a perfect validation residual would give R = 0).
_MIN_VARIANCE = 1e-12


@dataclass(frozen=True)
class ProcessNoise:
    """Acceleration std per channel group of the constant-velocity model.

    Defaults: a rate may change by its full expected value within ``~0.25 s`` (a few control
    steps, the time scale on which an agent changes its action):

    * curvature: max bend rate 90 deg/s over a 40 mm bending section is ~40 1/m/s
      -> 40 / 0.25 = 160 1/m/s^2;
    * force: 0.5 N (the paper's force range) within 0.25 s is 2 N/s -> 8 N/s^2;
    * location: a contact slides with the insertion speed (~10 mm/s) -> 40 mm/s^2.

    Attributes:
        curvature_accel_per_m_s2: std of the curvature-vector acceleration, 1/m/s^2.
        force_accel_n_s2: std of the force acceleration, N/s^2.
        location_accel_mm_s2: std of the contact-location acceleration, mm/s^2.
        rate_settle_s: initial rate std = acceleration std x this time, s.
    """

    curvature_accel_per_m_s2: float = 160.0
    force_accel_n_s2: float = 8.0
    location_accel_mm_s2: float = 40.0
    rate_settle_s: float = 0.25

    def __post_init__(self) -> None:
        for name in (
            "curvature_accel_per_m_s2",
            "force_accel_n_s2",
            "location_accel_mm_s2",
            "rate_settle_s",
        ):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ProcessNoise.{name} must be finite and > 0, got {value}")
            object.__setattr__(self, name, value)


class KalmanSmoothedEstimator(Estimator):
    """A base estimator followed by per-channel constant-velocity Kalman filters over time.

    Args:
        base: the estimator whose per-step outputs are smoothed.
        residuals: the base estimator's validation residuals (sets R per channel).
        process_noise: acceleration stds per channel group (default :class:`ProcessNoise()`).
        dt_s: time between calls, s (the env's control period).
        node_arc_mm: (M,) node arcs for the shape integration, mm (default ``base.node_arc_mm``).
        tip_arc_mm: tip arc, mm (default ``base.tip_arc_mm``).
        backend: "numpy" (vectorised, default) or "filterpy" (reference, per scalar filter).

    Works for any batch size B (independent filters per row); the batch size is fixed from the
    first call after :meth:`reset` and a different one raises ValueError.
    """

    stateful = True

    def __init__(
        self,
        base: Estimator,
        residuals: ResidualStats,
        process_noise: ProcessNoise | None = None,
        dt_s: float = DEFAULT_CONTROL_PERIOD_S,
        node_arc_mm: np.ndarray | None = None,
        tip_arc_mm: float | None = None,
        backend: str = "numpy",
    ) -> None:
        if not isinstance(base, Estimator):
            raise ValueError(f"KalmanSmoothedEstimator: base must be an Estimator, got {base!r}")
        super().__init__(base.num_nodes)
        self.in_situ_strains = base.in_situ_strains  # it reads what its base reads
        self.uses_actuators = base.uses_actuators
        self.uses_actuator_motion = base.uses_actuator_motion
        if not isinstance(residuals, ResidualStats):
            raise ValueError(f"residuals must be a ResidualStats, got {residuals!r}")
        if residuals.num_nodes != self.num_nodes:
            raise ValueError(
                f"residuals are for {residuals.num_nodes} nodes, the base estimator has "
                f"{self.num_nodes}"
            )
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        if backend not in ("numpy", "filterpy"):
            raise ValueError(f"backend must be 'numpy' or 'filterpy', got {backend!r}")
        arcs = getattr(base, "node_arc_mm", None) if node_arc_mm is None else node_arc_mm
        tip = getattr(base, "tip_arc_mm", None) if tip_arc_mm is None else tip_arc_mm
        if arcs is None or tip is None:
            raise ValueError(
                "KalmanSmoothedEstimator: pass node_arc_mm and tip_arc_mm (the base estimator "
                "does not define them)"
            )
        self.node_arc_mm = np.array(arcs, dtype=np.float64)
        if self.node_arc_mm.shape != (self.num_nodes,):
            raise ValueError(f"node_arc_mm must have shape ({self.num_nodes},)")
        self.tip_arc_mm = float(tip)
        self._shape = ShapeIntegrator(self.node_arc_mm, self.tip_arc_mm)
        self.base = base
        self.name = f"{base.name}+kalman"
        self.residuals = residuals
        self.process_noise = ProcessNoise() if process_noise is None else process_noise
        self.dt_s = float(dt_s)
        self.backend = backend
        m = self.num_nodes
        pn = self.process_noise
        # Channels: 2M curvature components (node-major: c_x0, c_y0, c_x1, ...), force, location.
        r = np.concatenate(
            [
                residuals.curvature_vector_var.reshape(-1),
                [residuals.force_var, residuals.location_var],
            ]
        )
        # NaN residuals belong to channels the base never measures; any R keeps them finite.
        self._r = np.maximum(np.nan_to_num(r, nan=1.0), _MIN_VARIANCE)  # (C,)
        accel = np.concatenate(
            [np.full(2 * m, pn.curvature_accel_per_m_s2), [pn.force_accel_n_s2],
             [pn.location_accel_mm_s2]]
        )  # fmt: skip
        self._accel = accel
        self._f = np.array([[1.0, self.dt_s], [0.0, 1.0]])
        self._h = np.array([[1.0, 0.0]])
        q_unit = Q_discrete_white_noise(dim=2, dt=self.dt_s, var=1.0)
        self._q = accel[:, None, None] ** 2 * q_unit[None]  # (C, 2, 2)
        self._rate_var0 = (accel * pn.rate_settle_s) ** 2  # (C,)
        self.reset()

    @property
    def num_channels(self) -> int:
        """Scalar filters per batch row: 2M + 2."""
        return 2 * self.num_nodes + 2

    def reset(self) -> None:
        """Forget every filter (start of an episode) and reset the base estimator."""
        self._x: np.ndarray | None = None  # (B, C, 2)
        self._p: np.ndarray | None = None  # (B, C, 2, 2)
        self._started: np.ndarray | None = None  # (B, C) bool
        self.base.reset()

    # ------------------------------------------------------------------ filter core
    def _init_state(self, batch: int) -> None:
        c = self.num_channels
        self._x = np.zeros((batch, c, 2))
        self._p = np.zeros((batch, c, 2, 2))
        self._started = np.zeros((batch, c), dtype=bool)

    def _step_numpy(self, z: np.ndarray, measured: np.ndarray) -> None:
        """One predict (started filters) and update (measured ones), vectorised."""
        x, p, dt = self._x, self._p, self.dt_s
        started = self._started
        # Predict: x = F x, P = F P F' + Q (F = [[1, dt], [0, 1]] written out).
        x0 = x[..., 0] + dt * x[..., 1]
        p00 = p[..., 0, 0] + dt * (p[..., 0, 1] + p[..., 1, 0]) + dt * dt * p[..., 1, 1]
        p01 = p[..., 0, 1] + dt * p[..., 1, 1]
        p11 = p[..., 1, 1]
        q = self._q
        p00, p01, p11 = p00 + q[:, 0, 0], p01 + q[:, 0, 1], p11 + q[:, 1, 1]
        x1 = x[..., 1]
        # Update with H = [1, 0] (Joseph form, as filterpy.kalman.update).
        r = np.broadcast_to(self._r, z.shape)
        s = p00 + r
        k0, k1 = p00 / s, p01 / s
        innovation = np.where(measured, np.nan_to_num(z) - x0, 0.0)
        gain0, gain1 = np.where(measured, k0, 0.0), np.where(measured, k1, 0.0)
        ux0, ux1 = x0 + gain0 * innovation, x1 + gain1 * innovation
        a = 1.0 - gain0  # I - K H = [[a, 0], [-gain1, 1]]
        up00 = a * a * p00 + gain0 * gain0 * r
        up01 = a * (p01 - gain1 * p00) + gain0 * gain1 * r
        up11 = p11 - 2.0 * gain1 * p01 + gain1 * gain1 * (p00 + r)
        # Filters measured for the first time start at (z, 0) with P = diag(R, rate_var0).
        fresh = measured & ~started
        upd = started
        new_x = np.stack([np.where(upd, ux0, 0.0), np.where(upd, ux1, 0.0)], -1)
        new_p = np.stack(
            [
                np.stack([np.where(upd, up00, 0.0), np.where(upd, up01, 0.0)], -1),
                np.stack([np.where(upd, up01, 0.0), np.where(upd, up11, 0.0)], -1),
            ],
            -2,
        )
        new_x[fresh, 0] = z[fresh]
        new_p[fresh] = 0.0
        new_p[..., 0, 0][fresh] = r[fresh]
        new_p[..., 1, 1][fresh] = np.broadcast_to(self._rate_var0, z.shape)[fresh]
        self._x, self._p = new_x, new_p
        self._started = started | measured

    def _step_filterpy(self, z: np.ndarray, measured: np.ndarray) -> None:
        """Reference: filterpy.kalman.predict / update per (row, channel)."""
        batch, channels = z.shape
        for b in range(batch):
            for c in range(channels):
                if self._started[b, c]:
                    x, p = filterpy_predict(self._x[b, c], self._p[b, c], self._f, self._q[c])
                    if measured[b, c]:
                        x, p = filterpy_update(x, p, z[b, c], np.array([[self._r[c]]]), self._h)
                    self._x[b, c], self._p[b, c] = x, p
                elif measured[b, c]:
                    self._x[b, c] = (z[b, c], 0.0)
                    self._p[b, c] = np.diag([self._r[c], self._rate_var0[c]])
                    self._started[b, c] = True

    # ------------------------------------------------------------------ Estimator API
    def estimate(
        self,
        strains_ue: np.ndarray,
        truth: Sequence[GroundTruth] | None = None,
        actuators: np.ndarray | None = None,
    ) -> Estimate:
        """Smoothed estimate of (B, M) or (M,) strains in µε; ``truth`` and ``actuators``
        ((B, 6) or (B, 3) rows, for a base that reads them) go to the base only."""
        batch, m = self.check_strains(strains_ue)[0].shape
        if self._x is not None and self._x.shape[0] != batch:
            raise ValueError(
                f"{self.name}: batch size changed from {self._x.shape[0]} to {batch}; call reset()"
            )
        est = self.base.estimate_with_actuators(strains_ue, actuators, truth)
        if self._x is None:
            self._init_state(batch)
        curvature = est.curvature_per_m[..., None] * np.stack(
            [np.cos(est.bend_direction_rad), np.sin(est.bend_direction_rad)], -1
        )
        z = np.concatenate(
            [curvature.reshape(batch, 2 * m), est.force_n[:, None], est.force_location_mm[:, None]],
            axis=1,
        )
        measured = np.isfinite(z)
        measured[:, -1] &= np.asarray(est.contact, dtype=bool)
        if self.backend == "numpy":
            self._step_numpy(z, measured)
        else:
            self._step_filterpy(z, measured)
        value = np.where(self._started, self._x[..., 0], z)
        c = value[:, : 2 * m].reshape(batch, m, 2)
        kappa = np.hypot(c[..., 0], c[..., 1])
        phi = np.arctan2(c[..., 1], c[..., 0])
        twist = est.twist_rate_rad_per_m
        nodes, tip = self._shape(kappa, phi, twist)
        force = np.maximum(value[:, -2], 0.0)  # NaN stays NaN
        location = np.clip(value[:, -1], 0.0, self.tip_arc_mm)
        smoothed_force = self._started[:, -2]
        distribution = np.where(
            smoothed_force[:, None],
            gaussian_force_distribution(force, location, self.node_arc_mm),
            est.force_distribution_n,
        )
        contact = np.where(smoothed_force, force > CONTACT_THRESHOLD_N, est.contact)
        return Estimate(
            curvature_per_m=kappa,
            bend_direction_rad=phi,
            twist_rate_rad_per_m=np.array(twist, dtype=np.float64),
            node_positions_mm=nodes,
            tip_mm=tip,
            force_distribution_n=distribution,
            force_n=force,
            force_location_mm=location,
            contact=contact,
            dead_gratings=est.dead_gratings,
        )


__all__ = [
    "RESIDUALS_FORMAT_VERSION",
    "KalmanSmoothedEstimator",
    "ProcessNoise",
    "ResidualStats",
    "residual_variances",
]
