"""``fbg evaluate-estimators``: the paper's accuracy tables for every estimator, plus a plot.

Static rows are the held-out 20 % of the static set (the split the pretrained networks were
trained beside); dynamic (and robustness) sets are used whole. ``+kalman`` estimators run through
each sequence in time order.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimators.data import StrainDataset
from estimators.evaluation.metrics import METRICS, estimate_rows, evaluate, format_table
from estimators.evaluation.paper_tables import PAPER_TABLES, format_comparison
from estimators.pretrained_files import held_out
from estimators.registry import (
    KALMAN_SUFFIX,
    available_estimators,
    default_estimators,
    estimator_from_checkpoint,
    make_estimator,
)
from fbg_env.utils.atomic_files import atomic_write

_DISPLAY = {
    "model": "Model",
    "fc": "FC",
    "lstm": "LSTM",
    "conv1d": "Conv1D",
    "conv1d_components": "Conv1D (kappa cos/sin head)",
    "conv1d_kidney": "Conv1D kidney (components head, kidney data)",
    "conv1d_kidney_location": "Conv1D kidney, location loss (components head, kidney data)",
    "conv1d_kidney_cosine": "Conv1D kidney, cosine learning rate (components head, kidney data)",
    "conv1d_kidney_location_cosine": (
        "Conv1D kidney, location loss, cosine learning rate (components head, kidney data)"
    ),
    "conv1d_kidney_actuators": (
        "Conv1D kidney, location loss, cosine learning rate, actuator inputs (components head, "
        "kidney data)"
    ),
    "conv1d_kidney_motion": (
        "Conv1D kidney, location loss, cosine learning rate, actuator inputs and motion "
        "(components head, kidney data)"
    ),
    "conv1d_augmented": "Conv1D augmented (components head, shape loss x30, 2.5x device spread)",
    "conv1d_kidney_in_situ": "Conv1D kidney, location loss, in-situ calibrated strains",
    "paper_fc": "FC (one device)",
    "paper_lstm": "LSTM (one device)",
    "paper_conv1d": "Conv1D (one device)",
    "paper_conv1d_components": "Conv1D (one device, kappa cos/sin head, shape loss x30)",
    "paper_conv1d_components_location": (
        "Conv1D (one device, kappa cos/sin head, shape loss x30, location loss)"
    ),
    "paper_conv1d_components_location_k5": (
        "Conv1D (one device, kappa cos/sin head, shape loss x30, location loss, kernel 5)"
    ),
    "oracle": "Oracle",
}
_PAPER_PREFIX = "paper_"
#: Variants compared with the paper's row of the architecture they vary.
_PAPER_ARCHITECTURE = {
    "conv1d_components": "conv1d",
    "conv1d_components_location": "conv1d",
    "conv1d_components_location_k5": "conv1d",
}


def display_name(name: str) -> str:
    base = name.removesuffix(KALMAN_SUFFIX)
    label = _DISPLAY.get(base, base)
    return label + (" + Kalman" if name.endswith(KALMAN_SUFFIX) else "")


def paper_row(name: str) -> str:
    """The paper's table row an estimator is compared with ("" if none): ``model``, the paper's
    three networks (``fc``/``paper_fc``, ... with or without ``+kalman``), and the Conv1D with
    the curvature-vector head (``conv1d_components``, ``paper_conv1d_components`` and its
    location-loss variant) beside the paper's Conv1D, the architecture they vary."""
    base = name.removesuffix(KALMAN_SUFFIX).removeprefix(_PAPER_PREFIX)
    base = _PAPER_ARCHITECTURE.get(base, base)
    return _DISPLAY[base] if base in ("model", "fc", "lstm", "conv1d") else ""


def evaluate_all(
    names: Sequence[str],
    dataset: Any,
    checkpoints: dict[str, str | os.PathLike[str]] | None = None,
) -> dict[str, dict[str, Any]]:
    """:func:`~estimators.evaluation.metrics.evaluate` for each estimator name on ``dataset``;
    a name in ``checkpoints`` is the learned estimator of that checkpoint file (.pt, e.g. one
    ``fbg train-estimator --out`` wrote), the others come from the registry."""
    results = {}
    for name in names:
        estimator = named_estimator(name, dataset.strains_ue.shape[1], checkpoints)
        results[name] = evaluate(estimator, dataset, temporal=estimator.stateful)
    return results


