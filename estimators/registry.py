"""Estimator names -> instances. The env's ``estimator=`` kwarg and the CLI resolve through here.

Names: ``oracle``, ``model`` and the learned ``fc``, ``lstm``, ``conv1d`` (when their pretrained
checkpoints ship in ``estimators/pretrained/``), each also as ``<name>+kalman``. Every name is
registered with the environment's registry (:mod:`fbg_env.estimation.registry`) under the entry
point ``"estimators.registry:make_estimator"``, so ``gym.make(..., estimator=name)`` finds it
without ``fbg_env`` importing this package.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np

from estimators.interface import Estimator
from estimators.kalman import KalmanSmoothedEstimator
from estimators.model_based import ModelBasedEstimator
from estimators.oracle import OracleEstimator
from estimators.pretrained_files import checkpoint_path, residuals_path
from estimators.residual_stats import ResidualStats
from fbg_env.estimation import registry as env_registry
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.utils.validation import checked_int

#: The entry point the environment's registry resolves this package's names through.
ENTRY_POINT = "estimators.registry:make_estimator"

KALMAN_SUFFIX = "+kalman"
#: How each learned estimator is trained (``fbg train-estimator`` flags besides ``--out``).
_TRAIN_FLAGS = {
    "fc": "--kind fc",
    "lstm": "--kind lstm",
    "conv1d": "--kind conv1d",
    "conv1d_components": "--kind conv1d --head components",
    "conv1d_kidney": "--kind conv1d --head components --data data/kidney_train_mixed.npz",
    "conv1d_kidney_location": (
        "--kind conv1d --head components --location-weight 0.01 --data data/kidney_train_mixed.npz"
    ),
    "conv1d_kidney_cosine": (
        "--kind conv1d --head components --lr-schedule cosine --epochs 40 --patience 40 "
        "--data data/kidney_train_mixed.npz"
    ),
    "conv1d_kidney_location_cosine": (
        "--kind conv1d --head components --location-weight 0.01 --lr-schedule cosine "
        "--epochs 40 --patience 40 --data data/kidney_train_mixed.npz"
    ),
    "conv1d_kidney_actuators": (
        "--kind conv1d --head components --location-weight 0.01 --lr-schedule cosine "
        "--epochs 40 --patience 40 --actuator-inputs --data data/kidney_train_mixed.npz"
    ),
    "conv1d_kidney_motion": (
        "--kind conv1d --head components --location-weight 0.01 --lr-schedule cosine "
        "--epochs 40 --patience 40 --actuator-motion --data data/kidney_train_mixed.npz"
    ),
    "conv1d_augmented": (
        "--kind conv1d --head components --shape-weight 30 --data data/static_wide.npz"
    ),
    "conv1d_kidney_in_situ": (
        "--kind conv1d --head components --location-weight 0.01 "
        "--data data/kidney_train_mixed_in_situ.npz"
    ),
    "paper_fc": "--kind fc --data data/static_paper.npz",
    "paper_lstm": "--kind lstm --data data/static_paper.npz",
    "paper_conv1d": "--kind conv1d --data data/static_paper.npz",
    "paper_conv1d_components": (
        "--kind conv1d --head components --shape-weight 30 --data data/static_paper.npz"
    ),
    "paper_conv1d_components_location": (
        "--kind conv1d --head components --shape-weight 30 --location-weight 0.01 "
        "--data data/static_paper.npz"
    ),
    "paper_conv1d_components_location_k5": (
        "--kind conv1d --head components --shape-weight 30 --location-weight 0.01 "
        "--kernel-size 5 --data data/static_paper.npz"
    ),
}

#: Learned estimators (each usable when ``estimators/pretrained/<name>.pt`` ships): the paper's
#: networks trained on the multi-device static set, the ``paper_*`` ones trained on one device
#: (the paper's protocol, for Tables I and II: the paper's three networks and recipe, and beside
#: them ``paper_conv1d_components``, the curvature-vector head with the shape loss weighted 30x),
#: ``conv1d_kidney``, trained on kidney data, ``conv1d_kidney_location``, the same with the
#: scale-free force-location loss (``TrainConfig.location_weight``), ``conv1d_kidney_cosine`` and
#: ``conv1d_kidney_location_cosine``, the two kidney recipes with the learning rate annealed to
#: 0 along a cosine over their 40 epochs (``TrainConfig.lr_schedule``),
#: ``conv1d_kidney_actuators``, ``conv1d_kidney_location_cosine``'s recipe on a Conv1D that also
#: reads the actuator state (:mod:`estimators.actuator_inputs`), ``conv1d_kidney_motion``, the
#: same with the actuators' change over the last control step too, and ``conv1d_augmented``,
#: the ``paper_conv1d_components`` recipe on probe-bench data measured by devices of 2.5x the
#: calibration spread and 5x the temperature offset. ``paper_conv1d_components_location_k5`` is
#: ``paper_conv1d_components_location`` with convolutions 5 wide (the paper gives no kernel size;
#: the reference rows use 3). ``conv1d_kidney_in_situ`` is ``conv1d_kidney_location``'s recipe
#: on strains read through the in-situ calibration routine
#: (:mod:`fbg_env.sensing.in_situ_calibration`), which the env then runs on every device.
LEARNED_KINDS = tuple(_TRAIN_FLAGS)


def _oracle(num_nodes: int, **_: object) -> Estimator:
    return OracleEstimator(num_nodes)


def _oracle_contacts(num_nodes: int, **_: object) -> Estimator:
    return OracleEstimator(num_nodes, all_contacts=True)


def _model(num_nodes: int, layout=None, calibration=None, **_: object) -> Estimator:
    layout = layout if layout is not None else FiberLayout(num_samples=num_nodes)
    if layout.num_samples != num_nodes:
        raise ValueError(f"model: layout has {layout.num_samples} samples, need {num_nodes}")
    return ModelBasedEstimator(layout, calibration)


def _learned(kind: str) -> Callable[..., Estimator]:
    def factory(
        num_nodes: int,
        checkpoint: str | os.PathLike[str] | None = None,
        layout: FiberLayout | None = None,
        **_: object,
    ) -> Estimator:
        if checkpoint is not None and not isinstance(checkpoint, (str, os.PathLike)):
            raise TypeError(f"{kind}: checkpoint must be a path, got {type(checkpoint).__name__}")
        path = Path(checkpoint) if checkpoint is not None else checkpoint_path(kind)
        if not path.is_file():
            raise ValueError(
                f"{kind}: no checkpoint at {path}; train one with `fbg train-estimator "
                f"{_TRAIN_FLAGS[kind]} --out {path}` (the README's accuracy section has the "
                "data sets)"
            )
        return estimator_from_checkpoint(kind, path, num_nodes, layout)

    return factory


def estimator_from_checkpoint(
    label: str,
    path: str | os.PathLike[str],
    num_nodes: int,
    layout: FiberLayout | None = None,
) -> Estimator:
    """The learned estimator of checkpoint file ``path`` (ValueError, naming ``label``, if it
    does not have ``num_nodes`` nodes or does not fit ``layout``)."""
    from estimators.learned import LearnedEstimator  # lazy: torch costs seconds to import

    estimator = LearnedEstimator(path, expected_layout=layout)
    if estimator.num_nodes != num_nodes:
        raise ValueError(f"{label}: checkpoint has {estimator.num_nodes} nodes, need {num_nodes}")
    return estimator


_FACTORIES: dict[str, Callable[..., Estimator]] = {"oracle": _oracle, "model": _model}
for _kind in LEARNED_KINDS:
    _FACTORIES[_kind] = _learned(_kind)
_FACTORIES["oracle_contacts"] = _oracle_contacts  # a control experiment's (CONTROL_EXPERIMENTS)


def register_estimator(name: str, factory: Callable[..., Estimator]) -> None:
    """Add ``factory(num_nodes=..., **kwargs) -> Estimator`` under ``name`` (here and in the
    environment's registry, so ``gym.make(..., estimator=name)`` finds it too)."""
    if not isinstance(name, str):
        raise TypeError(f"estimator names are strings, got {type(name).__name__}")
    if not name or "+" in name or name == env_registry.RAW:
        raise ValueError(
            f"estimator names are non-empty and have no '+' (and are not "
            f"{env_registry.RAW!r}), got {name!r}"
        )
    if not callable(factory):
        raise TypeError(f"factory must be callable, got {type(factory).__name__}")
    _FACTORIES[name] = factory
    env_registry.register(name, ENTRY_POINT)


def _usable(name: str) -> bool:
    return name not in LEARNED_KINDS or checkpoint_path(name).exists()


def available_estimators() -> tuple[str, ...]:
    """Every name :func:`make_estimator` accepts here (learned ones only with a checkpoint)."""
    bases = [name for name in _FACTORIES if _usable(name)]
    smoothed = [
        name + KALMAN_SUFFIX for name in bases if name == "oracle" or residuals_path(name).exists()
    ]
    return tuple(bases + smoothed)


#: The estimator to control with (``fbg train-agent``'s default and its recipes'): Conv1D with the
#: curvature-vector head trained on kidney trajectories with the scale-free location loss. In
#: unseen kidneys it places contacts twice as well as ``conv1d_kidney`` (6.3 against 11.8 mm)
#: at about its tip error (1.15 mm, a third of ``model``'s) and force error (29 mN), and
#: PPO-Lagrangian learns the task from scratch on it on every seed tried (six of six at 90-100 %
#: success, against two of six at 100 % on ``conv1d_kidney``; README, "Which estimator to
#: use"). The scripted controller, which reads the force only, does better on ``conv1d_kidney``.
#: The env's own default stays ``"oracle"``: the upper bound, needing no network.
RECOMMENDED_ESTIMATOR = "conv1d_kidney_location"

#: Networks of the paper's one-device protocol: reference rows for Tables I and II only (each
#: env episode draws a new device), so left out of :func:`default_estimators`.
ONE_DEVICE = (
    "paper_fc",
    "paper_lstm",
    "paper_conv1d",
    "paper_conv1d_components",
    "paper_conv1d_components_location",
    "paper_conv1d_components_location_k5",
)

#: Networks that read strains through the in-situ calibration routine (``in_situ_strains``: the
#: env runs it for them): another sensing pipeline, compared with the others on the same motions
#: in their own tables (README, "Devices outside the training range"), so left out of
#: :func:`default_estimators`.
IN_SITU = ("conv1d_kidney_in_situ",)

#: Estimators for control experiments only, left out of :func:`default_estimators`:
#: ``oracle_contacts`` is the oracle with every contact in its force distribution (the same
#: dominant contact, so the same observation as ``oracle`` unless the env's
#: ``force_profile_bins`` shows the distribution).
CONTROL_EXPERIMENTS = ("oracle_contacts",)


def default_estimators() -> tuple[str, ...]:
    """The names sweeps run by default (``fbg ablate``, ``fbg evaluate-estimators``): every
    available one but the one-device reference networks (:data:`ONE_DEVICE`), the in-situ
    pipeline's (:data:`IN_SITU`) and the control experiments' variants
    (:data:`CONTROL_EXPERIMENTS`)."""
    return tuple(
        name
        for name in available_estimators()
        if name.removesuffix(KALMAN_SUFFIX) not in (*ONE_DEVICE, *IN_SITU, *CONTROL_EXPERIMENTS)
    )


def make_estimator(name: str, num_nodes: int = 40, dt_s: float = 0.05, **kwargs: Any) -> Estimator:
    """The estimator registered as ``name`` (``<base>+kalman`` for a smoothed one).

    ``num_nodes`` is the number of sensing nodes (gratings), ``dt_s`` the control period the
    ``+kalman`` filter predicts over, s; other keyword arguments go to the factory (e.g.
    ``layout``, ``calibration``, ``checkpoint``). Raises TypeError for arguments of the wrong
    type and ValueError for an unknown name or bad values.
    """
    if not isinstance(name, str):
        raise TypeError(f"estimator names are strings, got {type(name).__name__}")
    checked_int(num_nodes, "num_nodes")  # its range: the estimator's (Estimator.__init__)
    if isinstance(dt_s, bool) or not isinstance(dt_s, Real) or not dt_s > 0:
        raise ValueError(f"dt_s must be a number > 0, got {dt_s!r}")
    base_name = name.removesuffix(KALMAN_SUFFIX)
    if base_name not in _FACTORIES or (name != base_name and name not in available_estimators()):
        raise ValueError(
            f"unknown estimator {name!r}; valid names: {', '.join(available_estimators())}"
        )
    base = _FACTORIES[base_name](num_nodes=num_nodes, **kwargs)
    base.name = base_name
    if name == base_name:
        return base
    if base_name == "oracle":  # exact: a vanishing measurement noise makes the filter a no-op
        residuals = ResidualStats(np.full((num_nodes, 2), 1e-9), 1e-9, 1e-9, 0)
    else:
        residuals = ResidualStats.load(residuals_path(base_name))
    layout = kwargs.get("layout") or FiberLayout(num_samples=num_nodes)
    smoothed = KalmanSmoothedEstimator(
        base,
        residuals,
        dt_s=dt_s,
        node_arc_mm=np.asarray(layout.axial_positions_mm),
        tip_arc_mm=layout.tube_length_mm,
    )
    smoothed.name = name
    return smoothed


for _name in _FACTORIES:
    env_registry.register(_name, ENTRY_POINT)
