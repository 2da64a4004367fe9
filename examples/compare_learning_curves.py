"""Overlay the learning curves of several ``fbg train-agent`` runs (eval rows) in one figure.

Run: ``python examples/compare_learning_curves.py results/ppo_a results/ppo_b --out curves.png``
(each argument is a run's ``--out`` directory holding ``learning_curve.csv``; a ``label=dir``
argument names its curve).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from fbg_env.utils.atomic_files import atomic_write

PANELS = (
    ("mean_return", "mean episode return"),
    ("success_rate", "success rate"),
    ("cost_rate", "fraction of steps over the force limit"),
)


def read_curve(run_dir: Path, source: str = "eval") -> dict[str, list[float]]:
    """Columns of the ``source`` rows of ``run_dir/learning_curve.csv`` as float lists."""
    path = run_dir / "learning_curve.csv"
    if not path.exists():
        raise ValueError(f"{path} does not exist: pass a `fbg train-agent --out` directory")
    with path.open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["source"] == source]
    keys = ("timesteps", *(k for k, _ in PANELS))
    return {k: [float(r[k]) if r[k] else math.nan for r in rows] for k in keys}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories, optionally label=dir")
    parser.add_argument("--source", choices=("eval", "train"), default="eval")
    parser.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    args = parser.parse_args()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(13, 3.6))
    for spec in args.runs:
        label, _, directory = spec.rpartition("=")
        run = Path(directory)
        curve = read_curve(run, args.source)
        for ax, (key, title) in zip(axes, PANELS, strict=True):
            ax.plot(curve["timesteps"], curve[key], "o-", label=label or run.name)
            ax.set_xlabel("timesteps")
            ax.set_ylabel(title)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    fig.suptitle(f"{args.source} rows of learning_curve.csv")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    atomic_write(args.out, lambda stream: fig.savefig(stream, format="png", dpi=100))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
