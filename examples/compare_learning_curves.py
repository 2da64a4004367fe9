"""Overlay the learning curves of several methods, each one or more ``fbg train-agent`` runs
(seeds): median over seeds and their range, against env steps and against training wall time.

Run: ``python examples/compare_learning_curves.py PPO=results/ppo/seed0,results/ppo/seed1
SAC=results/sac/seed0 --out curves.png`` (each argument is ``label=dir[,dir...]``, the
directories being runs' ``--out`` holding ``learning_curve.csv``; a bare directory is its own
label; ``--source train`` plots the training-episode rows instead of the evaluations).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.sb3.curve import plot_seed_curves


def parse_groups(specs: list[str]) -> dict[str, list[Path]]:
    """``label=dir[,dir...]`` (or a bare ``dir``) arguments as label -> run directories."""
    groups: dict[str, list[Path]] = {}
    for spec in specs:
        label, _, dirs = spec.rpartition("=")
        runs = [Path(d) for d in dirs.split(",") if d]
        if not runs:
            raise SystemExit(f"no run directory in {spec!r}")
        groups.setdefault(label or runs[0].name, []).extend(runs)
    return groups


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="label=dir[,dir...] (one dir per seed)")
    parser.add_argument("--source", choices=("eval", "train"), default="eval")
    parser.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    args = parser.parse_args()
    try:
        path = plot_seed_curves(parse_groups(args.runs), args.out, args.source)
    except ValueError as error:
        parser.error(str(error))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
