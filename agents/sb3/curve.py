"""The learning curve of a training run: ``learning_curve.csv`` rows and their plot."""

from __future__ import annotations

import csv
import math
import statistics
import time
from pathlib import Path
from typing import Any

from agents.sb3.config import CURVE_COLUMNS
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.paths import PathArg, as_path


class LearningCurve:
    """Rows of :data:`CURVE_COLUMNS`, rewritten atomically as CSV after each append.

    Each row gets ``wall_time_s``: seconds of training since the run started, summed over
    resumes (a resumed curve continues from its last row's value).
    """

    def __init__(self, path: PathArg, resume: bool) -> None:
        path = as_path(path, "path")
        self.path = path
        self.rows: list[dict[str, Any]] = []
        if resume and path.exists():
            with path.open(newline="") as handle:
                self.rows = list(csv.DictReader(handle))
        self._started = time.perf_counter()
        self._wall_offset_s = 0.0

    def append(self, row: dict[str, Any]) -> None:
        wall = self._wall_offset_s + time.perf_counter() - self._started
        self.rows.append({k: row.get(k, "") for k in CURVE_COLUMNS} | {"wall_time_s": wall})

        def write(handle) -> None:
            writer = csv.DictWriter(handle, fieldnames=list(CURVE_COLUMNS))
            writer.writeheader()
            writer.writerows(self.rows)

        atomic_write(self.path, write, binary=False)

    def drop_after(self, timesteps: int) -> None:
        """Forget rows beyond ``timesteps`` (written after the checkpoint a run resumes from);
        ``timesteps < 0`` keeps everything."""
        if timesteps >= 0:
            self.rows = [r for r in self.rows if float(r["timesteps"]) <= timesteps]
        walls = [float(r["wall_time_s"]) for r in self.rows if r.get("wall_time_s")]
        self._wall_offset_s = max(walls, default=0.0)
        self._started = time.perf_counter()

    def last_lambda(self) -> float | None:
        """The newest training row's multiplier (to resume the dual variable), if any."""
        for row in reversed(self.rows):
            if row.get("source") == "train" and row.get("lagrange_lambda") not in ("", None):
                value = float(row["lagrange_lambda"])
                if math.isfinite(value):
                    return value
        return None


def plot_learning_curve(csv_path: PathArg, png_path: PathArg) -> Path | None:
    """Plot return, success rate and cost rate against timesteps (train and eval rows)."""
    csv_path, png_path = as_path(csv_path, "csv_path"), as_path(png_path, "png_path")
    if not csv_path.exists():
        return None
    with csv_path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return None
    import matplotlib  # lazy: only a finished run plots

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    panels = (
        ("mean_return", "mean episode return"),
        ("success_rate", "success rate"),
        ("cost_rate", "cost rate (steps over limit)"),
    )
    for source, style in (("train", "-"), ("eval", "o--")):
        sel = [r for r in rows if r["source"] == source]
        if not sel:
            continue
        x = [float(r["timesteps"]) for r in sel]
        for ax, (key, label) in zip(axes, panels, strict=True):
            y = [float(r[key]) if r[key] not in ("", None) else math.nan for r in sel]
            ax.plot(x, y, style, label=source)
            ax.set_xlabel("timesteps")
            ax.set_ylabel(label)
    axes[0].legend()
    fig.tight_layout()
    atomic_write(png_path, lambda stream: fig.savefig(stream, format="png", dpi=100))
    plt.close(fig)
    return png_path


#: The panels of :func:`plot_seed_curves`: (column, axis label).
SEED_CURVE_PANELS = (
    ("success_rate", "success rate"),
    ("cost_rate", "fraction of steps over the force limit"),
    ("mean_return", "mean episode return"),
)


def read_curve_rows(run_dir: PathArg, source: str = "eval") -> list[dict[str, float]]:
    """The ``source`` rows of ``run_dir/learning_curve.csv`` as floats (NaN where empty)."""
    path = as_path(run_dir, "run_dir") / "learning_curve.csv"
    if not path.exists():
        raise ValueError(f"{path} does not exist: pass a `fbg train-agent --out` directory")
    with path.open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["source"] == source]
    return [
        {k: float(v) if v not in ("", None) else math.nan for k, v in r.items() if k != "source"}
        for r in rows
    ]


