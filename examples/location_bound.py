"""Can the strains place a contact at all? A learned estimator's force location error beside the
Cramér-Rao bound of the location (:mod:`estimators.evaluation.location_bound`), on the contact
rows of a static probe-bench set, binned by the true force and by the true location.

Run: ``python examples/location_bound.py --data data/static_paper.npz --estimators
paper_conv1d_components_location paper_conv1d_components_location_k5`` (``--samples N``
analyses N of the held-out contacts, drawn with ``--seed``; ``--all-rows`` uses every row, not
the 20 % the shipped networks never trained on; ``--plot FILE.png`` draws error against bound,
one panel an estimator; ``--checkpoint NAME=PATH`` adds a network that ``fbg train-estimator
--out`` wrote). About 0.15 s a contact (7 simulations), one bound for all estimators.

Prints per bin: the contacts in it, the median bound with bend, force and temperature known
(``known``) and unknown (``unknown``, what the strains alone give), the share of contacts whose
unknown-nuisance bound exceeds the paper's 2.35 mm (Table I, Conv1D), the mean error of an
estimator at the Bayesian bound (``at bound``: with the spread of the 90 mm contact span as the
prior; indicative), and the estimator's mean and median
location error (the accuracy tables' rule: the argmax of its force distribution
where it reports no contact).
"""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

import numpy as np

from estimators.data import StrainDataset
from estimators.evaluation.location_bound import static_location_bound
from estimators.evaluation.metrics import estimate_rows, located_mm
from estimators.learned import LearnedEstimator
from estimators.pretrained_files import held_out_rows
from estimators.registry import available_estimators, make_estimator

#: Bin edges of the true contact force, N, and of the true contact location, mm.
FORCE_BINS_N = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, np.inf)
LOCATION_BINS_MM = (30.0, 60.0, 90.0, 105.0, np.inf)

#: The paper's Conv1D static force location error (Table I), mm.
PAPER_LOCATION_MM = 2.35

#: The spread of the static protocol's contact locations, mm: the std of a uniform draw over its
#: 90 mm span (what is known of a contact's place before the strains are read).
PRIOR_STD_MM = 90.0 / math.sqrt(12.0)


def at_bound_mm(unknown_nuisance_mm: np.ndarray) -> np.ndarray:
    """An indicative floor of the mean location error (mm) per contact: sqrt(2/pi) times the
    Bayesian (Van Trees) bound ``(bound^-2 + prior^-2)^-1/2``, the prior taken as a Gaussian
    of the contact span's spread (:data:`PRIOR_STD_MM`). Indicative, not a theorem: the span's
    prior is uniform, and the mean absolute error of a non-Gaussian posterior differs."""
    bound = np.asarray(unknown_nuisance_mm, dtype=np.float64)
    return math.sqrt(2.0 / math.pi) / np.sqrt(1.0 / bound**2 + 1.0 / PRIOR_STD_MM**2)


def _line(label: str, bound, errors: np.ndarray, rows: np.ndarray) -> str:
    unknown = bound.unknown_nuisance_mm[rows]
    return (
        f"{label:<16}{rows.sum():>7}{np.median(bound.known_nuisance_mm[rows]):>11.2f}"
        f"{np.median(unknown):>11.2f}{100.0 * np.mean(unknown > PAPER_LOCATION_MM):>12.1f}"
        f"{at_bound_mm(unknown).mean():>11.2f}"
        f"{errors[rows].mean():>12.2f}{np.median(errors[rows]):>12.2f}"
    )


def table(bound, errors: np.ndarray, title: str, node_arc_mm: np.ndarray | None = None) -> str:
    """The printed table: per force bin, per location bin, then all contacts; with the node arcs
    (mm) also what the argmax over the nodes costs a perfect estimator."""
    header = (
        f"{'':<16}{'contacts':>7}{'known (mm)':>11}{'unknown':>11}{'> 2.35 mm %':>12}"
        f"{'error (mm)':>12}{'median':>12}"
    )
    legend = "bound = median Cramer-Rao bound; error = the estimator's location error"
    lines = [title, legend, header]
    for name, values, edges in (
        ("force (N)", bound.true_force_n, FORCE_BINS_N),
        ("location (mm)", bound.true_location_mm, LOCATION_BINS_MM),
    ):
        for low, high in itertools.pairwise(edges):
            rows = (values >= low) & (values < high)
            label = f"{name[:5]} >= {low:g}" if np.isinf(high) else f"{name[:5]} {low:g}-{high:g}"
            if rows.any():
                lines.append(_line(label, bound, errors, rows))
    every = np.ones(bound.rows.size, dtype=bool)
    lines.append(_line("all", bound, errors, every))
    if node_arc_mm is not None:
        grid = np.min(np.abs(bound.true_location_mm[:, None] - node_arc_mm[None, :]), axis=1)
        floor = np.maximum(grid, at_bound_mm(bound.unknown_nuisance_mm))
        lines.append(
            f"the argmax's node grid alone costs {grid.mean():.2f} mm; the larger of it and the "
            f"'at bound' error, per contact: {floor.mean():.2f} mm"
        )
    return "\n".join(lines)


