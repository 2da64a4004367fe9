"""Training of the learned estimators (paper III and IV-A), resumable and reproducible.

Recipe (paper): Adam, lr 2e-3, weight decay 1e-5, batch 256, 80/20 split (here by *sequence*, via
``StrainDataset.split``, so no dynamic trajectory leaks into validation), losses

* ``L_shape = MSE(kappa) + MSE(phi_b)`` on min-max-scaled targets (``head="paper"``; phi_b
  wrapped to (-pi, pi] first, so that the in-plane bends' -pi and pi are one label), or
  ``MSE(c_x) + MSE(c_y)`` on max-abs-scaled curvature-vector targets (``head="components"``);
* ``L_force = MSE(force distribution / F_max) + MSE(min-max-scaled force magnitude)``, the
  distribution being the paper's Gaussian with sigma_f = 3 node spacings;

summed with :class:`TrainConfig` weights. The paper gives no epoch count; here training runs at most
``max_epochs`` and stops early when the validation loss has not improved for ``patience`` epochs;
the best-validation weights are kept.

Reproducibility: ``torch.manual_seed(seed)`` before the network is built (initial weights) and a
separate seeded ``torch.Generator`` for the shuffling (one ``randperm`` per epoch over in-memory
tensors: the same permutation a ``DataLoader(shuffle=True, generator=...)`` would draw, without
its per-sample collation overhead). Same seed, same data, same thread count -> identical weights.

Files: ``out_path`` gets the final checkpoint (best weights, no optimizer state, validation
metrics). During training ``<stem>.latest.pt`` beside it holds the latest state after every epoch
(weights, optimizer, shuffling-generator state, best weights so far, history); with ``resume``
an interrupted run continues from it bit-for-bit. It is removed after a successful run unless
``keep_latest``. All writes are atomic.

Units: µε (strains), 1/m, rad, N, mm.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import hashlib
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from estimators.checkpoints import load_checkpoint, save_checkpoint
from estimators.evaluation import evaluate
from estimators.interface import gaussian_force_distribution
from estimators.learned import LearnedEstimator
from estimators.networks import HEADS, KINDS, ShapeForceNet, build_network, resolve_hyperparameters
from estimators.normalization import Normalization, wrap_angle
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.utils.cli_args import non_negative_int, positive_int

#: Config fields that may change when resuming (they do not alter the epochs already run).
_RESUMABLE_CHANGES = ("max_epochs", "patience", "num_threads")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (defaults: the paper's recipe).

    Attributes:
        kind: encoder, "fc" | "lstm" | "conv1d".
        head: shape head, "paper" (curvature + direction, sigmoid) | "components" (curvature
            vector, tanh).
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        batch_size: samples per step.
        max_epochs: upper bound on epochs.
        patience: early stopping after this many epochs without a better validation loss.
        val_fraction: fraction of the sequences held out for validation.
        seed: seeds the split, the initial weights and the shuffling.
        shape_weight: weight of L_shape.
        force_distribution_weight: weight of the force-distribution MSE.
        force_magnitude_weight: weight of the force-magnitude MSE.
        sigma_nodes: sigma_f of the force distribution in node spacings (paper: 3).
        dead_grating_probability: training augmentation, probability that an input grating is
            replaced by its imputed value 0 (0 = off, the paper's recipe).
        hyperparameters: encoder size overrides (see ``networks.DEFAULT_HYPERPARAMETERS``).
        num_threads: torch CPU threads during training.
    """

    kind: str = "conv1d"
    head: str = "paper"
    lr: float = 2e-3
    weight_decay: float = 1e-5
    batch_size: int = 256
    max_epochs: int = 300
    patience: int = 30
    val_fraction: float = 0.2
    seed: int = 0
    shape_weight: float = 1.0
    force_distribution_weight: float = 1.0
    force_magnitude_weight: float = 1.0
    sigma_nodes: float = 3.0
    dead_grating_probability: float = 0.0
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    num_threads: int = 2

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"TrainConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if self.head not in HEADS:
            raise ValueError(f"TrainConfig.head must be one of {HEADS}, got {self.head!r}")
        object.__setattr__(
            self, "hyperparameters", resolve_hyperparameters(self.kind, self.hyperparameters)
        )
        for name in ("batch_size", "max_epochs", "patience", "num_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be an int >= 1, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"TrainConfig.seed must be an int >= 0, got {self.seed!r}")
        for name in ("lr", "sigma_nodes"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"TrainConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "weight_decay",
            "shape_weight",
            "force_distribution_weight",
            "force_magnitude_weight",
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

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
        metrics: the paper's metrics on the validation split (:func:`evaluation.evaluate`).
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


def make_targets(
    dataset: Any, normalization: Normalization, head: str, sigma_nodes: float = 3.0
) -> dict[str, torch.Tensor]:
    """Scaled inputs and targets (float32 tensors) of a StrainDataset-like object.

    Keys: ``"inputs"`` (N, M) z-scores, ``"curvature"``/``"direction"`` (N, M) in [0, 1] or
    ``"components"`` (N, M, 2) in [-1, 1], ``"force_distribution"`` (N, M) in [0, 1] (N / F_max),
    ``"force_magnitude"`` (N,) in [0, 1].
    """
    z, _ = normalization.strains.transform(dataset.strains_ue)
    arcs = np.asarray(dataset.node_arc_mm, dtype=np.float64)
    force = np.asarray(dataset.force_n, dtype=np.float64)
    location = np.where(np.asarray(dataset.contact), dataset.force_location_mm, 0.0)
    magnitude = np.where(np.asarray(dataset.contact), force, 0.0)
    distribution = gaussian_force_distribution(magnitude, location, arcs, sigma_nodes)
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
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in out.items()}


def loss_terms(
    outputs: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], config: TrainConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted total loss and its unweighted terms ("shape", "force_distribution",
    "force_magnitude")."""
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
    return total, terms


def _batches(tensors: dict[str, torch.Tensor], index: torch.Tensor, size: int):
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
        for batch in _batches(tensors, torch.arange(n), 4096):
            total, terms = loss_terms(network(batch["inputs"]), batch, config)
            rows = batch["inputs"].shape[0]
            for key, value in {"loss": total, **terms}.items():
                sums[key] = sums.get(key, 0.0) + float(value) * rows
    return {key: value / n for key, value in sums.items()}


# ---------------------------------------------------------------------- training
def latest_path(out_path: str | Path) -> Path:
    """The resumable latest-state checkpoint beside ``out_path``: ``<stem>.latest.pt``."""
    out = Path(out_path)
    return out.with_name(f"{out.stem}.latest.pt")


def _check_resumable(saved: dict[str, Any], config: TrainConfig, fingerprint: str, where: Path):
    old = saved["config"]
    new = config.to_dict()
    differing = [
        f"{k}: {old.get(k)!r} -> {new[k]!r}"
        for k in new
        if k not in _RESUMABLE_CHANGES and old.get(k) != new[k]
    ]
    if differing:
        raise ValueError(
            f"cannot resume from {where}: it was trained with another configuration ("
            + "; ".join(differing)
            + "); pass resume=False (CLI: --no-resume) or delete it"
        )
    if saved.get("training_state", {}).get("dataset_fingerprint") != fingerprint:
        raise ValueError(
            f"cannot resume from {where}: it was trained on other data; pass resume=False "
            "(CLI: --no-resume) or delete it"
        )


def train_estimator(
    dataset: Any,
    config: TrainConfig,
    out_path: str | Path,
    resume: bool = True,
    progress: bool = True,
    keep_latest: bool = False,
) -> TrainResult:
    """Train a learned estimator on ``dataset`` (a StrainDataset) and write its checkpoint.

    Args:
        dataset: labelled strains; split by sequence into train / validation
            (``1 - val_fraction`` / ``val_fraction``) with ``np.random.default_rng(seed)``.
        config: the :class:`TrainConfig`.
        out_path: final checkpoint (``.pt``); ``<stem>.latest.pt`` beside it while training.
        resume: continue from an existing ``<stem>.latest.pt`` (same config except
            max_epochs / patience / num_threads, same data; ValueError otherwise).
        progress: show a tqdm bar over epochs.
        keep_latest: keep ``<stem>.latest.pt`` after success (e.g. to extend training later).

    Returns:
        A :class:`TrainResult`; the validation metrics are also stored in the checkpoint.
    """
    from tqdm.auto import tqdm

    out_path = Path(out_path)
    if not isinstance(config, TrainConfig):
        raise ValueError(f"train_estimator: config must be a TrainConfig, got {config!r}")
    layout = dataset_layout(dataset)
    if len(dataset) < 2:
        raise ValueError(f"train_estimator: need >= 2 samples, got {len(dataset)}")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        train_set, val_set = dataset.split(
            1.0 - config.val_fraction, np.random.default_rng(config.seed)
        )
        if len(train_set) == 0 or len(val_set) == 0:
            raise ValueError(
                "train_estimator: the split left an empty side (need >= 2 sequences); got "
                f"{len(train_set)} train / {len(val_set)} validation rows"
            )
        normalization = Normalization.fit(train_set)
        train_t = make_targets(train_set, normalization, config.head, config.sigma_nodes)
        val_t = make_targets(val_set, normalization, config.head, config.sigma_nodes)

        torch.manual_seed(config.seed)
        network = build_network(
            config.kind, layout.num_samples, config.head, **config.hyperparameters
        )
        optimizer = torch.optim.Adam(
            network.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        generator = torch.Generator().manual_seed(config.seed)
        fingerprint = dataset_fingerprint(dataset)
        latest = latest_path(out_path)
        state: dict[str, Any] = {
            "epoch": 0,
            "best_val_loss": math.inf,
            "best_epoch": 0,
            "bad_epochs": 0,
            "history": [],
            "initial_val_loss": validation_loss(network, val_t, config)["loss"],
            "dataset_fingerprint": fingerprint,
        }
        best_state = copy.deepcopy(network.state_dict())
        if resume and latest.is_file():
            saved = load_checkpoint(latest, expected_layout=layout)
            _check_resumable(saved, config, fingerprint, latest)
            network.load_state_dict(saved["model_state"])
            optimizer.load_state_dict(saved["optimizer_state"])
            training_state = saved["training_state"]
            generator.set_state(training_state["generator_state"])
            best_state = training_state["best_model_state"]
            state.update(
                {k: training_state[k] for k in state if k in training_state},
                epoch=int(saved["epoch"]),
            )
        start_epoch = int(state["epoch"])
        n_train = train_t["inputs"].shape[0]
        started = time.perf_counter()
        bar = tqdm(
            total=config.max_epochs,
            initial=min(start_epoch, config.max_epochs),
            desc=f"train {config.kind}/{config.head}",
            unit="epoch",
            disable=not progress,
        )
        stopped_early = state["bad_epochs"] >= config.patience
        with contextlib.closing(bar):
            while state["epoch"] < config.max_epochs and not stopped_early:
                network.train()
                permutation = torch.randperm(n_train, generator=generator)
                train_sum = 0.0
                for batch in _batches(train_t, permutation, config.batch_size):
                    inputs = batch["inputs"]
                    if config.dead_grating_probability > 0.0:
                        keep = torch.rand(inputs.shape, generator=generator)
                        inputs = inputs * (keep >= config.dead_grating_probability)
                    loss, _ = loss_terms(network(inputs), batch, config)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    train_sum += float(loss.detach()) * inputs.shape[0]
                val = validation_loss(network, val_t, config)
                state["epoch"] += 1
                record = {"epoch": state["epoch"], "train_loss": train_sum / n_train}
                record.update({f"val_{k}": v for k, v in val.items()})
                state["history"].append(record)
                if val["loss"] < state["best_val_loss"]:
                    state.update(best_val_loss=val["loss"], best_epoch=state["epoch"], bad_epochs=0)
                    best_state = copy.deepcopy(network.state_dict())
                else:
                    state["bad_epochs"] += 1
                stopped_early = state["bad_epochs"] >= config.patience
                save_checkpoint(
                    latest,
                    network.state_dict(),
                    config.to_dict(),
                    normalization.to_dict(),
                    layout,
                    {"val_loss": val["loss"]},
                    optimizer_state=optimizer.state_dict(),
                    epoch=state["epoch"],
                    extra={
                        "training_state": {
                            **state,
                            "generator_state": generator.get_state(),
                            "best_model_state": best_state,
                        }
                    },
                )
                bar.update(1)
                bar.set_postfix(
                    train=f"{record['train_loss']:.4f}",
                    val=f"{val['loss']:.4f}",
                    best=state["best_epoch"],
                )
        train_time = time.perf_counter() - started

        network.load_state_dict(best_state)
        network.eval()
        estimator = LearnedEstimator.from_parts(network, normalization, layout, config.kind)
        metrics = evaluate(estimator, val_set)
        metrics.update(
            best_val_loss=state["best_val_loss"],
            best_epoch=state["best_epoch"],
            epochs_run=state["epoch"],
            num_train=len(train_set),
            num_val=len(val_set),
        )
        save_checkpoint(
            out_path,
            network.state_dict(),
            config.to_dict(),
            normalization.to_dict(),
            layout,
            metrics,
            epoch=state["best_epoch"],
            extra={"history": state["history"], "train_time_s": train_time},
        )
        if not keep_latest:
            latest.unlink(missing_ok=True)
    finally:
        torch.set_num_threads(previous_threads)
    return TrainResult(
        checkpoint_path=out_path,
        best_epoch=int(state["best_epoch"]),
        epochs_run=int(state["epoch"]),
        start_epoch=start_epoch,
        stopped_early=bool(stopped_early and state["epoch"] < config.max_epochs),
        initial_val_loss=float(state["initial_val_loss"]),
        best_val_loss=float(state["best_val_loss"]),
        history=list(state["history"]),
        metrics=metrics,
        train_time_s=train_time,
        num_train=len(train_set),
        num_val=len(val_set),
    )


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """The ``fbg train-estimator`` argument parser."""
    defaults = TrainConfig()
    parser = argparse.ArgumentParser(
        prog="fbg train-estimator",
        description="Train a learned shape/force estimator (paper Sec. III) on a strain data set.",
    )
    parser.add_argument("--kind", required=True, choices=KINDS, help="encoder")
    parser.add_argument("--data", required=True, type=Path, help="StrainDataset file (.npz)")
    parser.add_argument("--out", required=True, type=Path, help="output checkpoint (.pt)")
    parser.add_argument("--head", choices=HEADS, default="paper", help="shape head variant")
    parser.add_argument(
        "--epochs", type=positive_int, default=defaults.max_epochs, help="maximum epochs"
    )
    parser.add_argument(
        "--patience", type=positive_int, default=defaults.patience, help="early-stop patience"
    )
    parser.add_argument("--seed", type=non_negative_int, default=defaults.seed, help="seed")
    parser.add_argument("--batch-size", type=positive_int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr, help="Adam learning rate")
    parser.add_argument(
        "--threads", type=positive_int, default=defaults.num_threads, help="torch CPU threads"
    )
    parser.add_argument("--no-resume", action="store_true", help="ignore a <out>.latest.pt")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main_train(argv: Sequence[str] | None = None) -> int:
    """``fbg train-estimator --kind K --data PATH --out PATH [--epochs N] [--seed S] ...``.

    Prints the validation metrics as JSON and returns 0; argument, data or configuration errors
    exit with status 2 and a one-line message.
    """
    from estimators.datasets import StrainDataset

    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    if not args.data.is_file():
        parser.error(f"--data: no such file {args.data}")
    try:
        config = TrainConfig(
            kind=args.kind,
            head=args.head,
            max_epochs=args.epochs,
            patience=args.patience,
            seed=args.seed,
            batch_size=args.batch_size,
            lr=args.lr,
            num_threads=args.threads,
        )
        dataset = StrainDataset.load(args.data)
        result = train_estimator(
            dataset, config, args.out, resume=not args.no_resume, progress=not args.no_progress
        )
    except ValueError as error:
        parser.error(str(error))
    report = {
        "out": str(result.checkpoint_path),
        "epochs_run": result.epochs_run,
        "best_epoch": result.best_epoch,
        "stopped_early": result.stopped_early,
        "train_time_s": round(result.train_time_s, 2),
        "metrics": result.metrics,
    }
    json.dump(report, sys.stdout, indent=2, default=float)
    print()
    return 0


__all__ = [
    "TrainConfig",
    "TrainResult",
    "build_parser",
    "dataset_fingerprint",
    "dataset_layout",
    "latest_path",
    "main_train",
    "make_targets",
    "train_estimator",
]
