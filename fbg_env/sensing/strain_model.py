"""Ideal (noise-free) strain of a helically wound fiber on a bending, twisting, stretching tube.

Small-strain mechanics of a helix of radius ``r_t`` and helix angle ``psi`` on the tube surface
(Xu et al. 2016, cited by the paper). A fiber element at angle ``theta`` around the tube is
stretched along the fiber direction by::

    eps = eta * [ cos^2(psi) * (eps_a - kappa r_t cos(theta - phi_b))
                  + r_t tau sin(psi) cos(psi)
                  - nu eps_a sin^2(psi) ]

* ``eps_a`` axial strain of the centreline; ``nu`` the tube's Poisson ratio (the hoop contraction
  ``-nu eps_a`` acts along the circumferential component of the fiber);
* ``kappa cos(theta - phi_b) = c_x cos(theta) + c_y sin(theta)`` with ``(c_x, c_y)`` the curvature
  vector (1/m) of :mod:`fbg_env.sim.ground_truth`, pointing toward the centre of curvature, so the
  fiber on the inside of the bend is compressed;
* ``tau`` the twist rate (rad/m), which shears the surface by ``r_t tau``;
* ``eta`` the strain transfer from the tube into the fiber (see :mod:`fbg_env.sensing.calibration`).

Units: ``r_t`` is given in mm by the layout and converted to m here; curvature in 1/m, twist in
rad/m, axial strain dimensionless; strains are returned in microstrain (µε, 1e-6).

Each sample is the *uniform average over its gauge length* of that field, computed with a
Gauss-Legendre rule over the gauge (see :meth:`FiberLayout.gauge_offsets_mm`).
"""

from __future__ import annotations

import math

import numpy as np

from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sim.ground_truth import CurvatureProfile

MICROSTRAIN = 1e6
"""Microstrain per unit strain."""

_MM_TO_M = 1e-3


def _helix_coefficients(layout: FiberLayout, poisson_ratio: float) -> tuple[float, float, float]:
    """(axial, bend, twist) coefficients: eps/eta = k_a eps_a - k_b (c.n) + k_t tau, unit-strain."""
    psi = layout.helix_angle_rad
    cos2 = math.cos(psi) ** 2
    sin2 = math.sin(psi) ** 2
    r_m = layout.tube_radius_mm * _MM_TO_M
    k_axial = cos2 - poisson_ratio * sin2
    k_bend = cos2 * r_m
    k_twist = r_m * math.sin(psi) * math.cos(psi)
    return k_axial, k_bend, k_twist


def helix_strain(
    layout: FiberLayout,
    curvature_vector_per_m: np.ndarray,
    twist_rate_rad_per_m: np.ndarray | float,
    axial_strain: np.ndarray | float,
    theta_rad: np.ndarray | float,
    transfer: np.ndarray | float,
    poisson_ratio: float,
) -> np.ndarray:
    """Point strain of the fiber (µε), the helix formula of the module docstring.

    Args:
        layout: gives r_t (mm) and the helix angle psi.
        curvature_vector_per_m: (..., 2) curvature vector (c_x, c_y) in the material frame, 1/m.
        twist_rate_rad_per_m: (...) twist rate tau, rad/m.
        axial_strain: (...) centreline axial strain eps_a, dimensionless.
        theta_rad: (...) angle of the fiber point around the tube, rad.
        transfer: (...) strain transfer eta, dimensionless.
        poisson_ratio: Poisson ratio nu of the tube, dimensionless.

    All array arguments broadcast against ``curvature_vector_per_m[..., 0]``.

    Returns:
        (...) fiber strain, µε.
    """
    curv = np.asarray(curvature_vector_per_m, dtype=np.float64)
    if curv.ndim < 1 or curv.shape[-1] != 2:
        raise ValueError(
            f"helix_strain: curvature_vector_per_m must have shape (..., 2), got {curv.shape}"
        )
    twist = np.asarray(twist_rate_rad_per_m, dtype=np.float64)
    axial = np.asarray(axial_strain, dtype=np.float64)
    theta = np.asarray(theta_rad, dtype=np.float64)
    eta = np.asarray(transfer, dtype=np.float64)
    for name, value in (
        ("curvature_vector_per_m", curv),
        ("twist_rate_rad_per_m", twist),
        ("axial_strain", axial),
        ("theta_rad", theta),
        ("transfer", eta),
    ):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"helix_strain: {name} must be finite")
    k_axial, k_bend, k_twist = _helix_coefficients(layout, float(poisson_ratio))
    bend = curv[..., 0] * np.cos(theta) + curv[..., 1] * np.sin(theta)
    return MICROSTRAIN * eta * (k_axial * axial - k_bend * bend + k_twist * twist)


