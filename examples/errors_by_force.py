"""Where do a learned estimator's force errors come from? Its mean force magnitude error (mN)
and force location error (mm), binned by the true contact force. The location error is given
as the estimate reports it (location 0 where it reports no contact, at or below the 20 mN
contact threshold) and by the paper's rule (the argmax of the force distribution, whatever the
force), which the accuracy tables score (:func:`estimators.evaluation.metrics.located_mm`).

Run: ``python examples/errors_by_force.py --data data/static_paper.npz
--estimator paper_conv1d_components`` (or ``--checkpoint FILE.pt`` for a network trained with
``fbg train-estimator --out``; ``--all-rows`` scores every row; by default a static set is
scored on the 20 % the shipped networks never trained on, as ``fbg evaluate-estimators``
does).
``--by location`` bins the contacts by their true location instead (and adds the bin's median
true force); ``--by second`` by the force of the second-largest contact over the largest's (a
data set that recorded every contact: ``StrainDataset.contacts_recorded``), where the dominant
contact's label is ambiguous. On such a data set a last column gives the argmax's distance to
the nearest of the row's contacts, whichever is the largest. Prints a table: per bin (rows
without contact first), the rows in it, the share of them the estimate reports a contact for
(on the rows without contact: its false contacts), and their errors, then every row and the
rows within the probe bench's 0.5 N training range.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from estimators.data import StrainDataset
from estimators.learned import LearnedEstimator
from estimators.pretrained_files import held_out
from estimators.registry import available_estimators, make_estimator

#: Bin edges of the true contact force, N (the last bin is open).
FORCE_BINS_N = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, np.inf)

#: Bin edges of the true contact location, mm from the proximal end (``--by location``; the
#: last bin is open).
LOCATION_BINS_MM = (0.0, 60.0, 75.0, 90.0, 105.0, np.inf)

#: What ``--by`` bins the contact rows by.
BY = ("force", "location", "second")

#: Bin edges of the second-largest contact force over the largest (``--by second``).
SECOND_BINS = (0.0, 1e-12, 0.5, 0.7, 0.85, 1.0 + 1e-12)

#: The largest probe force of the static data sets, N (the networks' training range).
TRAINING_RANGE_N = 0.5


def sample_errors(
    estimator: LearnedEstimator, dataset: StrainDataset, batch_size: int = 4096
) -> dict[str, np.ndarray]:
    """Per row of ``dataset``: the true force (N) and contact flag, whether the estimate reports a
    contact, the force magnitude error (mN), and the location error (mm, NaN without a true
    contact) as reported (location 0 below the contact threshold) and with the distribution's
    argmax always."""
    force, reported, argmax, flagged = [], [], [], []
    for start in range(0, len(dataset), batch_size):
        rows = slice(start, start + batch_size)
        if getattr(estimator, "uses_actuators", False):
            p = estimator.predict(dataset.strains_ue[rows], dataset.actuator_rows(rows))
        else:
            p = estimator.predict(dataset.strains_ue[rows])
        force.append(p["force_n"])
        flagged.append(np.asarray(p["contact"], dtype=bool))
        reported.append(p["force_location_mm"])
        argmax.append(estimator.node_arc_mm[np.argmax(p["force_distribution_n"], axis=1)])
    contact = np.asarray(dataset.contact, dtype=bool)
    true = np.where(contact, dataset.force_location_mm, np.nan)
    peak = np.concatenate(argmax)
    forces = np.asarray(dataset.contact_forces_n, dtype=np.float64)
    to_each = np.where(forces > 0.0, np.abs(peak[:, None] - dataset.contact_arcs_mm), np.inf)
    nearest = np.where(contact, np.min(to_each, axis=1), np.nan)
    return {
        "true_force_n": np.asarray(dataset.force_n, dtype=np.float64),
        "contact": contact,
        "reported_contact": np.concatenate(flagged),
        "force_error_mn": 1000.0 * np.abs(np.concatenate(force) - dataset.force_n),
        "location_error_mm": np.abs(np.concatenate(reported) - true),
        "argmax_location_error_mm": np.abs(peak - true),
        "nearest_contact_mm": nearest,
        "second_share": np.where(contact, forces[:, 1] / np.maximum(forces[:, 0], 1e-300), 0.0),
    }


def groups(
    errors: dict[str, np.ndarray], true_location_mm: np.ndarray, by: str = "force"
) -> list[tuple[str, np.ndarray]]:
    """(label, row mask) of each non-empty bin of the contact rows: by the true force
    (:data:`FORCE_BINS_N`, N), by the true location (:data:`LOCATION_BINS_MM`, mm) or by the
    second-largest contact's share of the largest's force (:data:`SECOND_BINS`)."""
    if by not in BY:
        raise ValueError(f"groups: by must be one of {BY}, got {by!r}")
    contact = errors["contact"]
    values = {
        "force": errors["true_force_n"],
        "location": np.asarray(true_location_mm),
        "second": errors["second_share"],
    }[by]
    edges = {"force": FORCE_BINS_N, "location": LOCATION_BINS_MM, "second": SECOND_BINS}[by]
    out = []
    for low, high in itertools.pairwise(edges):
        rows = contact & (values >= low) & (values < high)
        if by == "second":
            low = 0.0 if low <= 1e-12 else low
            label = "one contact" if high <= 1e-12 else f"{low:g}-{min(high, 1.0):g}"
        else:
            label = f">= {low:g}" if np.isinf(high) else f"{low:g}-{high:g}"
        if rows.any():
            out.append((label, rows))
    return out


def _row(
    label: str,
    errors: dict[str, np.ndarray],
    rows: np.ndarray,
    median_force: bool = False,
    nearest: bool = False,
) -> str:
    located = rows & errors["contact"]
    loc = errors["location_error_mm"][located].mean() if located.any() else np.nan
    arg = errors["argmax_location_error_mm"][located].mean() if located.any() else np.nan
    force = errors["force_error_mn"][rows].mean()
    flagged = 100.0 * errors["reported_contact"][rows].mean()
    loc_text, arg_text = ("-", "-") if np.isnan(loc) else (f"{loc:.2f}", f"{arg:.2f}")
    line = f"{label:<18}{rows.sum():>7}{flagged:>10.1f}{force:>12.1f}{loc_text:>15}{arg_text:>13}"
    if median_force:
        line += f"{1000.0 * np.median(errors['true_force_n'][rows]):>15.1f}"
    if nearest:
        near = errors["nearest_contact_mm"][located].mean() if located.any() else np.nan
        line += f"{'-' if np.isnan(near) else f'{near:.2f}':>14}"
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a StrainDataset (.npz)")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--estimator", help="a learned estimator's name")
    which.add_argument("--checkpoint", type=Path, help="or a checkpoint file (.pt) of one")
    parser.add_argument("--all-rows", action="store_true", help="score every row, not a split")
    parser.add_argument(
        "--by",
        choices=BY,
        default="force",
        help="bin the contact rows by the true force (default), the true location, or the "
        "second-largest contact's share of the largest's force",
    )
    args = parser.parse_args()
    if not args.data.is_file():
        parser.error(f"--data: no such file {args.data}")
    if args.checkpoint is not None:
        if not args.checkpoint.is_file():
            parser.error(f"--checkpoint: no such file {args.checkpoint}")
        try:
            estimator = LearnedEstimator(args.checkpoint)
        except ValueError as error:
            parser.error(f"--checkpoint: {error}")
        args.estimator = str(args.checkpoint)
    elif args.estimator not in available_estimators():
        parser.error(f"--estimator: unknown {args.estimator!r}; valid: {available_estimators()}")
    else:
        estimator = make_estimator(args.estimator)
    if not isinstance(estimator, LearnedEstimator):
        parser.error(f"--estimator must be a learned network (no '+kalman'), got {args.estimator}")
    dataset = StrainDataset.load(args.data)
    if args.by == "second" and not dataset.contacts_recorded:
        parser.error(f"--by second: {args.data} has the dominant contact only; regenerate it")
    if dataset.metadata.get("kind") == "static" and not args.all_rows:
        dataset = held_out(dataset)
    errors = sample_errors(estimator, dataset)
    force, contact = errors["true_force_n"], errors["contact"]
    print(f"{args.estimator} on {args.data} ({len(dataset)} rows, {contact.sum()} in contact)")
    median = args.by != "force"
    near = dataset.contacts_recorded
    label = {"force": "true force (N)", "location": "true location (mm)", "second": "F2 / F1"}
    print(
        f"{label[args.by]:<18}{'rows':>7}{'contact %':>10}{'force (mN)':>12}{'location (mm)':>15}"
        f"{'argmax (mm)':>13}"
        + (f"{'median F (mN)':>15}" if median else "")
        + (f"{'nearest (mm)':>14}" if near else "")
    )
    if (~contact).any():
        print(_row("no contact", errors, ~contact, median, near))
    for name, rows in groups(errors, dataset.force_location_mm, args.by):
        print(_row(name, errors, rows, median, near))
    print(_row("all", errors, np.ones_like(contact), median, near))
    training = force <= TRAINING_RANGE_N
    print(_row(f"<= {TRAINING_RANGE_N:g} (training)", errors, training, median, near))


if __name__ == "__main__":
    main()
