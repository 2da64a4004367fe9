"""Where does a learned estimator's force location error come from? Its mean error (mm) binned
by the true contact force, with the estimator's contact threshold (the metric of the accuracy
tables: an estimate reporting no contact has location 0) and with the paper's rule applied
always (the argmax of the force distribution, whatever the force).

Run: ``python examples/location_error_by_force.py --data data/static_paper.npz
--estimator paper_conv1d_components`` (``--all-rows`` scores every row; by default a static set
is scored on the 20 % the networks never trained on, as ``fbg evaluate-estimators`` does).
Prints a table: per force bin, the contacts in it and their mean location error both ways.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from estimators.data import StrainDataset
from estimators.evaluation.report import SPLIT_SEED, VALIDATION_FRACTION
from estimators.learned import LearnedEstimator
from estimators.registry import available_estimators, make_estimator

#: Bin edges of the true contact force, N (the last bin is open).
FORCE_BINS_N = (0.0, 0.02, 0.05, 0.1, 0.2, np.inf)


def location_errors(
    estimator: LearnedEstimator, dataset: StrainDataset, batch_size: int = 4096
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per true contact of ``dataset``: its force (N), the location error (mm) as reported
    (location 0 below the contact threshold) and with the distribution's argmax always."""
    reported, argmax = [], []
    for start in range(0, len(dataset), batch_size):
        p = estimator.predict(dataset.strains_ue[start : start + batch_size])
        reported.append(p["force_location_mm"])
        argmax.append(estimator.node_arc_mm[np.argmax(p["force_distribution_n"], axis=1)])
    contact = np.asarray(dataset.contact, dtype=bool)
    true = dataset.force_location_mm[contact]
    return (
        np.asarray(dataset.force_n)[contact],
        np.abs(np.concatenate(reported)[contact] - true),
        np.abs(np.concatenate(argmax)[contact] - true),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a StrainDataset (.npz)")
    parser.add_argument("--estimator", required=True, help="a learned estimator's name")
    parser.add_argument("--all-rows", action="store_true", help="score every row, not a split")
    args = parser.parse_args()
    if not args.data.is_file():
        parser.error(f"--data: no such file {args.data}")
    if args.estimator not in available_estimators():
        parser.error(f"--estimator: unknown {args.estimator!r}; valid: {available_estimators()}")
    estimator = make_estimator(args.estimator)
    if not isinstance(estimator, LearnedEstimator):
        parser.error(f"--estimator must be a learned network (no '+kalman'), got {args.estimator}")
    dataset = StrainDataset.load(args.data)
    if dataset.metadata.get("kind") == "static" and not args.all_rows:
        _, dataset = dataset.split(1.0 - VALIDATION_FRACTION, np.random.default_rng(SPLIT_SEED))
    force, reported, argmax = location_errors(estimator, dataset)
    print(f"{args.estimator} on {args.data} ({len(dataset)} rows, {force.size} contacts)")
    print(f"{'true force (N)':<16}{'contacts':>9}{'reported (mm)':>15}{'argmax (mm)':>13}")
    for low, high in itertools.pairwise(FORCE_BINS_N):
        rows = (force >= low) & (force < high)
        label = f">= {low:g}" if np.isinf(high) else f"{low:g}-{high:g}"
        if rows.any():
            print(
                f"{label:<16}{rows.sum():>9}{reported[rows].mean():>15.2f}"
                f"{argmax[rows].mean():>13.2f}"
            )
    print(f"{'all':<16}{force.size:>9}{reported.mean():>15.2f}{argmax.mean():>13.2f}")


if __name__ == "__main__":
    main()
