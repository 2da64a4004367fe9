"""Estimator names -> instances. The env's ``estimator=`` kwarg and the CLI resolve through here.

Names: ``oracle``, ``model`` and the learned ``fc``, ``lstm``, ``conv1d`` (when their pretrained
checkpoints ship in ``estimators/pretrained/``), each also as ``<name>+kalman``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from estimators.interface import Estimator
from estimators.pretrained_files import checkpoint_path, residuals_path

KALMAN_SUFFIX = "+kalman"
LEARNED_KINDS = ("fc", "lstm", "conv1d", "conv1d_components")


def _oracle(num_nodes: int, **_: object) -> Estimator:
    from estimators.oracle import OracleEstimator

    return OracleEstimator(num_nodes)


def _model(num_nodes: int, layout=None, calibration=None, **_: object) -> Estimator:
    from estimators.model_based import ModelBasedEstimator
    from fbg_env.sensing.fiber_layout import FiberLayout

    layout = layout if layout is not None else FiberLayout(num_samples=num_nodes)
    if layout.num_samples != num_nodes:
        raise ValueError(f"model: layout has {layout.num_samples} samples, need {num_nodes}")
    return ModelBasedEstimator(layout, calibration)


def _learned(kind: str) -> Callable[..., Estimator]:
    def factory(num_nodes: int, checkpoint=None, **_: object) -> Estimator:
        from estimators.learned import LearnedEstimator

        path = checkpoint if checkpoint is not None else checkpoint_path(kind)
        if not path.exists():
            raise ValueError(
                f"{kind}: no checkpoint at {path}; train one with "
                f"`fbg train-estimator --kind {kind} --out {path}`"
            )
        estimator = LearnedEstimator(path)
        if estimator.num_nodes != num_nodes:
            raise ValueError(
                f"{kind}: checkpoint has {estimator.num_nodes} nodes, need {num_nodes}"
            )
        return estimator

    return factory


_FACTORIES: dict[str, Callable[..., Estimator]] = {"oracle": _oracle, "model": _model}
for _kind in LEARNED_KINDS:
    _FACTORIES[_kind] = _learned(_kind)


def register_estimator(name: str, factory: Callable[..., Estimator]) -> None:
    """Add ``factory(num_nodes=..., **kwargs) -> Estimator`` under ``name``."""
    if not name or "+" in name:
        raise ValueError(f"estimator names are non-empty and have no '+', got {name!r}")
    _FACTORIES[name] = factory


def _usable(name: str) -> bool:
    return name not in LEARNED_KINDS or checkpoint_path(name).exists()


def available_estimators() -> tuple[str, ...]:
    """Every name :func:`make_estimator` accepts here (learned ones only with a checkpoint)."""
    bases = [name for name in _FACTORIES if _usable(name)]
    smoothed = [
        name + KALMAN_SUFFIX for name in bases if name == "oracle" or residuals_path(name).exists()
    ]
    return tuple(bases + smoothed)


def make_estimator(name: str, num_nodes: int = 40, dt_s: float = 0.05, **kwargs) -> Estimator:
    """The estimator registered as ``name`` (``<base>+kalman`` for a smoothed one)."""
    base_name = name.removesuffix(KALMAN_SUFFIX)
    if base_name not in _FACTORIES or (name != base_name and name not in available_estimators()):
        raise ValueError(
            f"unknown estimator {name!r}; valid names: {', '.join(available_estimators())}"
        )
    base = _FACTORIES[base_name](num_nodes=num_nodes, **kwargs)
    base.name = base_name
    if name == base_name:
        return base
    from estimators.kalman import KalmanSmoothedEstimator, ResidualStats

    if base_name == "oracle":  # exact: a vanishing measurement noise makes the filter a no-op
        residuals = ResidualStats(np.full((num_nodes, 2), 1e-9), 1e-9, 1e-9, 0)
    else:
        residuals = ResidualStats.load(residuals_path(base_name))
    from fbg_env.sensing.fiber_layout import FiberLayout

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
