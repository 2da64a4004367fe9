"""Model-based shape estimation from the helical single-core FBG (the paper's section II-B).

Each grating i measures (see :mod:`fbg_env.sensing.strain_model`, gauge-averaged)::

    eps_i = A_i c_x + B_i c_y + eps0

where ``(c_x, c_y)`` is the curvature vector (1/m) of :mod:`fbg_env.sim.ground_truth` at the
grating,
``A_i, B_i`` (µε per 1/m) are the grating's sensitivities to it and ``eps0`` (µε) is a strain bias
that collects everything the bend does not explain: axial strain, twist (``eta r_t tau sin(psi)
cos(psi)``) and temperature. This is the paper's eq. 3,
``eps_i = -kappa r sin(phi + alpha_i) + eps_0``, written in the linear unknowns
``(kappa cos(phi_b), kappa sin(phi_b), eps0)``. With one core per cross-section, three
consecutive gratings (about 37 deg apart around the tube with the default layout) give three
equations for the three unknowns, assumed constant over the triplet: node s uses gratings
(s-1, s, s+1), the two end nodes the nearest full triplet.

The sensitivities are computed from the *nominal* calibration (the design drawing: equal strain
transfer, no angle errors) and include the gauge average of each grating with the same quadrature
points and weights as :class:`~fbg_env.sensing.strain_model.HelixStrainModel`. Noise-free strains of
the
nominal device under a constant bend are therefore inverted exactly (to rounding); a manufactured
device (:meth:`Calibration.sample`) differs grating by grating, which the model cannot know: that
is the error the paper attributes to model-based sensing.

Limitations (by construction, documented rather than hidden):

* Twist is not observable: a twist rate adds the same strain to every grating of a triplet, exactly
  like an axial strain or a temperature change, so it disappears into ``eps0``. The estimate reports
  a twist rate of 0 and integrates the shape without twist.
* No force: the paper's model-based method gives shape only; the force fields are NaN ("not
  available") and ``contact`` is False.
* Spatial resolution is that of a triplet (~6 mm of tube); curvature varying within it is smeared.

Dead gratings (NaN strains): for each node the solver uses the three *valid* gratings nearest to
the node (by index; ties go to the proximal side) instead of the consecutive triplet, with the
3x3 system built and solved for that row (pseudo-inverse, so a degenerate choice still gives a
finite least-norm answer). No value is imputed and no NaN reaches the output. A row with fewer
than three valid gratings cannot be inverted at all: its curvature is reported as 0 (straight).
Dead gratings are flagged in ``Estimate.dead_gratings``.

Units: mm, 1/m, rad, µε.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from estimators.interface import Estimate, Estimator
from estimators.shape_integration import ShapeIntegrator
from fbg_env.sensing.calibration import Calibration
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.strain_model import helix_strain
from fbg_env.sim.ground_truth import GroundTruth

#: Relative condition-number limit above which a consecutive triplet is rejected at construction.
_MAX_CONDITION = 1e8


def triplet_indices(num_gratings: int) -> np.ndarray:
    """(M, 3) grating indices of each node's triplet: (s-1, s, s+1); at the ends the nearest one."""
    if num_gratings < 3:
        raise ValueError(f"the triplet method needs >= 3 gratings, got {num_gratings}")
    start = np.clip(np.arange(num_gratings) - 1, 0, num_gratings - 3)
    return start[:, None] + np.arange(3)[None, :]


def grating_sensitivities(
    layout: FiberLayout, calibration: Calibration, gauge_points: int = 5
) -> np.ndarray:
    """(M, 2) gauge-averaged strain per unit curvature vector component, µε per 1/m.

    Column 0 is d eps_i / d c_x, column 1 d eps_i / d c_y, from
    :func:`fbg_env.sensing.strain_model.helix_strain` averaged over the gauge with the layout's
    Gauss-Legendre points and weights (the sensor's own quadrature).
    """
    calibration.check_layout(layout)
    _, angles = layout.gauge_points(gauge_points)  # (M, P)
    weights = layout.gauge_weights(gauge_points)  # (P,)
    theta = angles + calibration.angle_offset_rad[:, None]
    eta = np.broadcast_to(calibration.transfer[:, None], theta.shape)
    columns = []
    for unit in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        point = helix_strain(
            layout,
            np.broadcast_to(unit, (*theta.shape, 2)),
            0.0,
            0.0,
            theta,
            eta,
            calibration.poisson_ratio,
        )
        columns.append(point @ weights)
    return np.stack(columns, axis=-1)


