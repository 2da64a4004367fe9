"""Training data of the learned estimators: the data set's layout and fingerprint, scaled
inputs and targets, and the weighted losses (shape, force distribution, force magnitude).

Units: µε (strains), 1/m, rad, N, mm; targets are scaled to [0, 1] or [-1, 1].
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import torch
from torch import nn

from estimators.actuator_inputs import actuator_features
from estimators.interface import gaussian_force_distribution
from estimators.networks import ShapeForceNet
from estimators.normalization import Normalization, wrap_angle
from estimators.training.config import FORCE_TARGETS, TrainConfig
from fbg_env.sensing.fiber_layout import FiberLayout


# ---------------------------------------------------------------------- data
def dataset_layout(dataset: Any) -> FiberLayout:
    """The FiberLayout of a StrainDataset (``metadata["layout"]``; default layout if absent).

    Raises ValueError if the layout's node arcs differ from ``dataset.node_arc_mm``.
    """
    stored = dataset.metadata.get("layout") if isinstance(dataset.metadata, dict) else None
    layout = FiberLayout.from_dict(stored) if isinstance(stored, dict) else FiberLayout()
    arcs = np.asarray(dataset.node_arc_mm, dtype=np.float64)
    if arcs.shape != layout.axial_positions_mm.shape or not np.allclose(
        arcs, layout.axial_positions_mm, atol=1e-6
    ):
        raise ValueError(
            "the data set's node_arc_mm do not match its fiber layout "
            f"({'metadata' if stored else 'default FiberLayout()'}); cannot train for it"
        )
    return layout


def dataset_fingerprint(dataset: Any) -> str:
    """SHA-1 of the strains and force labels (detects resuming on other data)."""
    digest = hashlib.sha1()
    for name in ("strains_ue", "curvature_per_m", "force_n", "sequence_id"):
        digest.update(np.ascontiguousarray(getattr(dataset, name)).tobytes())
    return digest.hexdigest()


def force_distribution_target(
    dataset: Any, sigma_nodes: float = 3.0, force_target: str = "dominant"
) -> np.ndarray:
    """The (N, M) force-distribution target of a StrainDataset-like object, N.

    ``"dominant"``: the paper's Gaussian (sigma ``sigma_nodes`` node spacings) of the largest
    contact, zero without contact. ``"contacts"``: the upper envelope (node-wise maximum) of one
    such Gaussian per contact in ``dataset.contact_forces_n`` / ``contact_arcs_mm``, so the peak
    stays at the dominant contact and equals its force while the others keep their own heights.
    """
    if force_target not in FORCE_TARGETS:
        raise ValueError(f"force_target must be one of {FORCE_TARGETS}, got {force_target!r}")
    arcs = np.asarray(dataset.node_arc_mm, dtype=np.float64)
    contact = np.asarray(dataset.contact, dtype=bool)
    if force_target == "dominant":
        force = np.asarray(dataset.force_n, dtype=np.float64)
        location = np.where(contact, dataset.force_location_mm, 0.0)
        magnitude = np.where(contact, force, 0.0)
        return gaussian_force_distribution(magnitude, location, arcs, sigma_nodes)
    if not getattr(dataset, "contacts_recorded", False):
        raise ValueError(
            'force_target="contacts" needs a data set that recorded every contact '
            "(contact_forces_n); this one has the dominant contact only: regenerate it"
        )
    forces = np.where(contact[:, None], dataset.contact_forces_n, 0.0)
    places = np.asarray(dataset.contact_arcs_mm, dtype=np.float64)
    columns = [
        gaussian_force_distribution(forces[:, k], places[:, k], arcs, sigma_nodes)
        for k in range(forces.shape[1])
    ]
    return np.max(columns, axis=0)


def make_targets(
    dataset: Any,
    normalization: Normalization,
    head: str,
    sigma_nodes: float = 3.0,
    force_target: str = "dominant",
    actuator_inputs: int = 0,
) -> dict[str, torch.Tensor]:
    """Scaled inputs and targets (float32 tensors) of a StrainDataset-like object.

    Keys: ``"inputs"`` (N, M) z-scores, ``"curvature"``/``"direction"`` (N, M) in [0, 1] or
    ``"components"`` (N, M, 2) in [-1, 1], ``"force_distribution"`` (N, M) in [0, 1] (N / F_max;
    :func:`force_distribution_target`), ``"force_magnitude"`` (N,) in [0, 1]; with
    ``actuator_inputs`` also ``"actuators"``, the features of each row's actuator state
    (:func:`~estimators.actuator_inputs.actuator_features`): (N, 4) at level 1, (N, 7) at level
    2 (the state and its change over the last control step; ValueError if ``dataset`` does not
    know the change).
    """
    z, _ = normalization.strains.transform(dataset.strains_ue)
    force = np.asarray(dataset.force_n, dtype=np.float64)
    magnitude = np.where(np.asarray(dataset.contact), force, 0.0)
    distribution = force_distribution_target(dataset, sigma_nodes, force_target)
    out = {
        "inputs": z,
        "force_distribution": distribution / normalization.force_scale_n,
        "force_magnitude": normalization.force.transform(magnitude),
    }
    if head == "paper":
        out["curvature"] = normalization.curvature.transform(dataset.curvature_per_m)
        out["direction"] = normalization.direction.transform(wrap_angle(dataset.bend_direction_rad))
    else:
        out["components"] = normalization.components.transform(dataset.curvature_vector_per_m)
    if actuator_inputs == 2:
        if getattr(dataset, "actuator_change", None) is None:
            raise ValueError(
                "make_targets: actuator_inputs 2 reads each row's actuator change over the last "
                "control step, which this data set does not know (rows were dropped from its "
                "trajectories before the change was recorded); subset the whole trajectories "
                "after loading them"
            )
        out["actuators"] = actuator_features(dataset.actuator_rows(), motion=True)
    elif actuator_inputs:
        out["actuators"] = actuator_features(dataset.actuators)
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in out.items()}


def loss_terms(
    outputs: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], config: TrainConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted total loss and its unweighted terms ("shape", "force_distribution",
    "force_magnitude", and "force_location" when ``config.location_weight`` > 0)."""
    mse = nn.functional.mse_loss
    if config.head == "paper":
        shape = mse(outputs["curvature"], targets["curvature"]) + mse(
            outputs["direction"], targets["direction"]
        )
    else:
        shape = 2.0 * mse(outputs["components"], targets["components"])
    terms = {
        "shape": shape,
        "force_distribution": mse(outputs["force_distribution"], targets["force_distribution"]),
        "force_magnitude": mse(outputs["force_magnitude"], targets["force_magnitude"]),
    }
    total = (
        config.shape_weight * terms["shape"]
        + config.force_distribution_weight * terms["force_distribution"]
        + config.force_magnitude_weight * terms["force_magnitude"]
    )
    if config.location_weight > 0:
        terms["force_location"] = location_divergence(
            outputs["force_distribution"], targets["force_distribution"]
        )
        total = total + config.location_weight * terms["force_location"]
    return total, terms


