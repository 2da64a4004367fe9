"""The measurement noise of each ``<name>+kalman`` estimator: its residuals on the validation
split of a static data set, saved where the registry finds them.

``python -m estimators.training.residuals --fit-residuals <name> --data static.npz``; the split is
:data:`~estimators.pretrained_files.VALIDATION_FRACTION` held out with seed
:data:`~estimators.pretrained_files.SPLIT_SEED` (the training split's). Units: 1/m, N, mm.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

from estimators.data import load_datasets
from estimators.pretrained_files import held_out, residuals_path
from estimators.registry import make_estimator
from estimators.residual_stats import residual_variances


def fit_residuals(
    name: str,
    data_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str] | None = None,
) -> Path:
    """Measure estimator ``name``'s residuals on the validation split of the data set it trained
    on (one file, or several concatenated as ``fbg train-estimator --data`` does) and save them
    (atomic JSON) where ``<name>+kalman`` finds them."""
    dataset = load_datasets(data_path)
    validation = held_out(dataset)
    estimator = make_estimator(name, num_nodes=validation.strains_ue.shape[1])
    stats = residual_variances(
        estimator,
        validation.strains_ue,
        validation.curvature_vector_per_m,
        validation.force_n,
        validation.force_location_mm,
        actuators=validation.actuator_rows(),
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
    parser.add_argument(
        "--data",
        required=True,
        type=Path,
        nargs="+",
        help="the estimator's training data set(s) (.npz), as given to fbg train-estimator",
    )
    parser.add_argument("--out", type=Path, default=None, help="output JSON (default: shipped)")
    args = parser.parse_args(argv)
    print(fit_residuals(args.fit_residuals, args.data, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
