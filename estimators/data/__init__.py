"""Strain data sets of the estimators: the container and its ``.npz`` format
(:mod:`.container`), the simulated protocols (:mod:`.protocols`), the process pool
(:mod:`.pool`), the generators (:mod:`.generation`) and ``fbg dataset`` (:mod:`.cli`).

The container's names are imported here; the generators and the CLI (which need the simulator
and pybullet) are loaded on first use, so reading a data set never starts the physics engine.
"""

from __future__ import annotations

import importlib
from typing import Any

from estimators.data.container import (
    DEFAULT_CONTACT_THRESHOLD_N,
    FORMAT_VERSION,
    KINDS,
    PAPER_INITIAL_BENDS_DEG,
    StrainDataset,
    load_datasets,
    summarize,
)

#: Names served by the simulation side of the package -> their module.
_SIMULATED = {
    "generate_static": "estimators.data.generation",
    "generate_dynamic": "estimators.data.generation",
    "generate_kidney": "estimators.data.generation",
    "build_parser": "estimators.data.cli",
    "main_dataset": "estimators.data.cli",
}


def __getattr__(name: str) -> Any:
    """``generate_*``, ``build_parser`` and ``main_dataset`` from their modules (PEP 562)."""
    if name in _SIMULATED:
        return getattr(importlib.import_module(_SIMULATED[name]), name)
    raise AttributeError(f"module 'estimators.data' has no attribute {name!r}")


__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_N",
    "FORMAT_VERSION",
    "KINDS",
    "PAPER_INITIAL_BENDS_DEG",
    "StrainDataset",
    "build_parser",
    "generate_dynamic",
    "generate_kidney",
    "generate_static",
    "load_datasets",
    "main_dataset",
    "summarize",
]
