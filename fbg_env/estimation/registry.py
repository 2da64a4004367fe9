"""Estimator names -> estimators, resolved like Gymnasium resolves ``"module:Class"`` entry points.

The environment's ``estimator=`` argument names an estimator; this module turns the name into an
:class:`~fbg_env.estimation.interface.Estimator` without importing any implementation: each name
maps to an *entry point*, a ``"module:attribute"`` string (imported with :mod:`importlib` only
when the name is made) or a callable, called as ``factory(name, num_nodes=..., **kwargs)``.
Names not registered here go to :data:`DEFAULT_ENTRY_POINT`, the ``estimators`` package's
:func:`estimators.registry.make_estimator`; loading that package registers its own names here.

:data:`RAW` is not an estimator: it asks the environment for the raw-strain observation.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from typing import Any

from fbg_env.estimation.interface import Estimator

#: The name that selects no estimator: the agent observes the raw strains.
RAW = "raw"

#: Where names without an entry point of their own are resolved (``factory(name, ...)``).
DEFAULT_ENTRY_POINT = "estimators.registry:make_estimator"

EntryPoint = str | Callable[..., Estimator]

_ENTRY_POINT_PATTERN = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
_ENTRY_POINTS: dict[str, EntryPoint] = {}


def load_entry_point(entry_point: EntryPoint) -> Callable[..., Any]:
    """The callable behind ``entry_point`` (a ``"module:attribute"`` string or a callable).

    Raises TypeError for anything else and ValueError for a malformed string or a module or
    attribute that cannot be found.
    """
    if callable(entry_point):
        return entry_point
    if not isinstance(entry_point, str):
        raise TypeError(
            f"an entry point is a 'module:attribute' string or a callable, "
            f"got {type(entry_point).__name__}"
        )
    if not _ENTRY_POINT_PATTERN.match(entry_point):
        raise ValueError(f"entry points look like 'package.module:factory', got {entry_point!r}")
    module_name, attribute = entry_point.split(":")
    try:
        target: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        raise ValueError(f"entry point {entry_point!r}: cannot import {module_name!r}") from error
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"entry point {entry_point!r}: {module_name} has no {attribute!r}")
        target = getattr(target, part)
    if not callable(target):
        raise TypeError(f"entry point {entry_point!r} is not callable")
    return target


def register(name: str, entry_point: EntryPoint) -> None:
    """Resolve ``name`` through ``entry_point`` (``factory(name, num_nodes=..., **kwargs)``).

    Raises TypeError/ValueError for a non-string or empty name, :data:`RAW`, or an entry point
    that is neither a callable nor a ``"module:attribute"`` string.
    """
    if not isinstance(name, str):
        raise TypeError(f"estimator names are strings, got {type(name).__name__}")
    if not name or name == RAW:
        raise ValueError(f"estimator names are non-empty and not {RAW!r}, got {name!r}")
    if not callable(entry_point):
        if not isinstance(entry_point, str):
            raise TypeError(
                f"an entry point is a 'module:attribute' string or a callable, "
                f"got {type(entry_point).__name__}"
            )
        if not _ENTRY_POINT_PATTERN.match(entry_point):
            raise ValueError(
                f"entry points look like 'package.module:factory', got {entry_point!r}"
            )
    _ENTRY_POINTS[name] = entry_point


def registered_names() -> tuple[str, ...]:
    """The names registered here so far (the default entry point may accept more)."""
    return tuple(_ENTRY_POINTS)


def make(name: str, num_nodes: int, **kwargs: Any) -> Estimator:
    """The estimator called ``name`` for ``num_nodes`` sensing nodes.

    Raises TypeError for a non-string name or a factory that returns no
    :class:`~fbg_env.estimation.interface.Estimator`, ValueError for :data:`RAW` (not an
    estimator) and whatever the factory raises for an unknown name or bad arguments.
    """
    if not isinstance(name, str):
        raise TypeError(f"estimator names are strings, got {type(name).__name__}")
    if name == RAW:
        raise ValueError(f"{RAW!r} selects the raw-strain observation; it is not an estimator")
    factory = load_entry_point(_ENTRY_POINTS.get(name, DEFAULT_ENTRY_POINT))
    estimator = factory(name, num_nodes=num_nodes, **kwargs)
    if not isinstance(estimator, Estimator):
        raise TypeError(
            f"the factory of {name!r} returned a {type(estimator).__name__}, not an Estimator"
        )
    return estimator
