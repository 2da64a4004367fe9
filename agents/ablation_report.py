"""The ablation's statistics and reports: bootstrap confidence intervals, the per-(controller,
estimator) aggregate, and ``ablation.md`` / ``ablation.csv`` / ``ablation.png``.

Metrics are the per-episode records of :func:`agents.ablation.run_episode` (forces in N, times
in s, tip errors in mm, force errors in mN).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.utils.atomic_files import atomic_write

SCRIPTED = "scripted"
#: Metrics aggregated per (controller, estimator), in table order.
METRICS: tuple[str, ...] = (
    "success",
    "time_to_target_s",
    "mean_force_n",
    "max_force_n",
    "over_limit_fraction",
    "tip_error_mm",
    "force_error_mn",
)
BOOTSTRAP_RESAMPLES = 2000


# ---------------------------------------------------------------------------- statistics
def bootstrap_ci(
    values: Sequence[float], confidence: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float, float, int]:
    """Mean and percentile-bootstrap CI of the finite ``values``: (mean, low, high, n).

    Seeded (``default_rng(0)``) so tables are reproducible; NaN for no finite value.
    """
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean, 1
    rng = np.random.default_rng(0)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return mean, float(low), float(high), int(x.size)


def aggregate(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (controller, estimator): episodes and each metric's mean, CI low/high."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["controller"], record["estimator"]), []).append(record)
    rows = []
    for (controller, estimator), group in groups.items():
        row: dict[str, Any] = {
            "controller": controller,
            "estimator": estimator,
            "episodes": len(group),
        }
        for metric in METRICS:
            mean, low, high, _ = bootstrap_ci([float(r[metric]) for r in group])
            row[metric], row[f"{metric}_lo"], row[f"{metric}_hi"] = mean, low, high
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- reports
def _fmt(row: dict[str, Any], metric: str, scale: float = 1.0, digits: int = 2) -> str:
    mean = row[metric]
    if not math.isfinite(mean):
        return "n/a"
    lo, hi = row[f"{metric}_lo"] * scale, row[f"{metric}_hi"] * scale
    return f"{mean * scale:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table of :func:`aggregate` rows (mean [95% CI])."""
    header = (
        "| controller | estimator | episodes | success % | time to target (s) | mean force (N) "
        "| max force (N) | over limit % | tip error (mm) | force error (mN) |"
    )
    lines = [header, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r['estimator']} | {r['episodes']} "
            f"| {_fmt(r, 'success', 100, 0)} | {_fmt(r, 'time_to_target_s')} "
            f"| {_fmt(r, 'mean_force_n', 1, 3)} | {_fmt(r, 'max_force_n', 1, 3)} "
            f"| {_fmt(r, 'over_limit_fraction', 100, 1)} | {_fmt(r, 'tip_error_mm')} "
            f"| {_fmt(r, 'force_error_mn', 1, 0)} |"
        )
    return "\n".join(lines) + "\n"


def write_reports(rows: Sequence[dict[str, Any]], out_dir: Path) -> dict[str, Path]:
    """Write ``ablation.md``, ``ablation.csv`` and ``ablation.png`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "ablation.md"
    text = (
        "# Estimator ablation\n\nMean [95% bootstrap CI] over paired episodes.\n\n"
        + markdown_table(rows)
    )
    _write_text_atomic(md, text)
    columns = ["controller", "estimator", "episodes"] + [
        f"{m}{suffix}" for m in METRICS for suffix in ("", "_lo", "_hi")
    ]
    csv_path = out_dir / "ablation.csv"

    def write_csv(handle) -> None:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r[k] for k in columns})

    atomic_write(csv_path, write_csv, binary=False)
    png = out_dir / "ablation.png"
    _plot(rows, png)
    return {"md": md, "csv": csv_path, "png": png}


def _write_text_atomic(path: Path, text: str) -> None:
    atomic_write(path, lambda handle: handle.write(text), binary=False)


def _plot(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Success and over-limit rate per table row (in table order), one colour per controller,
    95% CI error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    colours = {c: plt.get_cmap("tab10")(i % 10) for i, c in enumerate(controllers)}
    labels = [
        r["estimator"] if r["controller"] == SCRIPTED else f"{r['estimator']}\n{r['controller']}"
        for r in rows
    ]
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 0.55 * len(rows) + 3), 4.2))
    x = np.arange(len(rows))
    for panel, (metric, label) in zip(
        axes,
        (("success", "success rate (%)"), ("over_limit_fraction", "steps over limit (%)")),
        strict=True,
    ):
        means = np.array([100 * r[metric] for r in rows])
        err = np.nan_to_num(
            np.vstack(
                [
                    means - [100 * r[f"{metric}_lo"] for r in rows],
                    [100 * r[f"{metric}_hi"] for r in rows] - means,
                ]
            ),
            nan=0.0,
        )
        panel.bar(
            x,
            np.nan_to_num(means),
            0.8,
            yerr=err,
            capsize=2,
            color=[colours[r["controller"]] for r in rows],
        )
        panel.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        panel.set_ylabel(label)
        panel.set_ylim(bottom=0)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[c]) for c in controllers]
    axes[1].legend(handles, controllers, fontsize=7, loc="upper left")
    fig.suptitle("Estimator ablation (mean, 95% bootstrap CI)")
    fig.tight_layout()
    atomic_write(path, lambda stream: fig.savefig(stream, format="png", dpi=110))
    plt.close(fig)
