"""The paper's metrics (Tables I and II) for any estimator on a labelled strain data set.

Per sample:

* tip position error (mm): Euclidean distance of the estimated tip to the true one;
* shape error (mm): mean over the M sensing nodes of the Euclidean node position error;
* force magnitude error (mN): |estimated - true| contact force, over all samples (no contact is a
  true force of 0);
* force location error (mm): |estimated - true| contact location, over the samples with a true
  contact only. The estimated location is the one the estimate reports where it reports a
  contact, and the arc of its force distribution's peak where it reports none: the paper's
  ``x_c = argmax_i F_i``, which has no threshold. (The learned estimators report location 0 at
  or below the 20 mN contact threshold, the data sets' convention for no contact; scoring that
  0 would cost a 15 mN contact the network placed right its whole arc position.
  ``examples/errors_by_force.py`` prints both.)

Each is reported as mean and std (population std, ``ddof=0``) over the samples. Estimators without
force (the model-based one) get NaN force metrics, shown as "NA" by :func:`format_table`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from estimators.interface import Estimate, Estimator

#: Metric keys in table order, with the paper's column titles.
METRICS: dict[str, str] = {
    "tip_position_error_mm": "Tip position error (mm)",
    "shape_error_mm": "Shape error (mm)",
    "force_magnitude_error_mN": "Force magnitude error (mN)",
    "force_location_error_mm": "Force location error (mm)",
}


#: Contacts the controller acts on: at least a fifth of the 0.5 N force limit, N. Below it a
#: contact barely bends the tube (its location is poorly defined in the strains).
STRONG_CONTACT_N = 0.1


def _summary(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0 or not np.all(np.isfinite(values)):
        return {"mean": math.nan, "std": math.nan, "count": int(values.size)}
    return {"mean": float(values.mean()), "std": float(values.std()), "count": int(values.size)}


def located_mm(estimate: Estimate, node_arc_mm: np.ndarray) -> np.ndarray:
    """The (B,) contact location (mm) the metrics score: ``estimate.force_location_mm`` where it
    reports a contact or its force distribution is not finite (estimators without force: NaN),
    else the arc of the node where its force distribution peaks (the paper's argmax)."""
    distribution = np.asarray(estimate.force_distribution_n, dtype=np.float64)
    finite = np.all(np.isfinite(distribution), axis=1)
    peak = np.asarray(node_arc_mm, dtype=np.float64)[np.argmax(np.nan_to_num(distribution), axis=1)]
    reported = np.asarray(estimate.force_location_mm, dtype=np.float64)
    return np.where(np.asarray(estimate.contact, dtype=bool) | ~finite, reported, peak)


def sample_errors(
    estimate: Estimate, truth: Any, rows: np.ndarray | slice
) -> dict[str, np.ndarray]:
    """Per-sample errors of ``estimate`` against ``truth`` (a StrainDataset-like object) rows.

    Returns tip (B,) mm, shape (B,) mm, force magnitude (B,) mN, force location (B,) mm (NaN
    where the true sample has no contact) and the true contact mask (B,).
    """
    tip = np.linalg.norm(estimate.tip_mm - truth.tip_mm[rows], axis=-1)
    shape = np.linalg.norm(estimate.node_positions_mm - truth.node_positions_mm[rows], axis=-1)
    force = 1000.0 * np.abs(estimate.force_n - truth.force_n[rows])
    contact = np.asarray(truth.contact[rows], dtype=bool)
    located = located_mm(estimate, truth.node_arc_mm)
    location = np.where(contact, np.abs(located - truth.force_location_mm[rows]), np.nan)
    return {
        "tip_position_error_mm": tip,
        "shape_error_mm": shape.mean(axis=-1),
        "force_magnitude_error_mN": force,
        "force_location_error_mm": location,
        "contact": contact,
        "estimated_contact": np.asarray(estimate.contact, dtype=bool),
        "true_force_n": np.asarray(truth.force_n[rows], dtype=np.float64),
    }


def estimates_over(
    estimator: Estimator,
    dataset: Any,
    batch_size: int = 1024,
    temporal: bool = False,
    caller: str = "estimates_over",
) -> Iterator[tuple[slice, Estimate]]:
    """``estimator``'s estimates of every row of ``dataset`` as ``(rows, estimate)``: batches
    of ``batch_size`` rows in order, or, ``temporal`` (stateful estimators, ``+kalman``), one
    row at a time through each sequence in time order after ``estimator.reset()``. ValueError
    (naming ``caller``) for an empty data set or a batch size below 1."""
    n = len(dataset)
    if n == 0:
        raise ValueError(f"{caller}: the data set is empty")
    if batch_size < 1:
        raise ValueError(f"{caller}: batch_size must be >= 1, got {batch_size}")
    estimator.reset()
    if temporal:
        order = np.lexsort((dataset.time_index, dataset.sequence_id))
        previous = None
        for row in order:
            if dataset.sequence_id[row] != previous:
                estimator.reset()
                previous = dataset.sequence_id[row]
            rows = slice(row, row + 1)
            yield rows, estimate_rows(estimator, dataset, rows)
    else:
        for start in range(0, n, batch_size):
            rows = slice(start, min(start + batch_size, n))
            yield rows, estimate_rows(estimator, dataset, rows)


def estimate_rows(estimator: Estimator, dataset: Any, rows: slice | np.ndarray) -> Estimate:
    """``estimator``'s estimate of ``dataset``'s rows ``rows``: of their strains, and of their
    actuator rows too for an estimator that reads them (``uses_actuators``): the state and
    its change over the last control step where the data set knows it (``actuator_rows``),
    else the state (enough for an estimator that does not read the change)."""
    if getattr(estimator, "uses_actuators", False):
        reader = getattr(dataset, "actuator_rows", None)
        actuators = dataset.actuators[rows] if reader is None else reader(rows)
        return estimator.estimate_with_actuators(dataset.strains_ue[rows], actuators)
    return estimator.estimate(dataset.strains_ue[rows])


def evaluate(
    estimator: Estimator, dataset: Any, batch_size: int = 1024, temporal: bool = False
) -> dict[str, Any]:
    """The paper's metrics of ``estimator`` on ``dataset`` (a StrainDataset).

    Args:
        estimator: any :class:`Estimator` that needs no ground truth (not the oracle).
        dataset: rows with ``strains_ue`` (µε) and the true ``tip_mm``, ``node_positions_mm``,
            ``force_n`` (N), ``force_location_mm`` (mm), ``contact``; for ``temporal`` also
            ``sequence_id`` and ``time_index``.
        batch_size: rows per ``estimate`` call (independent rows; ignored when ``temporal``).
        temporal: for stateful estimators (``+kalman``): each sequence is fed one row at a time in
            time order after ``estimator.reset()``.

    Returns:
        ``{metric: {"mean", "std", "count"}}`` for the four :data:`METRICS`, plus
        ``"force_magnitude_error_contact_mN"`` (true-contact samples only),
        ``"force_location_error_strong_mm"`` (true contacts of at least
        :data:`STRONG_CONTACT_N`),
        ``"contact_accuracy"`` (fraction of samples whose contact flag is right, NaN without
        force), ``"num_samples"`` and ``"num_contact"``.
    """
    n = len(dataset)
    parts: list[dict[str, np.ndarray]] = []
    has_force = True
    for rows, estimate in estimates_over(estimator, dataset, batch_size, temporal, "evaluate"):
        has_force &= estimate.has_force
        parts.append(sample_errors(estimate, dataset, rows))
    errors = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    contact = errors["contact"]
    strong = contact & (errors["true_force_n"] >= STRONG_CONTACT_N)
    result: dict[str, Any] = {
        "tip_position_error_mm": _summary(errors["tip_position_error_mm"]),
        "shape_error_mm": _summary(errors["shape_error_mm"]),
        "force_magnitude_error_mN": _summary(errors["force_magnitude_error_mN"]),
        "force_location_error_mm": _summary(errors["force_location_error_mm"][contact]),
        "force_magnitude_error_contact_mN": _summary(errors["force_magnitude_error_mN"][contact]),
        "force_location_error_strong_mm": _summary(errors["force_location_error_mm"][strong]),
        "contact_accuracy": float(np.mean(errors["estimated_contact"] == contact))
        if has_force
        else math.nan,
        "num_samples": int(n),
        "num_contact": int(contact.sum()),
    }
    if not has_force:
        for key in (
            "force_magnitude_error_mN",
            "force_magnitude_error_contact_mN",
            "force_location_error_mm",
            "force_location_error_strong_mm",
        ):
            result[key] = {"mean": math.nan, "std": math.nan, "count": result[key]["count"]}
    return result


def format_cell(metric: Any, digits: int = 2) -> str:
    """``"mean ± std"`` of a metric summary; "NA" if it is missing or not finite."""
    if not isinstance(metric, Mapping):
        return "NA"
    mean, std = metric.get("mean"), metric.get("std")
    if mean is None or std is None or not (math.isfinite(mean) and math.isfinite(std)):
        return "NA"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def format_table(
    rows: Mapping[str, Mapping[str, Any]], digits: int = 2, strong_contacts: bool = False
) -> str:
    """A Markdown table like the paper's: one row per estimator name, "mean ± std" cells.

    ``rows`` maps a name (e.g. "Conv1D") to an :func:`evaluate` result; missing or non-finite
    metrics (estimators without force) print as "NA". ``strong_contacts`` adds a column beyond
    the paper's: the force location error over true contacts of at least
    :data:`STRONG_CONTACT_N`.
    """
    columns = dict(METRICS)
    if strong_contacts:
        columns["force_location_error_strong_mm"] = (
            f"Force location error, contacts >= {STRONG_CONTACT_N:g} N (mm)"
        )
    header = "| | " + " | ".join(columns.values()) + " |"
    rule = "|---|" + "---|" * len(columns)
    lines = [header, rule]
    for name, metrics in rows.items():
        cells = [format_cell(metrics.get(key), digits) for key in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = [
    "METRICS",
    "STRONG_CONTACT_N",
    "estimate_rows",
    "estimates_over",
    "evaluate",
    "format_cell",
    "format_table",
    "sample_errors",
]
