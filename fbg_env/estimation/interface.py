"""The estimator interface: batched FBG strains in, shape and contact-force estimates out.

The environment owns this seam: it consumes an :class:`Estimator` and observes its
:class:`Estimate`. Every implementation (oracle, model-based, learned, Kalman-smoothed, in the
``estimators`` package) subclasses :class:`Estimator`; ``estimators.interface`` re-exports both.
A single sample is a batch of one. Units: mm, N, 1/m, rad, rad/m, microstrain.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.utils.validation import checked_int

#: Force (N) above which an estimate reports contact.
CONTACT_THRESHOLD_N = 0.02
#: Columns of the actuator rows the envs hand to an estimator that reads the actuators
#: (``Estimator.uses_actuators``): insertion mm, roll rad, tendon bend rad, and the change of
#: each over the last control step (mm, rad, rad; zero after a reset).
ACTUATOR_ROW_COLUMNS = 6


@dataclass(frozen=True)
class Estimate:
    """Shape and force estimates for a batch of B strain vectors at M sensing nodes.

    Attributes:
        curvature_per_m: (B, M) curvature magnitude, 1/m.
        bend_direction_rad: (B, M) bending-plane angle in the material frame, rad.
        twist_rate_rad_per_m: (B, M) material twist rate, rad/m.
        node_positions_mm: (B, M, 3) node positions in the tube base frame, mm.
        tip_mm: (B, 3) distal end of the tube in the tube base frame, mm.
        force_distribution_n: (B, M) contact force spread over the nodes (paper's Gaussian), N.
        force_n: (B,) contact force magnitude, N (NaN where the estimator gives none).
        force_location_mm: (B,) contact location along the tube from its proximal end, mm
            (NaN where none).
        contact: (B,) whether a contact is estimated.
        dead_gratings: (B, M) gratings that were NaN in the input (masked or imputed).
    """

    curvature_per_m: np.ndarray
    bend_direction_rad: np.ndarray
    twist_rate_rad_per_m: np.ndarray
    node_positions_mm: np.ndarray
    tip_mm: np.ndarray
    force_distribution_n: np.ndarray
    force_n: np.ndarray
    force_location_mm: np.ndarray
    contact: np.ndarray
    dead_gratings: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.curvature_per_m.shape[0])

    def row(self, index: int) -> Estimate:
        """Row ``index`` of the batch as a batch of one."""
        if not -self.batch_size <= index < self.batch_size:
            raise IndexError(f"row {index} out of a batch of {self.batch_size}")
        pick = slice(index, index + 1) if index != -1 else slice(index, None)
        return Estimate(**{f.name: getattr(self, f.name)[pick] for f in fields(self)})

    @property
    def has_force(self) -> bool:
        """False for estimators that give shape only (their force fields are NaN)."""
        return bool(np.all(np.isfinite(self.force_n)))


class Estimator(ABC):
    """Turns (B, M) strains (microstrain) into an :class:`Estimate`.

    ``truth`` is passed by the environment so that the oracle can read the ground truth; every
    other estimator must ignore it.
    """

    #: Registry name, e.g. "oracle", "conv1d+kalman".
    name: str = "estimator"
    #: Whether estimates depend on earlier calls (a temporal filter, reset per episode): such an
    #: estimator serves one env, a stateless one may serve a batch of envs in one call (the
    #: native vector env, :mod:`fbg_env.envs.ureteroscope_vector`).
    stateful: bool = False
    #: Whether the estimator expects strains corrected by the in-situ calibration routine
    #: (:mod:`fbg_env.sensing.in_situ_calibration`): the env then runs it on every device,
    #: unless told otherwise (its ``in_situ_calibration`` argument).
    in_situ_strains: bool = False
    #: Whether the estimator also reads the actuator state (what the robot's encoders report:
    #: insertion mm, roll rad, tendon bend rad) beside the strains: the env then calls
    #: :meth:`estimate_with_actuators` with it, which passes it to :meth:`estimate` as
    #: ``actuators``: (B, 6) rows, the state and its change over the last control step
    #: (:data:`ACTUATOR_ROW_COLUMNS`).
    uses_actuators: bool = False
    #: Whether it reads the change columns too (then (B, 3) rows are an error).
    uses_actuator_motion: bool = False

    def __init__(self, num_nodes: int) -> None:
        self.num_nodes = checked_int(num_nodes, "num_nodes", minimum=3)

    @abstractmethod
    def estimate(
        self, strains_ue: np.ndarray, truth: Sequence[GroundTruth] | None = None
    ) -> Estimate:
        """Estimate shape and force from strains of shape (B, M) or (M,), microstrain."""

    def estimate_with_actuators(
        self,
        strains_ue: np.ndarray,
        actuators: np.ndarray | None,
        truth: Sequence[GroundTruth] | None = None,
    ) -> Estimate:
        """:meth:`estimate` of strains (B, M) µε, given the actuator state of each row,
        ``actuators`` (B, 6): insertion mm, roll rad, tendon bend rad and their changes over the
        last control step (mm, rad, rad), or (B, 3), the state alone, for an estimator that
        does not read the changes (``uses_actuator_motion``). An estimator that reads
        it (``uses_actuators``) gets it as ``estimate(strains, truth, actuators=...)`` (None
        there is its clear error); any other is called as ``estimate(strains, truth)`` (None
        is fine), so estimators written before this method need no change."""
        if self.uses_actuators:
            return self.estimate(strains_ue, truth, actuators=actuators)  # type: ignore[call-arg]
        return self.estimate(strains_ue, truth)

    def checked_actuators(self, actuators: np.ndarray | None, batch: int) -> np.ndarray:
        """The actuator rows of ``batch`` rows as a float64 array: (batch, 6) for an estimator
        that reads the changes (``uses_actuator_motion``), else (batch, 3) (the first three
        columns of (batch, 6) rows); a 1-d row for a batch of 1. Raises ValueError when they
        are missing, of another shape or not finite."""

        def wanted() -> str:  # the shape the error messages name (built only for them)
            if self.uses_actuator_motion:
                return (
                    f"({batch}, 6): insertion mm, roll rad, tendon bend rad and their changes "
                    "over the last control step"
                )
            return (
                f"({batch}, 3) or ({batch}, 6): insertion mm, roll rad, tendon bend rad[, their "
                "changes over the last control step]"
            )

        if actuators is None:
            raise ValueError(
                f"{self.name}: reads the actuator state; pass actuators {wanted()} "
                "(Estimator.estimate_with_actuators)"
            )
        values = np.asarray(actuators, dtype=np.float64)
        if values.ndim == 1:
            values = values[None, :]
        allowed: tuple[int, ...] = (ACTUATOR_ROW_COLUMNS,)
        if not self.uses_actuator_motion:
            allowed = (3, ACTUATOR_ROW_COLUMNS)
        if values.ndim != 2 or values.shape[0] != batch or values.shape[1] not in allowed:
            raise ValueError(
                f"{self.name}: actuators must have shape {wanted()}, got {np.shape(actuators)}"
            )
        if not self.uses_actuator_motion:
            values = values[:, :3]
        if not np.isfinite(values).all():
            raise ValueError(f"{self.name}: actuators must be finite")
        return values

    def reset(self) -> None:  # noqa: B027 - stateless estimators need no reset
        """Clear temporal state (start of an episode)."""

    def check_strains(self, strains_ue: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains as a float64 (B, M) array and the (B, M) mask of dead (NaN) gratings.

        Raises ValueError for the wrong shape or infinite values.
        """
        strains = self.checked_strains(strains_ue)
        return strains, np.isnan(strains)

    def checked_strains(self, strains_ue: np.ndarray) -> np.ndarray:
        """:meth:`check_strains` without the dead-grating mask (for a caller that finds the
        NaN itself): the strains as a float64 (B, M) array."""
        strains = np.asarray(strains_ue, dtype=np.float64)
        if strains.ndim == 1:
            strains = strains[None, :]
        if strains.ndim != 2 or strains.shape[1] != self.num_nodes:
            raise ValueError(
                f"{self.name}: strains must have shape (B, {self.num_nodes}) or "
                f"({self.num_nodes},), got {np.shape(strains_ue)}"
            )
        if np.isinf(strains).any():
            raise ValueError(f"{self.name}: strains must not be infinite")
        return strains
