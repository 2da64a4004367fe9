"""The paper's Tables I and II (its reported accuracy), and our results printed beside them.

The numbers below are *citations*: mean ± std as printed in the paper (Table I: static, 1,224
test cases; Table II: dynamic, 20 setups); they are the reference our simulated protocol is
compared with, never an output of this package. Units: mm (tip, shape, location), mN (force).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from estimators.evaluation.metrics import METRICS, format_cell

_KEYS = tuple(METRICS)
_NA = (math.nan, math.nan)


def _row(*cells: tuple[float, float]) -> dict[str, dict[str, float]]:
    return {key: {"mean": mean, "std": std} for key, (mean, std) in zip(_KEYS, cells, strict=True)}


#: ``{set: {paper row name: {metric: {"mean", "std"}}}}`` from the paper (Tables I and II).
PAPER_TABLES: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    "static": {
        "FC": _row((1.82, 1.94), (0.67, 0.55), (40.69, 41.51), (2.58, 4.28)),
        "LSTM": _row((1.56, 1.66), (0.50, 0.41), (37.59, 40.84), (2.67, 4.19)),
        "Conv1D": _row((0.93, 1.03), (0.35, 0.31), (35.25, 38.34), (2.35, 3.38)),
    },
    "dynamic": {
        "Model": _row((5.00, 3.37), (1.55, 0.79), _NA, _NA),
        "LSTM": _row((1.71, 0.85), (0.66, 0.24), (35.26, 24.18), (5.54, 4.35)),
        "Conv1D": _row((1.05, 0.59), (0.48, 0.14), (27.81, 19.54), (3.79, 3.25)),
    },
}


def format_comparison(
    set_name: str,
    ours: Mapping[str, Mapping[str, Any]],
    paper_names: Mapping[str, str],
    digits: int = 2,
) -> str:
    """A Markdown table with, per metric, our result and the paper's side by side.

    Args:
        set_name: ``"static"`` (Table I) or ``"dynamic"`` (Table II).
        ours: our row label -> :func:`~estimators.evaluation.metrics.evaluate` result.
        paper_names: our row label -> the paper's row it reproduces (e.g. ``"Conv1D"``); rows
            the paper does not have show "–" in its columns.
    """
    if set_name not in PAPER_TABLES:
        raise ValueError(f"the paper has tables for {sorted(PAPER_TABLES)}, not {set_name!r}")
    paper = PAPER_TABLES[set_name]
    header = "| | " + " | ".join(f"{title} ours | paper" for title in METRICS.values()) + " |"
    rule = "|---|" + "---|---|" * len(METRICS)
    lines = [header, rule]
    for label, metrics in ours.items():
        reference = paper.get(paper_names.get(label, ""))
        cells = []
        for key in METRICS:
            cells.append(format_cell(metrics.get(key), digits))
            cells.append("–" if reference is None else format_cell(reference[key], digits))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["PAPER_TABLES", "format_comparison"]
