"""The pretrained artefacts shipped in ``estimators/pretrained/`` and how to rebuild them.

* ``<name>.pt``: checkpoints of the learned estimators (``fc``, ``lstm``, ``conv1d``), made by
  ``fbg train-estimator --kind <name> --data static.npz --out estimators/pretrained/<name>.pt``.
* ``residuals_<name>.json``: each estimator's validation residuals (the measurement noise of its
  ``+kalman`` variant), made by
  ``python -m estimators.training.residuals --fit-residuals <name> --data static.npz``
  on the held-out 20 % of the static data set (split seed 0, the training split's).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"

#: The split every pretrained artefact uses: 20 % held out, generator seed 0.
VALIDATION_FRACTION = 0.2
SPLIT_SEED = 0


def held_out(dataset: Any) -> Any:
    """The rows of ``dataset`` (a StrainDataset) the pretrained networks never trained on: its
    validation split (:data:`VALIDATION_FRACTION`, :data:`SPLIT_SEED`), drawn as training drew
    it."""
    _, rows = dataset.split(1.0 - VALIDATION_FRACTION, np.random.default_rng(SPLIT_SEED))
    return rows


def held_out_rows(dataset: Any) -> np.ndarray:
    """Indices (K,) into ``dataset`` of the rows :func:`held_out` returns (whole sequences, in
    the data set's order)."""
    return np.flatnonzero(np.isin(dataset.sequence_id, held_out(dataset).sequence_id))


def checkpoint_path(name: str) -> Path:
    """The shipped checkpoint of the learned estimator ``name``: ``pretrained/<name>.pt``."""
    return PRETRAINED_DIR / f"{name}.pt"


def residuals_path(name: str) -> Path:
    """The shipped residual statistics of ``name``: ``pretrained/residuals_<name>.json``."""
    return PRETRAINED_DIR / f"residuals_{name}.json"
