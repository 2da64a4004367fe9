"""Training of the learned estimators (paper III and IV-A), resumable and reproducible.

Recipe (paper): Adam, lr 2e-3, weight decay 1e-5, batch 256, 80/20 split (here by *sequence*, via
``StrainDataset.split``, so no dynamic trajectory leaks into validation), losses

* ``L_shape = MSE(kappa) + MSE(phi_b)`` on min-max-scaled targets (``head="paper"``; phi_b
  wrapped to (-pi, pi] first, so that the in-plane bends' -pi and pi are one label), or
  ``MSE(c_x) + MSE(c_y)`` on max-abs-scaled curvature-vector targets (``head="components"``);
* ``L_force = MSE(force distribution / F_max) + MSE(min-max-scaled force magnitude)``, the
  distribution being the paper's Gaussian with sigma_f = 3 node spacings;

summed with :class:`TrainConfig` weights, and optionally (``location_weight`` > 0, not the
paper's) the force-location loss: the KL divergence between the target and predicted
distributions, each normalised to unit sum, over the rows with contact
(:func:`~estimators.training.targets.location_divergence`).

The paper's learning rate is constant. ``lr_schedule="cosine"`` (not the paper's) anneals it
from ``lr`` to 0 along half a cosine over the ``max_epochs`` epochs, set before every batch
(:meth:`TrainConfig.learning_rate`): the kidney networks' validation loss jumps from epoch to
epoch at the constant rate, and annealed they reach a lower one (README, "Annealing the
learning rate").

The paper gives no epoch count; here training runs at most ``max_epochs`` and stops early when
the validation loss has not improved for ``patience`` epochs; the best-validation weights are
kept.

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

import contextlib
import copy
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from estimators.checkpoints import load_checkpoint, save_checkpoint
from estimators.evaluation.metrics import evaluate
from estimators.learned import LearnedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization
from estimators.training.config import TrainConfig, TrainResult
from estimators.training.targets import (
    batches,
    dataset_fingerprint,
    dataset_layout,
    loss_terms,
    make_targets,
    validation_loss,
)
from fbg_env.utils.paths import PathArg, as_path


# ---------------------------------------------------------------------- training
def latest_path(out_path: PathArg) -> Path:
    """The resumable latest-state checkpoint beside ``out_path``: ``<stem>.latest.pt``."""
    out = as_path(out_path, "out_path")
    return out.with_name(f"{out.stem}.latest.pt")


def _check_resumable(saved: dict[str, Any], config: TrainConfig, fingerprint: str, where: Path):
    # A field the saved run's config lacks is one added since: that run had its default.
    old = {**TrainConfig().to_dict(), **saved["config"]}
    new = config.to_dict()
    resumable = config.resumable_changes()
    differing = [
        f"{k}: {old.get(k)!r} -> {new[k]!r}"
        for k in new
        if k not in resumable and old.get(k) != new[k]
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
    out_path: PathArg,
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
    out_path = as_path(out_path, "out_path")
    if not isinstance(config, TrainConfig):
        raise ValueError(f"train_estimator: config must be a TrainConfig, got {config!r}")
    layout = dataset_layout(dataset)
    in_situ = bool(getattr(dataset, "in_situ_strains", False))  # ValueError for a mix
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
        train_t, val_t = (
            make_targets(
                part,
                normalization,
                config.head,
                config.sigma_nodes,
                config.force_target,
                actuator_inputs=config.actuator_inputs,
            )
            for part in (train_set, val_set)
        )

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
        steps_per_epoch = math.ceil(n_train / config.batch_size)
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
                for k, batch in enumerate(batches(train_t, permutation, config.batch_size)):
                    if config.lr_schedule != "constant":
                        rate = config.learning_rate(
                            state["epoch"] * steps_per_epoch + k, steps_per_epoch
                        )
                        for group in optimizer.param_groups:
                            group["lr"] = rate
                    inputs = batch["inputs"]
                    if config.dead_grating_probability > 0.0:
                        keep = torch.rand(inputs.shape, generator=generator)
                        inputs = inputs * (keep >= config.dead_grating_probability)
                    loss, _ = loss_terms(network(inputs, batch.get("actuators")), batch, config)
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
            extra={
                "history": state["history"],
                "train_time_s": train_time,
                "in_situ_strains": in_situ,
            },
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
