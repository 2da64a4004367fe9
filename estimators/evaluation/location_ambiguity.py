"""Where a force-location error comes from when the tube touches two places at once.

The paper's force location error scores the estimate against the *dominant* contact (the
largest normal force). In kidneys the tube often touches two places with nearly the same force
(the tip on a wall and the shaft on the sheath's lip), and which of them is the larger flips with
a few millinewtons. An estimate placed at the other contact then costs the distance between the
two, tens of millimetres, however well it found that contact.

:func:`location_ambiguity` splits the true-contact rows of a data set that recorded every
contact (``StrainDataset.contacts_recorded``) by the second contact's force as a share of the
first's, and reports per band: the rows, how often the estimate sits at the dominant contact or
at the second one (within ``near_mm``), their mean error and their share of the overall mean
error. It also gives the mean error if every estimate that sat at the second contact of a pair
of at least ``resolved_from`` had found the first one as well as it found the second (its
distance from the second contact, instead of the distance between the two).

Run: ``python -m estimators.evaluation.location_ambiguity --data data/kidney_test.npz
--estimator conv1d_kidney_location`` (``+kalman`` estimators run through each sequence in time
order). Units: mm, N.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators.evaluation.metrics import estimates_over, located_mm
from estimators.interface import Estimator
from estimators.registry import make_estimator

#: Bands of the second contact's force over the first's (their lower edges; the last runs to 1).
RATIO_BANDS = (0.0, 0.25, 0.5, 0.75, 0.9)
#: Rows whose two largest contacts are closer than this along the tube are one place, mm.
MIN_SEPARATION_MM = 12.0
#: An estimate within this distance of a contact sits at it, mm (two node spacings).
NEAR_MM = 6.0
#: Contacts below this force are not a second contact, N (the data sets' 1 mN recording floor).
MIN_SECOND_N = 0.001


@dataclass(frozen=True)
class AmbiguityBand:
    """The true-contact rows with two separate contacts whose force ratio lies in
    ``[low, high)``; fractions of those rows; errors in mm."""

    low: float
    high: float
    rows: int
    at_dominant: float
    at_second: float
    mean_error_mm: float
    share_of_mean: float


@dataclass(frozen=True)
class AmbiguityReport:
    """:func:`location_ambiguity`'s result (errors in mm; shares of the overall mean error)."""

    contact_rows: int
    mean_error_mm: float
    median_error_mm: float
    share_over_20mm: float
    rows_over_20mm: float
    two_contact_rows: int
    min_separation_mm: float
    bands: tuple[AmbiguityBand, ...]
    resolved_from: float
    resolved_mean_error_mm: float


