"""The oracle: ground truth dressed as an estimate (the upper bound of every ablation)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from estimators.interface import (
    CONTACT_THRESHOLD_N,
    Estimate,
    Estimator,
    gaussian_force_distribution,
)
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.utils.validation import checked_bool


class OracleEstimator(Estimator):
    """Reads the simulator's ground truth; the strains are only checked for shape.

    Args:
        num_nodes: sensing nodes M.
        all_contacts: the force distribution holds every contact (the sum of the paper's
            Gaussians, one at each contact's arc with its force, N), not the dominant one's
            alone. ``force_n`` and ``force_location_mm`` stay the dominant contact's either
            way. This is ``"oracle_contacts"``: the upper bound of an observation that carries
            the force profile of every contact (``force_profile_bins``), which no learned
            estimator is trained to report.
    """

    name = "oracle"

    def __init__(self, num_nodes: int, all_contacts: bool = False) -> None:
        super().__init__(num_nodes)
        self.all_contacts = checked_bool(all_contacts, "all_contacts")

    def estimate(
        self, strains_ue: np.ndarray, truth: Sequence[GroundTruth] | None = None
    ) -> Estimate:
        strains, dead = self.check_strains(strains_ue)
        if truth is None or len(truth) != strains.shape[0]:
            raise ValueError(
                "oracle: needs one GroundTruth per strain row (pass truth=...), got "
                f"{None if truth is None else len(truth)} for {strains.shape[0]} rows"
            )
        arcs = truth[0].node_arc_mm
        force = np.array([t.max_contact_force_n for t in truth])
        location = np.array(
            [t.dominant_contact.arc_mm if t.dominant_contact else 0.0 for t in truth]
        )
        if self.all_contacts:
            distribution = np.stack([_every_contact(t, arcs) for t in truth])
        else:
            distribution = gaussian_force_distribution(force, location, arcs)
        return Estimate(
            curvature_per_m=_stacked([t.curvature_per_m for t in truth]),
            bend_direction_rad=_stacked([t.bend_direction_rad for t in truth]),
            twist_rate_rad_per_m=_stacked([t.twist_rate_rad_per_m for t in truth]),
            node_positions_mm=_stacked([t.node_positions_base_mm for t in truth]),
            tip_mm=_stacked([t.tip_position_base_mm for t in truth]),
            force_distribution_n=distribution,
            force_n=force,
            force_location_mm=location,
            contact=force > CONTACT_THRESHOLD_N,
            dead_gratings=dead,
        )


def _every_contact(truth: GroundTruth, arcs: np.ndarray) -> np.ndarray:
    """(M,) the paper's Gaussian force distribution of each contact in ``truth``, summed (N)."""
    if not truth.contacts:
        return np.zeros(arcs.shape[0])
    force = np.array([c.force_n for c in truth.contacts])
    location = np.array([c.arc_mm for c in truth.contacts])
    return gaussian_force_distribution(force, location, arcs).sum(axis=0)


def _stacked(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)``: a new (B, ...) array (a batch of one without ``stack``'s checks)."""
    return arrays[0][None].copy() if len(arrays) == 1 else np.stack(arrays)
