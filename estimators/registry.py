"""Estimator names -> instances. The env's ``estimator=`` kwarg and the CLI resolve through here."""

from __future__ import annotations

from collections.abc import Callable

from estimators.interface import Estimator
from estimators.oracle import OracleEstimator

_FACTORIES: dict[str, Callable[..., Estimator]] = {
    "oracle": lambda num_nodes, **_: OracleEstimator(num_nodes),
}


def register_estimator(name: str, factory: Callable[..., Estimator]) -> None:
    """Add ``factory(num_nodes=..., **kwargs) -> Estimator`` under ``name``."""
    if not name or "+" in name:
        raise ValueError(f"estimator names are non-empty and have no '+', got {name!r}")
    _FACTORIES[name] = factory


def available_estimators() -> tuple[str, ...]:
    """Every name :func:`make_estimator` accepts."""
    return tuple(sorted(_FACTORIES))


def make_estimator(name: str, num_nodes: int = 40, **kwargs) -> Estimator:
    """The estimator registered as ``name`` for ``num_nodes`` sensing nodes."""
    if name not in _FACTORIES:
        raise ValueError(
            f"unknown estimator {name!r}; valid names: {', '.join(available_estimators())}"
        )
    estimator = _FACTORIES[name](num_nodes=num_nodes, **kwargs)
    estimator.name = name
    return estimator
