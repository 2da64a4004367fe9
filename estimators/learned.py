"""The learned estimators (paper III): fc / lstm / conv1d networks behind the Estimator interface.

Pipeline of :meth:`LearnedEstimator.estimate` for (B, M) strains (µε):

1. :meth:`~estimators.interface.Estimator.check_strains` (shape, no inf); dead gratings (NaN) are
   imputed as their training mean (0 after the per-node z-score) and flagged in
   ``Estimate.dead_gratings``.
2. Forward pass of the network (eval mode, ``torch.inference_mode``, CPU).
3. Un-scaling: curvature (1/m) and bending direction (rad) from the min-max heads (``paper``), or
   from the curvature vector ``(kappa cos phi_b, kappa sin phi_b)`` (``components``:
   ``kappa = |c|``, ``phi_b = atan2(c_y, c_x)``). The networks predict no twist: the twist rate is
   reported as 0 (as for the model-based estimator) and the shape integrated without it.
4. Shape: :func:`~estimators.shape_integration.integrate_shape` from the node arcs of the sensor
   layout (``layout.axial_positions_mm``) to the tip (``layout.tube_length_mm``).
5. Force: distribution = head output times F_max (N); magnitude from its own head (N); location =
   arc (mm) of the node where the distribution peaks (the paper's argmax). At or below
   :data:`~estimators.interface.CONTACT_THRESHOLD_N` there is no contact: location 0 (the data
   sets' convention) and ``contact`` False.

Units: µε, 1/m, rad, mm, N.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from estimators.actuator_inputs import actuator_features
from estimators.checkpoints import load_checkpoint
from estimators.compiled_network import MAX_COMPILED_BATCH, compile_network, prediction
from estimators.interface import CONTACT_THRESHOLD_N, Estimate, Estimator
from estimators.networks import ShapeForceNet, build_network
from estimators.normalization import Normalization
from estimators.shape_integration import ShapeIntegrator
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sim.ground_truth import GroundTruth


def flush_denormal_weights(network: torch.nn.Module) -> int:
    """Zero the weights below float32's normal range (|w| < 1.2e-38; weight decay leaves
    thousands of them) in place; returns how many.

    A denormal operand makes a CPU multiply-add take ~100x its time: the batch-1024 forward of a
    shipped Conv1D ran 1.5-2.9x faster without them (``benchmarks/bench_estimators.py``). A
    product of such a weight with an activation is below every sum's rounding unit, so no output
    changes (tested). Applied to loaded checkpoints only, never to a network in training.
    """
    count = 0
    with torch.no_grad():
        for parameter in network.parameters():
            tiny = (parameter.abs() < torch.finfo(torch.float32).tiny) & (parameter != 0)
            count += int(tiny.sum())
            parameter[tiny] = 0.0
    return count


class LearnedEstimator(Estimator):
    """A trained :class:`~estimators.networks.ShapeForceNet` behind the Estimator interface.

    Args:
        checkpoint: a file written by :func:`estimators.checkpoints.save_checkpoint` (e.g. by
            :func:`estimators.training.train_estimator`).
        expected_layout: if given, the checkpoint must have been trained for this sensor layout
            (ValueError naming the differing fields otherwise).

    Raises:
        FileNotFoundError: no such checkpoint.
        ValueError: corrupt checkpoint, other format version, layout mismatch, or weights that do
            not fit the recorded network.
    """

    name = "learned"

    def __init__(
        self,
        checkpoint: str | os.PathLike[str],
        expected_layout: FiberLayout | None = None,
        torch_threads: int | None = 1,
    ) -> None:
        """Load ``checkpoint``. ``torch_threads`` sets torch's (process-wide) intra-op threads:
        1 is fastest for the small batches of an env step (measured here: 1.1 ms vs 3.3 ms per
        Conv1D estimate with 2 threads, far worse on a loaded machine); None leaves it alone."""
        if torch_threads is not None:
            torch.set_num_threads(int(torch_threads))
        content = load_checkpoint(checkpoint, expected_layout)
        spec = content["network"]
        where = f"LearnedEstimator({checkpoint})"
        try:
            network = build_network(
                spec["kind"], int(spec["num_nodes"]), spec["head"], **spec["hyperparameters"]
            )
            network.load_state_dict(content["model_state"], strict=True)
            flush_denormal_weights(network)
            normalization = Normalization.from_dict(content["normalization"])
        except (RuntimeError, ValueError, KeyError, TypeError) as error:
            raise ValueError(
                f"{where}: the checkpoint does not fit its network ({error})"
            ) from error
        self._setup(
            network, normalization, FiberLayout.from_dict(content["layout"]), str(spec["kind"])
        )
        self.checkpoint_path = Path(checkpoint)
        self.metrics: dict[str, Any] = dict(content.get("metrics", {}))
        self.in_situ_strains = bool(content.get("in_situ_strains", False))
        self.freeze()

    @classmethod
    def from_parts(
        cls,
        network: ShapeForceNet,
        normalization: Normalization,
        layout: FiberLayout,
        kind: str = "learned",
    ) -> LearnedEstimator:
        """An estimator around an in-memory network (used during training)."""
        estimator = cls.__new__(cls)
        estimator._setup(network, normalization, layout, kind)
        estimator.checkpoint_path = None
        estimator.metrics = {}
        return estimator

    def _setup(
        self, network: ShapeForceNet, normalization: Normalization, layout: FiberLayout, kind: str
    ) -> None:
        super().__init__(layout.num_samples)
        if network.num_nodes != layout.num_samples:
            raise ValueError(
                f"LearnedEstimator: network has {network.num_nodes} nodes, layout "
                f"{layout.num_samples}"
            )
        if normalization.strains.num_nodes != layout.num_samples:
            raise ValueError(
                f"LearnedEstimator: normalisation has {normalization.strains.num_nodes} nodes, "
                f"layout {layout.num_samples}"
            )
        self.network = network.eval()
        self.uses_actuators = network.uses_actuators
        self.uses_actuator_motion = network.uses_actuator_motion
        for parameter in self.network.parameters():
            parameter.requires_grad_(False)
        self.normalization = normalization
        self.layout = layout
        self.kind = kind
        self.head = network.head
        self.node_arc_mm = np.array(layout.axial_positions_mm, dtype=np.float64)
        self.tip_arc_mm = float(layout.tube_length_mm)
        self._shape = ShapeIntegrator(self.node_arc_mm, self.tip_arc_mm)
        self._compiled = None

    def freeze(self) -> LearnedEstimator:
        """Evaluate small batches (up to ``MAX_COMPILED_BATCH``) with a compiled snapshot of the
        current weights (:mod:`estimators.compiled_network`; FC and Conv1D, same values to
        float32 rounding). Loaded checkpoints are frozen; call again after changing weights."""
        self._compiled = compile_network(
            self.network, self.normalization, self.node_arc_mm, CONTACT_THRESHOLD_N
        )
        return self

    # ------------------------------------------------------------------ stages
    def forward_scaled(
        self, z_scores: np.ndarray, features: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """Network outputs (scaled units, float32 numpy) of (B, M) z-scored float32 strains
        (and, for a network that reads them, the (B, 4) or (B, 7) actuator ``features`` of
        :func:`~estimators.actuator_inputs.actuator_features`)."""
        with torch.inference_mode():
            z = torch.from_numpy(np.ascontiguousarray(z_scores, np.float32))
            a = None if features is None else torch.from_numpy(np.ascontiguousarray(features))
            out = self.network(z, a)
        return {k: v.numpy() for k, v in out.items()}

    def _features(self, actuators: np.ndarray | None, batch: int) -> np.ndarray | None:
        """The actuator features of a network that reads them (None for one that does not;
        ValueError when they are needed and missing or malformed)."""
        if not self.uses_actuators:
            return None
        rows = self.checked_actuators(actuators, batch)
        return actuator_features(rows, motion=self.uses_actuator_motion)

    def predict(
        self, strains_ue: np.ndarray, actuators: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """Everything but the shape: curvature (B, M) 1/m, direction (B, M) rad, force
        distribution (B, M) N, force (B,) N, location (B,) mm, contact (B,), dead (B, M).
        ``actuators`` (B, 6) or (B, 3): insertion mm, roll rad, bend rad (and their changes over
        the last control step, which a network with ``uses_actuator_motion`` needs), for a
        network that reads them (``uses_actuators``), ignored otherwise."""
        strains, _ = self.check_strains(strains_ue)
        features = self._features(actuators, strains.shape[0])
        if self._compiled is not None and strains.shape[0] <= MAX_COMPILED_BATCH:
            return self._compiled.predict(strains, features)
        z, dead = self.normalization.strains.transform(strains)
        out = self.forward_scaled(z, features)
        norm = self.normalization
        if self.head == "paper":
            kappa = np.maximum(norm.curvature.inverse(out["curvature"]), 0.0)
            phi = norm.direction.inverse(out["direction"])
        else:
            vector = norm.components.inverse(out["components"])
            kappa = np.hypot(vector[..., 0], vector[..., 1])
            phi = np.arctan2(vector[..., 1], vector[..., 0])
        distribution = out["force_distribution"].astype(np.float64) * norm.force_scale_n
        force = np.maximum(norm.force.inverse(out["force_magnitude"]), 0.0)
        contact = force > CONTACT_THRESHOLD_N
        location = np.where(contact, self.node_arc_mm[np.argmax(distribution, axis=1)], 0.0)
        return prediction(kappa, phi, distribution, force, location, contact, dead)

    # ------------------------------------------------------------------ Estimator API
    def estimate(
        self,
        strains_ue: np.ndarray,
        truth: Sequence[GroundTruth] | None = None,
        actuators: np.ndarray | None = None,
    ) -> Estimate:
        """Shape and force of (B, M) or (M,) strains in µε; ``truth`` is ignored.
        ``actuators`` (B, 6) or (B, 3) (as :meth:`predict`) is needed by a network that reads
        them (``uses_actuators``: ValueError without it) and ignored by the others."""
        if self._compiled is not None:
            strains = self.checked_strains(strains_ue)
            if strains.shape[0] <= MAX_COMPILED_BATCH:
                features = self._features(actuators, strains.shape[0])
                return self._compiled.estimate(strains, self._shape.cell_lengths_mm, features)
        p = self.predict(strains_ue, actuators)
        kappa, phi = p["curvature_per_m"], p["bend_direction_rad"]
        twist = np.zeros_like(kappa)
        nodes, tip = self._shape(kappa, phi, twist)
        return Estimate(
            curvature_per_m=kappa,
            bend_direction_rad=phi,
            twist_rate_rad_per_m=twist,
            node_positions_mm=nodes,
            tip_mm=tip,
            force_distribution_n=p["force_distribution_n"],
            force_n=p["force_n"],
            force_location_mm=p["force_location_mm"],
            contact=p["contact"],
            dead_gratings=p["dead_gratings"],
        )


__all__ = ["LearnedEstimator"]
