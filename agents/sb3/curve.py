"""The learning curve of a training run: ``learning_curve.csv`` rows and their plot."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from agents.sb3.config import CURVE_COLUMNS
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.paths import PathArg, as_path


class LearningCurve:
    """Rows of :data:`CURVE_COLUMNS`, rewritten atomically as CSV after each append."""

    def __init__(self, path: PathArg, resume: bool) -> None:
        path = as_path(path, "path")
        self.path = path
        self.rows: list[dict[str, Any]] = []
        if resume and path.exists():
            with path.open(newline="") as handle:
                self.rows = list(csv.DictReader(handle))

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append({k: row.get(k, "") for k in CURVE_COLUMNS})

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