def interpolation_matrix(grid_mm: np.ndarray, query_mm: np.ndarray) -> np.ndarray:
    """(N, J) matrix W with ``W @ values == np.interp(query_mm, grid_mm, values)`` (clamped ends).

    Args:
        grid_mm: (J,) strictly increasing knots, mm.
        query_mm: (N,) query positions, mm.
    """
    grid = np.asarray(grid_mm, dtype=np.float64)
    query = np.asarray(query_mm, dtype=np.float64).reshape(-1)
    j = grid.shape[0]
    weights = np.zeros((query.shape[0], j))
    if j == 1:
        weights[:, 0] = 1.0
        return weights
    clamped = np.clip(query, grid[0], grid[-1])
    left = np.clip(np.searchsorted(grid, clamped, side="right") - 1, 0, j - 2)
    frac = (clamped - grid[left]) / (grid[left + 1] - grid[left])
    rows = np.arange(query.shape[0])
    weights[rows, left] = 1.0 - frac
    weights[rows, left + 1] += frac
    return weights


class HelixStrainModel:
    """Gauge-averaged ideal strains of every sample, with the gauge geometry precomputed.

    Build once per layout; :meth:`strains` is then cheap enough (~20 µs for M = 40, P = 5) to call
    every control step. The angle terms of the last calibration used are cached (calibrations are
    immutable, so caching by identity is safe).

    Args:
        layout: where the samples sit.
        gauge_points: quadrature points P per gauge (>= 1; 1 = point value at the sample centre).
    """

    def __init__(self, layout: FiberLayout, gauge_points: int = 5) -> None:
        if not isinstance(layout, FiberLayout):
            raise ValueError(f"HelixStrainModel: layout must be a FiberLayout, got {layout!r}")
        self.layout = layout
        axial, angles = layout.gauge_points(gauge_points)
        self.gauge_points = int(axial.shape[1])
        self._query_mm = np.ascontiguousarray(axial.reshape(-1))
        self._angles = angles
        self._weights = layout.gauge_weights(gauge_points)
        self._cal: Calibration | None = None
        self._cal_terms: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        # (calibration, a copy of the knots, the knots themselves if they were read-only)
        self._batch_key: tuple[Calibration, np.ndarray, np.ndarray | None] | None = None
        self._batch_ops: tuple[np.ndarray, ...] | None = None

    @property
    def num_samples(self) -> int:
        return self.layout.num_samples

    @property
    def query_points_mm(self) -> np.ndarray:
        """(M * P,) axial positions where the profile is sampled, mm (sample-major)."""
        return self._query_mm

    def _terms(
        self, calibration: Calibration
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cached (cos theta, sin theta) at the gauge points (M*P,), eta*1e6 (M,), coefficients."""
        if calibration is not self._cal or self._cal_terms is None:
            if not isinstance(calibration, Calibration):
                raise ValueError(f"expected a Calibration, got {calibration!r}")
            calibration.check_layout(self.layout)
            theta = self._angles + calibration.angle_offset_rad[:, None]
            coefficients = np.array(_helix_coefficients(self.layout, calibration.poisson_ratio))
            self._cal_terms = (
                np.cos(theta).reshape(-1),
                np.sin(theta).reshape(-1),
                MICROSTRAIN * calibration.transfer,
                coefficients,
            )
            self._cal = calibration
        return self._cal_terms

    def evaluate(
        self, profile: CurvatureProfile, calibration: Calibration
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gauge-averaged strains (M,) µε and local curvature (M,) 1/m of one profile.

        The local curvature is the magnitude of the gauge-averaged curvature vector.
        """
        if not isinstance(profile, CurvatureProfile):
            raise ValueError(f"expected a CurvatureProfile, got {type(profile).__name__}")
        # Linear maps from knot values to gauge-averaged strains, cached for the last knots and
        # calibration (a simulator's chain has the same knots every step), as in strains_batch.
        op_axial, op_twist, op_curv, op_mean = self._batch_operators(profile.arc_mm, calibration)
        curv = np.ascontiguousarray(profile.curvature_vector_per_m)
        strains = curv.reshape(-1) @ op_curv
        strains += profile.axial_strain @ op_axial
        strains += profile.twist_rate_rad_per_m @ op_twist
        mean = curv.T @ op_mean  # (2, M): gauge-averaged (c_x, c_y)
        return strains, np.hypot(mean[0], mean[1])

    def strains(self, profile: CurvatureProfile, calibration: Calibration) -> np.ndarray:
        """Gauge-averaged ideal strains (M,) of one profile, µε."""
        return self.evaluate(profile, calibration)[0]

    def _batch_operators(
        self, arc_mm: np.ndarray, calibration: Calibration
    ) -> tuple[np.ndarray, ...]:
        """Linear maps (J, M), (J, M), (2J, M) from knot values to strains (µε), cached."""
        key = self._batch_key
        if (
            key is not None
            and self._batch_ops is not None
            and key[0] is calibration
            and (
                # the same frozen knots as last time (a simulator's, every step)
                (key[2] is arc_mm and not arc_mm.flags.writeable)
                or (key[1].shape == arc_mm.shape and np.array_equal(key[1], arc_mm))
            )
        ):
            return self._batch_ops
        cos_t, sin_t, eta_ue, (k_axial, k_bend, k_twist) = self._terms(calibration)
        m, p = self.num_samples, self.gauge_points
        interp = interpolation_matrix(arc_mm, self._query_mm)  # (M*P, J)
        weighted = interp.reshape(m, p, -1) * self._weights[None, :, None]
        scale = eta_ue[:, None]
        mean_op = weighted.sum(axis=1)  # (M, J): gauge average of a knot field
        op_axial = scale * k_axial * mean_op
        op_twist = scale * k_twist * mean_op
        op_cx = -scale * k_bend * np.einsum("mpj,mp->mj", weighted, cos_t.reshape(m, p))
        op_cy = -scale * k_bend * np.einsum("mpj,mp->mj", weighted, sin_t.reshape(m, p))
        # Transposed for right-multiplication; the curvature operator is interleaved (c_x, c_y)
        # per knot so a (B, J, 2) array multiplies as a contiguous (B, 2J) view.
        op_curv = np.stack([op_cx.T, op_cy.T], axis=1).reshape(2 * arc_mm.shape[0], m)
        self._batch_ops = (
            np.ascontiguousarray(op_axial.T),
            np.ascontiguousarray(op_twist.T),
            np.ascontiguousarray(op_curv),
            np.ascontiguousarray(mean_op.T),  # (J, M): the gauge average of a knot field
        )
        frozen = arc_mm if not arc_mm.flags.writeable else None
        self._batch_key = (calibration, arc_mm.copy(), frozen)
        return self._batch_ops

    def strains_batch(
        self,
        arc_mm: np.ndarray,
        curvature_vector_per_m: np.ndarray,
        twist_rate_rad_per_m: np.ndarray,
        axial_strain: np.ndarray,
        calibration: Calibration,
    ) -> np.ndarray:
        """Gauge-averaged ideal strains (B, M) µε of B profiles on one common arc grid.

        Same result as :meth:`strains` on each profile (piecewise-linear, clamped at the ends),
        computed as three matrix products; the operators are cached for the last grid/calibration.

        Args:
            arc_mm: (J,) strictly increasing knot positions shared by all profiles, mm.
            curvature_vector_per_m: (B, J, 2) curvature vectors, 1/m.
            twist_rate_rad_per_m: (B, J) twist rates, rad/m.
            axial_strain: (B, J) axial strains, dimensionless.
            calibration: device calibration with M gratings.
        """
        arc = np.asarray(arc_mm, dtype=np.float64)
        if arc.ndim != 1 or arc.shape[0] < 1:
            raise ValueError(f"strains_batch: arc_mm must have shape (J,), got {arc.shape}")
        if not np.all(np.isfinite(arc)) or np.any(np.diff(arc) <= 0.0):
            raise ValueError("strains_batch: arc_mm must be finite and strictly increasing")
        j = arc.shape[0]
        curv = np.asarray(curvature_vector_per_m, dtype=np.float64)
        twist = np.asarray(twist_rate_rad_per_m, dtype=np.float64)
        axial = np.asarray(axial_strain, dtype=np.float64)
        if curv.ndim != 3 or curv.shape[1:] != (j, 2):
            raise ValueError(
                f"strains_batch: curvature_vector_per_m must have shape (B, {j}, 2), "
                f"got {curv.shape}"
            )
        b = curv.shape[0]
        for name, value in (("twist_rate_rad_per_m", twist), ("axial_strain", axial)):
            if value.shape != (b, j):
                raise ValueError(
                    f"strains_batch: {name} must have shape ({b}, {j}), got {value.shape}"
                )
        for name, value in (
            ("curvature_vector_per_m", curv),
            ("twist_rate_rad_per_m", twist),
            ("axial_strain", axial),
        ):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"strains_batch: {name} must be finite")
        op_axial, op_twist, op_curv, _ = self._batch_operators(arc, calibration)
        out = curv.reshape(b, 2 * j) @ op_curv
        out += axial @ op_axial
        out += twist @ op_twist
        return out


def ideal_strains(
    layout: FiberLayout,
    profile: CurvatureProfile,
    calibration: Calibration,
    gauge_points: int = 5,
) -> np.ndarray:
    """Gauge-averaged ideal strains (M,) µε; one-off form of :meth:`HelixStrainModel.strains`."""
    return HelixStrainModel(layout, gauge_points).strains(profile, calibration)