def seed_curve_summary(
    run_dirs: list[PathArg], column: str, source: str = "eval"
) -> dict[str, list[float]]:
    """Median, min and max of ``column`` over the runs (seeds) at each timestep all of them
    logged, with the median wall time there: ``{"timesteps", "wall_time_s", "median", "low",
    "high"}`` lists."""
    if not run_dirs:
        raise ValueError("run_dirs must name at least one run")
    return _summary([read_curve_rows(d, source) for d in run_dirs], column)


def _summary(runs_rows: list[list[dict[str, float]]], column: str) -> dict[str, list[float]]:
    """:func:`seed_curve_summary` of runs already read (one list of rows per run)."""
    runs = [{r["timesteps"]: r for r in rows} for rows in runs_rows]
    common = sorted(set.intersection(*(set(r) for r in runs)))
    out: dict[str, list[float]] = {
        k: [] for k in ("timesteps", "wall_time_s", "median", "low", "high")
    }
    for step in common:
        values = [run[step][column] for run in runs]
        walls = [run[step].get("wall_time_s", math.nan) for run in runs]
        out["timesteps"].append(step)
        out["wall_time_s"].append(float(statistics.median(walls)))
        out["median"].append(float(statistics.median(values)))
        out["low"].append(min(values))
        out["high"].append(max(values))
    return out


def plot_seed_curves(
    groups: dict[str, list[PathArg]], png_path: PathArg, source: str = "eval"
) -> Path:
    """One figure of several methods, each a group of runs (seeds): the median over seeds
    (line with markers), their range (band) and each seed (thin lines) of success rate, cost
    rate and return, against env steps (top row) and against training wall time (bottom
    row)."""
    if not groups:
        raise ValueError("groups must hold at least one label -> run directories")
    png = as_path(png_path, "png_path")
    import matplotlib  # lazy: only plotting needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(SEED_CURVE_PANELS), figsize=(13, 6.4), squeeze=False)
    for label, run_dirs in groups.items():
        if not run_dirs:
            raise ValueError(f"group {label!r} must name at least one run")
        runs_rows = [read_curve_rows(d, source) for d in run_dirs]  # each CSV read once
        seeds = f"{label} ({len(run_dirs)} seed{'s' if len(run_dirs) > 1 else ''})"
        for col, (column, title) in enumerate(SEED_CURVE_PANELS):
            summary = _summary(runs_rows, column)
            for row, (key, scale, xlabel) in enumerate(
                (("timesteps", 1e-3, "env steps (thousands)"), ("wall_time_s", 1 / 60, "min"))
            ):
                ax = axes[row][col]
                x = [v * scale for v in summary[key]]
                (line,) = ax.plot(x, summary["median"], "o-", ms=3, label=seeds)
                ax.fill_between(
                    x, summary["low"], summary["high"], color=line.get_color(), alpha=0.2
                )
                for rows in runs_rows if len(runs_rows) > 1 else []:  # each seed, thin
                    ax.plot(
                        [r[key] * scale for r in rows],
                        [r[column] for r in rows],
                        "-",
                        lw=0.7,
                        alpha=0.5,
                        color=line.get_color(),
                    )
                ax.set_xlabel(f"training {xlabel}" if row else xlabel)
                ax.set_ylabel(title)
    handles, labels = axes[0][0].get_legend_handles_labels()
    columns = min(len(labels), 3)  # legend rows of at most three runs, so it fits the width
    fig.legend(handles, labels, loc="lower center", ncol=columns, frameon=False)
    fig.suptitle(
        f"{source} rows of learning_curve.csv: median over seeds (markers), each seed (thin), "
        "their range (band)"
    )
    legend_rows = -(-len(labels) // columns) if labels else 0
    fig.tight_layout(rect=(0, 0.035 * legend_rows + 0.025, 1, 1))
    atomic_write(png, lambda stream: fig.savefig(stream, format="png", dpi=100))
    plt.close(fig)
    return png