def location_divergence(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean KL divergence (nats) of the (B, M) predicted force distribution from the target,
    each normalised to unit sum, over the rows whose target has contact (0 if none has).

    Scale-free: it scores where the force is, not how large it is (``TrainConfig.location_weight``).
    """
    mass = target.sum(dim=1)
    rows = mass > 0
    if not bool(rows.any()):
        return predicted.sum() * 0.0
    q = target[rows] / mass[rows, None]
    p = predicted[rows]
    p = p / p.sum(dim=1, keepdim=True).clamp_min(1e-12)
    log_ratio = torch.log(q.clamp_min(1e-12)) - torch.log(p.clamp_min(1e-12))
    return (q * log_ratio).sum(dim=1).mean()


def batches(tensors: dict[str, torch.Tensor], index: torch.Tensor, size: int):
    for start in range(0, index.numel(), size):
        rows = index[start : start + size]
        yield {k: v[rows] for k, v in tensors.items()}


def validation_loss(
    network: ShapeForceNet, tensors: dict[str, torch.Tensor], config: TrainConfig
) -> dict[str, float]:
    """Mean validation loss and terms (sample-weighted over chunks of 4096), eval mode."""
    network.eval()
    n = tensors["inputs"].shape[0]
    sums: dict[str, float] = {}
    with torch.no_grad():
        for batch in batches(tensors, torch.arange(n), 4096):
            outputs = network(batch["inputs"], batch.get("actuators"))
            total, terms = loss_terms(outputs, batch, config)
            rows = batch["inputs"].shape[0]
            for key, value in {"loss": total, **terms}.items():
                sums[key] = sums.get(key, 0.0) + float(value) * rows
    return {key: value / n for key, value in sums.items()}