def plot(bound, errors: dict[str, np.ndarray], path: Path) -> None:
    """Error against bound, one panel an estimator, one point a contact, coloured by the true
    force."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1,
        len(errors),
        figsize=(5.0 * len(errors) + 1.5, 5.0),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    floor, limits = 0.05, [0.05, 300.0]
    for ax, (name, error) in zip(axes[0], errors.items(), strict=True):
        points = ax.scatter(
            np.maximum(bound.unknown_nuisance_mm, floor),
            np.maximum(error, floor),
            c=1000.0 * bound.true_force_n,
            s=6,
            cmap="viridis",
        )
        ax.plot(limits, limits, "k--", lw=1, label="error = bound")
        ax.axhline(PAPER_LOCATION_MM, color="tab:red", lw=1, label="paper's mean (2.35 mm)")
        ax.set(
            xscale="log",
            yscale="log",
            xlim=limits,
            ylim=limits,
            xlabel="Cramer-Rao bound (mm)",
            title=f"{name}\nmean error {error.mean():.2f} mm",
        )
        ax.legend(loc="lower right", fontsize=8)
    axes[0, 0].set_ylabel("location error (mm)")
    fig.colorbar(points, ax=axes[0].tolist(), label="true force (mN)")
    fig.suptitle(
        f"{bound.rows.size} held-out contacts; bound with bend, force and temperature unknown",
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a static StrainDataset (.npz)")
    parser.add_argument(
        "--estimators", nargs="+", default=[], help="learned estimators' names (one bound)"
    )
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="also a network from a checkpoint file (.pt) as NAME (repeatable)",
    )
    parser.add_argument("--samples", type=int, default=None, help="contacts to analyse (all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the --samples draw")
    parser.add_argument("--all-rows", action="store_true", help="every row, not the held-out 20 %")
    parser.add_argument("--plot", type=Path, default=None, help="write error vs bound here")
    args = parser.parse_args(argv)
    if not args.data.is_file():
        parser.error(f"--data: no such file {args.data}")
    unknown = [name for name in args.estimators if name not in available_estimators()]
    if unknown:
        parser.error(f"--estimators: unknown {unknown}; valid: {available_estimators()}")
    if args.samples is not None and args.samples < 1:
        parser.error(f"--samples must be >= 1, got {args.samples}")
    estimators = {name: make_estimator(name) for name in args.estimators}
    for spec in args.checkpoint:
        name, sep, path = spec.partition("=")
        if not sep or not name or not Path(path).is_file():
            parser.error(f"--checkpoint: expected NAME=PATH of an existing .pt file, got {spec!r}")
        try:
            estimators[name] = LearnedEstimator(path)
        except ValueError as error:
            parser.error(f"--checkpoint {spec}: {error}")
    if not estimators:
        parser.error("give --estimators and/or --checkpoint")
    not_learned = [n for n, e in estimators.items() if not isinstance(e, LearnedEstimator)]
    if not_learned:
        parser.error(f"--estimators must be learned networks (no '+kalman'), got {not_learned}")
    dataset = StrainDataset.load(args.data)
    if dataset.metadata.get("kind") != "static":
        parser.error(f"--data must be a static set (fbg dataset static), got {args.data}")
    rows = np.arange(len(dataset)) if args.all_rows else held_out_rows(dataset)
    rows = rows[np.asarray(dataset.contact, dtype=bool)[rows]]
    if args.samples is not None and args.samples < rows.size:
        rows = np.sort(np.random.default_rng(args.seed).choice(rows, args.samples, replace=False))
    bound = static_location_bound(dataset, rows)
    errors = {}
    for name, estimator in estimators.items():
        estimate = estimate_rows(estimator, dataset, bound.rows)
        errors[name] = np.abs(located_mm(estimate, dataset.node_arc_mm) - bound.true_location_mm)
        title = f"{name} on {args.data} ({bound.rows.size} contacts)"
        print(table(bound, errors[name], title, np.asarray(dataset.node_arc_mm)))
    if args.plot is not None:
        plot(bound, errors, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