def location_ambiguity(
    located: np.ndarray,
    dataset: Any,
    resolved_from: float = 0.75,
    near_mm: float = NEAR_MM,
    min_separation_mm: float = MIN_SEPARATION_MM,
) -> AmbiguityReport:
    """The breakdown of the module docstring for the estimated contact locations ``located``
    (N,) mm of every row of ``dataset`` (a StrainDataset that recorded every contact)."""
    if not getattr(dataset, "contacts_recorded", False):
        raise ValueError(
            "location_ambiguity needs a data set that recorded every contact "
            "(contact_forces_n, contact_arcs_mm); this one has the dominant contact only"
        )
    located = np.asarray(located, dtype=np.float64)
    if located.shape != (len(dataset),):
        raise ValueError(
            f"located must have shape ({len(dataset)},) (one location per row), got {located.shape}"
        )
    if not 0.0 <= resolved_from <= 1.0:
        raise ValueError(f"resolved_from must lie in [0, 1], got {resolved_from}")
    contact = np.asarray(dataset.contact, dtype=bool)
    if not contact.any():
        raise ValueError("location_ambiguity: the data set has no row with a contact")
    truth = np.asarray(dataset.force_location_mm, dtype=np.float64)[contact]
    where = located[contact]
    error = np.abs(where - truth)
    forces = np.asarray(dataset.contact_forces_n, dtype=np.float64)[contact]
    arcs = np.asarray(dataset.contact_arcs_mm, dtype=np.float64)[contact]
    ratio = forces[:, 1] / np.maximum(forces[:, 0], 1e-12)
    two = (forces[:, 1] >= MIN_SECOND_N) & (np.abs(arcs[:, 0] - arcs[:, 1]) > min_separation_mm)
    at_first = np.abs(where - arcs[:, 0]) < near_mm
    at_second = np.abs(where - arcs[:, 1]) < near_mm
    total = float(error.sum())
    share = (lambda mask: float(error[mask].sum()) / total) if total > 0 else (lambda mask: 0.0)
    edges = (*RATIO_BANDS, math.inf)
    bands = []
    for low, high in itertools.pairwise(edges):
        band = two & (ratio >= low) & (ratio < high)
        count = int(band.sum())
        bands.append(
            AmbiguityBand(
                low=float(low),
                high=1.0 if math.isinf(high) else float(high),
                rows=count,
                at_dominant=float(at_first[band].mean()) if count else math.nan,
                at_second=float(at_second[band].mean()) if count else math.nan,
                mean_error_mm=float(error[band].mean()) if count else math.nan,
                share_of_mean=share(band),
            )
        )
    wrong = two & (ratio >= resolved_from) & at_second & ~at_first
    resolved = error.copy()
    resolved[wrong] = np.abs(arcs[wrong, 0] - truth[wrong]) + np.abs(where[wrong] - arcs[wrong, 1])
    far = error > 20.0
    return AmbiguityReport(
        contact_rows=int(contact.sum()),
        mean_error_mm=float(error.mean()),
        median_error_mm=float(np.median(error)),
        share_over_20mm=share(far),
        rows_over_20mm=float(far.mean()),
        two_contact_rows=int(two.sum()),
        min_separation_mm=float(min_separation_mm),
        bands=tuple(bands),
        resolved_from=float(resolved_from),
        resolved_mean_error_mm=float(resolved.mean()),
    )


def estimated_locations(estimator: Estimator, dataset: Any, batch_size: int = 1024) -> np.ndarray:
    """The (N,) contact location (mm) the paper's metric scores for every row of ``dataset``
    (:func:`~estimators.evaluation.metrics.located_mm`; a stateful estimator, ``+kalman``,
    through each sequence in time order)."""
    out = np.empty(len(dataset))
    for rows, estimate in estimates_over(
        estimator, dataset, batch_size, estimator.stateful, "estimated_locations"
    ):
        out[rows] = located_mm(estimate, dataset.node_arc_mm)
    return out


def format_report(report: AmbiguityReport, title: str) -> str:
    """``report`` as a Markdown table under a one-line summary."""
    lines = [
        f"{title}: {report.contact_rows} rows in contact, location error {report.mean_error_mm:.2f}"
        f" mm mean, {report.median_error_mm:.2f} mm median; rows off by more than 20 mm: "
        f"{100 * report.rows_over_20mm:.1f} %, {100 * report.share_over_20mm:.0f} % of the mean",
        "",
        "| second / first force | rows | at the dominant contact | at the second | mean error (mm)"
        " | share of the mean |",
        "|---|---|---|---|---|---|",
    ]
    for band in report.bands:
        lines.append(
            f"| {band.low:.2f}-{band.high:.2f} | {band.rows} | {100 * band.at_dominant:.0f} % | "
            f"{100 * band.at_second:.0f} % | {band.mean_error_mm:.1f} | "
            f"{100 * band.share_of_mean:.0f} % |"
        )
    lines += [
        "",
        f"{report.two_contact_rows} rows have two contacts more than "
        f"{report.min_separation_mm:g} mm "
        f"apart. Had every estimate at the second contact of a pair of at least "
        f"{report.resolved_from:.2f} found the first as well, the mean would be "
        f"{report.resolved_mean_error_mm:.2f} mm.",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from estimators.data import StrainDataset

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="a data set that recorded every contact")
    parser.add_argument("--estimator", required=True, help="a registry name")
    parser.add_argument("--resolved-from", type=float, default=0.75)
    args = parser.parse_args(argv)
    dataset = StrainDataset.load(args.data)
    estimator = make_estimator(args.estimator, num_nodes=dataset.strains_ue.shape[1])
    report = location_ambiguity(
        estimated_locations(estimator, dataset), dataset, resolved_from=args.resolved_from
    )
    print(format_report(report, f"{args.estimator} on {args.data}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
