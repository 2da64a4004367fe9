"""The pretrained artefacts shipped in ``estimators/pretrained/`` and how to rebuild them.

* ``<name>.pt``: checkpoints of the learned estimators (``fc``, ``lstm``, ``conv1d``), made by
  ``fbg train-estimator --kind <name> --data static.npz --out estimators/pretrained/<name>.pt``.
* ``residuals_<name>.json``: each estimator's validation residuals (the measurement noise of its
  ``+kalman`` variant), made by
  ``python -m estimators.pretrained_files --fit-residuals <name> --data static.npz``
  on the held-out 20 % of the static data set (split seed 0, the training split's).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"

#: The split every pretrained artefact uses: 20 % held out, generator seed 0.
VALIDATION_FRACTION = 0.2
SPLIT_SEED = 0


def checkpoint_path(name: str) -> Path:
    return PRETRAINED_DIR / f"{name}.pt"


def residuals_path(name: str) -> Path:
    return PRETRAINED_DIR / f"residuals_{name}.json"


def fit_residuals(name: str, data_path: str | Path, out: str | Path | None = None) -> Path:
    """Measure estimator ``name``'s residuals on the validation split of a static data set and
    save them (atomic JSON) where ``<name>+kalman`` finds them."""
    from estimators.datasets import StrainDataset
    from estimators.kalman import residual_variances
    from estimators.registry import make_estimator

    dataset = StrainDataset.load(data_path)
    _, validation = dataset.split(1.0 - VALIDATION_FRACTION, np.random.default_rng(SPLIT_SEED))
    estimator = make_estimator(name, num_nodes=validation.strains_ue.shape[1])
    stats = residual_variances(
        estimator,
        validation.strains_ue,
        validation.curvature_vector_per_m,
        validation.force_n,
        validation.force_location_mm,
    )
    path = Path(out) if out is not None else residuals_path(name)
    stats.save(path)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Rebuild the pretrained residual statistics.")
    parser.add_argument(
        "--fit-residuals",
        required=True,
        metavar="NAME",
        help="estimator whose validation residuals to measure",
    )
    parser.add_argument("--data", required=True, type=Path, help="static data set (.npz)")
    parser.add_argument("--out", type=Path, default=None, help="output JSON (default: shipped)")
    args = parser.parse_args(argv)
    print(fit_residuals(args.fit_residuals, args.data, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