def named_estimator(
    name: str, num_nodes: int, checkpoints: dict[str, str | os.PathLike[str]] | None = None
) -> Any:
    """The registry's estimator ``name``, or the learned estimator of the checkpoint file
    ``checkpoints[name]`` named ``name`` (ValueError if it does not have ``num_nodes`` nodes)."""
    if not checkpoints or name not in checkpoints:
        return make_estimator(name, num_nodes=num_nodes)
    estimator = estimator_from_checkpoint(name, checkpoints[name], num_nodes)
    estimator.name = name
    return estimator


def _csv_rows(set_name: str, results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for name, metrics in results.items():
        row: dict[str, Any] = {"set": set_name, "estimator": name}
        for key in METRICS:
            row[f"{key}_mean"] = metrics[key]["mean"]
            row[f"{key}_std"] = metrics[key]["std"]
        strong = metrics["force_location_error_strong_mm"]
        row["force_location_error_strong_mm_mean"] = strong["mean"]
        row["force_location_error_strong_mm_std"] = strong["std"]
        row["contact_accuracy"] = metrics["contact_accuracy"]
        row["num_samples"] = metrics["num_samples"]
        rows.append(row)
    return rows


def plot_examples(
    names: Sequence[str],
    dataset: Any,
    out: Path,
    count: int = 4,
    seed: int = 0,
    checkpoints: dict[str, str | os.PathLike[str]] | None = None,
) -> Path:
    """Estimated vs true shape (x-z plane of the tube base frame) and force distribution for
    ``count`` samples with contact (``checkpoints``: as :func:`evaluate_all`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    touching = np.flatnonzero(dataset.contact)
    rows = np.sort(rng.choice(touching, size=min(count, touching.size), replace=False))
    estimates = {
        name: estimate_rows(
            named_estimator(name, dataset.strains_ue.shape[1], checkpoints), dataset, rows
        )
        for name in names
        if not name.endswith(KALMAN_SUFFIX)
    }
    fig, axes = plt.subplots(2, len(rows), figsize=(3.6 * len(rows), 6.4), squeeze=False)
    arcs = dataset.node_arc_mm
    for column, row in enumerate(rows):
        shape_ax, force_ax = axes[0, column], axes[1, column]
        truth = dataset.node_positions_mm[row]
        shape_ax.plot(truth[:, 0], truth[:, 2], "ko", ms=3, label="truth")
        force_ax.bar(
            dataset.force_location_mm[row],
            dataset.force_n[row],
            width=2.0,
            color="k",
            label=f"truth {1000 * dataset.force_n[row]:.0f} mN",
        )
        for name, estimate in estimates.items():
            shape_ax.plot(
                estimate.node_positions_mm[column, :, 0],
                estimate.node_positions_mm[column, :, 2],
                "-",
                label=display_name(name),
            )
            if estimate.has_force:
                force_ax.plot(
                    arcs, estimate.force_distribution_n[column], "-", label=display_name(name)
                )
        shape_ax.set_aspect("equal")
        shape_ax.set_title(f"sample {row}")
        shape_ax.set_xlabel("x (mm)")
        force_ax.set_xlabel("arc (mm)")
        shape_ax.grid(alpha=0.3)
        force_ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("z (mm)")
    axes[1, 0].set_ylabel("force (N)")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return atomic_write(out, lambda stream: stream.write(buffer.getvalue()))


def _print_and_write(path: Path, heading: str, table: str) -> None:
    """Print a Markdown section and write it (atomically) to ``path``."""
    print(f"\n## {heading}\n\n{table}")
    atomic_write(path, lambda stream: stream.write(f"## {heading}\n\n{table}\n"), binary=False)


def _named_file(
    parser: argparse.ArgumentParser, flag: str, item: str, taken: Sequence[str]
) -> tuple[str, Path]:
    """``flag``'s ``NAME=PATH`` value ``item``: NAME a new identifier (not in ``taken``), PATH an
    existing file (a usage error otherwise)."""
    name, _, path = item.partition("=")
    if not name or not path or not name.isidentifier() or name in taken:
        parser.error(
            f"{flag} expects NAME=PATH with a new identifier NAME (not one of {list(taken)}), "
            f"got {item!r}"
        )
    if not Path(path).is_file():
        parser.error(f"{flag} {name}: no such file {path}")
    return name, Path(path)


def main_evaluate(argv: Sequence[str] | None = None) -> int:
    """``fbg evaluate-estimators --static S.npz [--dynamic D.npz] [--robust R.npz]
    [--set NAME=PATH ...] [--compare-paper] ...``"""
    parser = argparse.ArgumentParser(
        prog="fbg evaluate-estimators",
        description="Accuracy tables (paper format) of every estimator on held-out data.",
    )
    parser.add_argument("--static", type=Path, required=True, help="static data set (.npz)")
    parser.add_argument("--dynamic", type=Path, default=None, help="dynamic data set (.npz)")
    parser.add_argument(
        "--robust",
        type=Path,
        default=None,
        help="data set with calibration/temperature outside the training range",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="a further data set evaluated whole (repeatable), e.g. kidney=data/kidney_test.npz: "
        "kidney trajectories in anatomies no estimator trained on",
    )
    parser.add_argument(
        "--estimators",
        nargs="+",
        default=None,
        help="names (default: every available one but the oracle, the one-device "
        "reference networks, paper_*, and the in-situ pipeline's, *_in_situ)",
    )
    parser.add_argument(
        "--checkpoint",
        dest="checkpoints",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="also evaluate the network of a checkpoint file (repeatable), e.g. "
        "mine=runs/conv1d.pt (what fbg train-estimator --out wrote), as row NAME",
    )
    parser.add_argument(
        "--compare-paper",
        action="store_true",
        help="also write the static and dynamic tables side by side with the paper's Tables I "
        "and II (paper_<set>.md)",
    )
    parser.add_argument("--out", type=Path, default=Path("results/estimators"))
    args = parser.parse_args(None if argv is None else list(argv))
    valid = available_estimators()
    names = args.estimators or [n for n in default_estimators() if not n.startswith("oracle")]
    unknown = [n for n in names if n not in valid]
    if unknown:
        parser.error(f"unknown estimator(s) {unknown}; valid names: {', '.join(valid)}")
    checkpoints: dict[str, Path] = {}
    for item in args.checkpoints:
        name, path = _named_file(parser, "--checkpoint", item, taken=[*valid, *checkpoints])
        checkpoints[name] = path
    names = [*names, *checkpoints]
    static = StrainDataset.load(args.static)
    static_rows = held_out(static)
    sets = {"static": static_rows}
    if args.dynamic is not None:
        sets["dynamic"] = StrainDataset.load(args.dynamic)
    if args.robust is not None:
        sets["robust"] = StrainDataset.load(args.robust)
    for item in args.sets:
        name, path = _named_file(parser, "--set", item, taken=sorted(sets))
        sets[name] = StrainDataset.load(path)
    csv_rows: list[dict[str, Any]] = []
    for set_name, dataset in sets.items():
        try:
            results = evaluate_all(names, dataset, checkpoints)
        except ValueError as error:  # e.g. a checkpoint of another fiber layout
            parser.error(str(error))
        labelled = {display_name(n): r for n, r in results.items()}
        table = format_table(
            labelled,
            strong_contacts=set_name not in PAPER_TABLES,  # beyond the paper's sets
        )
        title = f"{set_name} ({len(dataset)} samples, {int(dataset.contact.sum())} with contact)"
        _print_and_write(args.out / f"estimators_{set_name}.md", title, table)
        csv_rows += _csv_rows(set_name, results)
        if args.compare_paper and set_name in PAPER_TABLES:
            rows = {display_name(n): paper_row(n) for n in results}
            comparison = format_comparison(set_name, labelled, rows)
            heading = f"{title}, beside the paper's Table {'I' if set_name == 'static' else 'II'}"
            _print_and_write(args.out / f"paper_{set_name}.md", heading, comparison)

    def write_csv(stream) -> None:
        writer = csv.DictWriter(stream, fieldnames=list(csv_rows[0]))
        writer.writeheader()
        for row in csv_rows:
            writer.writerow(
                {k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
            )

    atomic_write(args.out / "estimators.csv", write_csv, binary=False)
    plot = plot_examples(names, static_rows, args.out / "estimators.png", checkpoints=checkpoints)
    print(f"\nwrote {args.out}/estimators_*.md, estimators.csv and {plot}")
    return 0