class ModelBasedEstimator(Estimator):
    """The paper's triplet method (II-B): curvature vector and strain bias per node, then shape.

    Args:
        layout: fiber geometry (default :class:`FiberLayout()`); the nodes are its gratings, at
            ``layout.axial_positions_mm`` (mm from the proximal tube end).
        calibration: the calibration the model *assumes*; default the nominal one
            (``Calibration.nominal(layout)``). Real devices differ; that is the point.
        tip_arc_mm: arc position of the tube tip, mm (default ``layout.tube_length_mm``, 120).
        gauge_points: quadrature points per gauge; keep equal to the sensor's (5) for an exact
            inversion of the nominal device.

    Raises:
        ValueError: a triplet of consecutive gratings is (numerically) singular, e.g. a pitch
            that puts three consecutive gratings at the same angle.
    """

    name = "model"

    def __init__(
        self,
        layout: FiberLayout | None = None,
        calibration: Calibration | None = None,
        tip_arc_mm: float | None = None,
        gauge_points: int = 5,
    ) -> None:
        layout = FiberLayout() if layout is None else layout
        if not isinstance(layout, FiberLayout):
            raise ValueError(f"ModelBasedEstimator: layout must be a FiberLayout, got {layout!r}")
        super().__init__(layout.num_samples)
        calibration = Calibration.nominal(layout) if calibration is None else calibration
        if not isinstance(calibration, Calibration):
            raise ValueError(
                f"ModelBasedEstimator: calibration must be a Calibration, got {calibration!r}"
            )
        calibration.check_layout(layout)
        self.layout = layout
        self.calibration = calibration
        self.node_arc_mm = np.array(layout.axial_positions_mm, dtype=np.float64)
        self.tip_arc_mm = float(layout.tube_length_mm if tip_arc_mm is None else tip_arc_mm)
        if not self.tip_arc_mm >= self.node_arc_mm[-1]:
            raise ValueError(
                f"tip_arc_mm={self.tip_arc_mm} must be >= the last node "
                f"({self.node_arc_mm[-1]:.3f} mm)"
            )
        self._shape = ShapeIntegrator(self.node_arc_mm, self.tip_arc_mm)
        m = self.num_nodes
        # Rows [A_i, B_i, 1] of every grating: (M, 3).
        self._design = np.column_stack(
            [grating_sensitivities(layout, calibration, gauge_points), np.ones(m)]
        )
        self._triplets = triplet_indices(m)  # (M, 3)
        systems = self._design[self._triplets]  # (M, 3, 3)
        condition = np.linalg.cond(systems)
        if not np.all(np.isfinite(condition)) or np.any(condition > _MAX_CONDITION):
            worst = int(np.nanargmax(np.where(np.isfinite(condition), condition, np.inf)))
            raise ValueError(
                f"ModelBasedEstimator: the triplet of node {worst} is singular (condition "
                f"{condition[worst]:.3g}); the layout puts its gratings at (nearly) one angle"
            )
        self._inverse = np.linalg.inv(systems)  # (M, 3, 3)

    # ------------------------------------------------------------------ solving
    def solve(self, strains_ue: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Curvature vectors (B, M, 2) 1/m, strain bias eps0 (B, M) µε and the dead mask (B, M).

        Raises ValueError for the wrong shape or infinite strains.
        """
        strains, dead = self.check_strains(strains_ue)
        solution = np.einsum("mkj,bmj->bmk", self._inverse, strains[:, self._triplets])
        faulty = np.flatnonzero(dead.any(axis=1))
        if faulty.size:
            solution[faulty] = self._solve_with_dead(strains[faulty], dead[faulty])
        return solution[..., :2], solution[..., 2], dead

    def _solve_with_dead(self, strains: np.ndarray, dead: np.ndarray) -> np.ndarray:
        """(R, M, 3) solutions of rows with dead gratings, each node from its 3 nearest valid."""
        m = strains.shape[1]
        node = np.arange(m)
        # Index distance, ties to the proximal side; dead gratings never chosen.
        distance = np.abs(node[None, :] - node[:, None]) + 1e-3 * node[None, :] / m  # (M, M)
        distance = np.where(dead[:, None, :], np.inf, distance[None])  # (R, M, M)
        chosen = np.argpartition(distance, 2, axis=-1)[..., :3]  # (R, M, 3)
        systems = self._design[chosen]  # (R, M, 3, 3)
        values = np.take_along_axis(
            np.nan_to_num(strains)[:, None, :].repeat(m, axis=1), chosen, axis=-1
        )
        solution = np.einsum("rmkj,rmj->rmk", np.linalg.pinv(systems), values)
        too_few = (~dead).sum(axis=1) < 3
        solution[too_few] = 0.0
        return solution

    # ------------------------------------------------------------------ Estimator API
    def estimate(
        self, strains_ue: np.ndarray, truth: Sequence[GroundTruth] | None = None
    ) -> Estimate:
        """Shape estimate of (B, M) or (M,) strains in µε; ``truth`` is ignored."""
        curvature_vector, _, dead = self.solve(strains_ue)
        kappa = np.hypot(curvature_vector[..., 0], curvature_vector[..., 1])
        phi = np.arctan2(curvature_vector[..., 1], curvature_vector[..., 0])
        twist = np.zeros_like(kappa)
        nodes, tip = self._shape(kappa, phi, twist)
        batch = kappa.shape[0]
        return Estimate(
            curvature_per_m=kappa,
            bend_direction_rad=phi,
            twist_rate_rad_per_m=twist,
            node_positions_mm=nodes,
            tip_mm=tip,
            force_distribution_n=np.full_like(kappa, np.nan),
            force_n=np.full(batch, np.nan),
            force_location_mm=np.full(batch, np.nan),
            contact=np.zeros(batch, dtype=bool),
            dead_gratings=dead,
        )
