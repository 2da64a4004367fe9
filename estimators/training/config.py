"""The settings (:class:`TrainConfig`) and outcome (:class:`TrainResult`) of training a learned
estimator. Units: µε (strains), 1/m, rad, N, mm.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from estimators.networks import HEADS, KINDS, resolve_hyperparameters
from fbg_env.utils.validation import checked_int

#: What the force-distribution target holds: ``"dominant"``, the paper's Gaussian of the largest
#: contact alone; ``"contacts"``, the upper envelope of one such Gaussian per recorded contact
#: (each with its own force), so its peak is still the dominant contact's place and height.
FORCE_TARGETS = ("dominant", "contacts")

#: How the learning rate moves over training: ``"constant"``, the paper's (Adam at ``lr``
#: throughout); ``"cosine"``, from ``lr`` down to 0 along half a cosine over the
#: ``max_epochs`` epochs, set before every batch (no warm-up, no restarts).
LR_SCHEDULES = ("constant", "cosine")

#: Config fields that may change when resuming (they do not alter the epochs already run).
RESUMABLE_CHANGES = ("max_epochs", "patience", "num_threads")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (defaults: the paper's recipe).

    Attributes:
        kind: encoder, "fc" | "lstm" | "conv1d".
        head: shape head, "paper" (curvature + direction, sigmoid) | "components" (curvature
            vector, tanh).
        lr: Adam learning rate (the start of the schedule).
        lr_schedule: one of :data:`LR_SCHEDULES` (default ``"constant"``, the paper's). With
            ``"cosine"`` the rate reaches 0 at ``max_epochs``, so ``max_epochs`` is part of the
            schedule: it cannot change on resume, and a ``patience`` below ``max_epochs`` may
            stop training before the rate is small.
        weight_decay: Adam weight decay.
        batch_size: samples per step.
        max_epochs: upper bound on epochs.
        patience: early stopping after this many epochs without a better validation loss.
        val_fraction: fraction of the sequences held out for validation.
        seed: seeds the split, the initial weights and the shuffling.
        shape_weight: weight of L_shape.
        force_distribution_weight: weight of the force-distribution MSE.
        force_magnitude_weight: weight of the force-magnitude MSE.
        location_weight: weight of the force-location loss (0 = off, the paper's recipe): over
            the rows with contact, the KL divergence from the target distribution normalised to
            unit sum to the predicted one normalised the same way. It does not scale with the
            force, so a 30 mN contact teaches where it is as much as a 0.4 N one (the MSE of the
            distribution in N / F_max gives it a hundredth of the gradient).
        sigma_nodes: sigma_f of the force distribution in node spacings (paper: 3).
        force_target: the force-distribution target, one of :data:`FORCE_TARGETS`: the
            dominant contact's Gaussian (the paper's) or the envelope of every contact's
            (needs a data set that recorded them, ``StrainDataset.contacts_recorded``). In
            kidneys a second contact of similar force is common (the tip on a wall and the
            shaft on the sheath's lip), and the dominant one's label then jumps between them.
        dead_grating_probability: training augmentation, probability that an input grating is
            replaced by its imputed value 0 (0 = off, the paper's recipe).
        hyperparameters: encoder size overrides (see ``networks.DEFAULT_HYPERPARAMETERS``) and
            options (``networks.OPTIONAL_HYPERPARAMETERS``: ``actuator_inputs`` 1 for a Conv1D
            that also reads the actuator state, 2 for one that also reads its change over the
            last control step).
        num_threads: torch CPU threads during training.
    """

    kind: str = "conv1d"
    head: str = "paper"
    lr: float = 2e-3
    lr_schedule: str = "constant"
    weight_decay: float = 1e-5
    batch_size: int = 256
    max_epochs: int = 300
    patience: int = 30
    val_fraction: float = 0.2
    seed: int = 0
    shape_weight: float = 1.0
    force_distribution_weight: float = 1.0
    force_magnitude_weight: float = 1.0
    location_weight: float = 0.0
    sigma_nodes: float = 3.0
    force_target: str = "dominant"
    dead_grating_probability: float = 0.0
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    num_threads: int = 2

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"TrainConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if self.head not in HEADS:
            raise ValueError(f"TrainConfig.head must be one of {HEADS}, got {self.head!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"TrainConfig.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}"
            )
        if self.force_target not in FORCE_TARGETS:
            raise ValueError(
                f"TrainConfig.force_target must be one of {FORCE_TARGETS}, got "
                f"{self.force_target!r}"
            )
        object.__setattr__(
            self, "hyperparameters", resolve_hyperparameters(self.kind, self.hyperparameters)
        )
        for name, low in (
            ("batch_size", 1), ("max_epochs", 1), ("patience", 1), ("num_threads", 1), ("seed", 0)
        ):  # fmt: skip
            value = checked_int(getattr(self, name), f"TrainConfig.{name}", minimum=low)
            object.__setattr__(self, name, value)
        for name in ("lr", "sigma_nodes"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"TrainConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "weight_decay",
            "shape_weight",
            "force_distribution_weight",
            "force_magnitude_weight",
            "location_weight",
        ):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(
                f"TrainConfig.val_fraction must lie in (0, 1), got {self.val_fraction}"
            )
        if not 0.0 <= self.dead_grating_probability < 1.0:
            raise ValueError(
                "TrainConfig.dead_grating_probability must lie in [0, 1), got "
                f"{self.dead_grating_probability}"
            )

    @property
    def actuator_inputs(self) -> int:
        """What the network reads of the actuators besides the strains (the Conv1D
        hyperparameter ``actuator_inputs``; :mod:`estimators.actuator_inputs`): 0 nothing, 1 the
        state, 2 the state and its change over the last control step."""
        return int(self.hyperparameters.get("actuator_inputs", 0))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def resumable_changes(self) -> tuple[str, ...]:
        """The fields that may differ from a saved run's when this config resumes it:
        :data:`RESUMABLE_CHANGES`, less ``max_epochs`` under the cosine schedule (whose rate
        at every batch depends on it)."""
        if self.lr_schedule == "cosine":
            return tuple(name for name in RESUMABLE_CHANGES if name != "max_epochs")
        return RESUMABLE_CHANGES

    def learning_rate(self, step: int, steps_per_epoch: int) -> float:
        """The learning rate of batch ``step`` (0-based, counted over all epochs) of a run with
        ``steps_per_epoch`` batches an epoch: ``lr`` (constant), or
        ``lr * (1 + cos(pi * step / (max_epochs * steps_per_epoch))) / 2`` (cosine)."""
        step = checked_int(step, "learning_rate: step", minimum=0)
        steps_per_epoch = checked_int(steps_per_epoch, "learning_rate: steps_per_epoch", minimum=1)
        if self.lr_schedule == "constant":
            return self.lr
        total = self.max_epochs * steps_per_epoch
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Rebuild from :meth:`to_dict`; unknown keys raise ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"TrainConfig.from_dict: unknown keys {unknown}")
        return cls(**data)


@dataclass
class TrainResult:
    """Outcome of :func:`train_estimator`.

    Attributes:
        checkpoint_path: the final checkpoint (best validation weights).
        best_epoch: 1-based epoch of the best validation loss.
        epochs_run: epochs completed in total (including those before a resume).
        start_epoch: epochs already completed when this call started (0 unless resumed).
        stopped_early: True if patience ran out before ``max_epochs``.
        initial_val_loss: validation loss of the untrained network.
        best_val_loss: best validation loss.
        history: per epoch ``{"epoch", "train_loss", "val_loss", "val_<term>"...}``.
        metrics: the paper's metrics on the validation split
            (:func:`estimators.evaluation.evaluate`).
        train_time_s: wall time of this call's epochs, s.
        num_train: training rows; num_val: validation rows.
    """

    checkpoint_path: Path
    best_epoch: int
    epochs_run: int
    start_epoch: int
    stopped_early: bool
    initial_val_loss: float
    best_val_loss: float
    history: list[dict[str, float]]
    metrics: dict[str, Any]
    train_time_s: float
    num_train: int
    num_val: int
