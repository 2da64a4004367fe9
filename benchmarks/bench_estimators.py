"""Latency and throughput of every shipped estimator (a script, not a test).

For each registry name: the batch-1 latency of ``estimate`` (what one env step pays; FC and
Conv1D take their compiled path, :mod:`estimators.compiled_network`), the batch-16 latency
(what one step of the native vector env of 16 sub-envs pays, the same path) and the batch-1024
throughput (what evaluation and data labelling pay; the networks take torch's path). The
strains are 1024 samples of the shipped static data set when ``--data`` exists, otherwise
seeded random strains of the right scale, with the data set's actuator states (or seeded
random ones) for the estimators that read them. The oracle needs ground truth and is skipped.

Run: ``python benchmarks/bench_estimators.py [--data data/static.npz]``. One run on a shared
machine: read the ratios between estimators, not the absolute numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from estimators.data import StrainDataset
from estimators.registry import available_estimators, make_estimator
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.benchmark import median_seconds


def strains(data: Path, count: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """(count, 40) strains, µε, and (count, 3) actuator states (insertion mm, roll rad, bend
    rad): the data set's first rows, or seeded random ones."""
    if data.is_file():
        dataset = StrainDataset.load(data)
        values = dataset.strains_ue
        return np.resize(values, (count, values.shape[1])), np.resize(dataset.actuators, (count, 3))
    rng = np.random.default_rng(0)
    scope = ScopeConfig()
    actuators = np.column_stack(
        [
            rng.uniform(*scope.insertion_range_mm, count),
            rng.uniform(-np.pi, np.pi, count),
            rng.uniform(-scope.max_bend_rad, scope.max_bend_rad, count),
        ]
    )
    return rng.normal(0.0, 800.0, size=(count, 40)), actuators


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/static.npz"))
    parser.add_argument("--number", type=int, default=200, help="batch-1 calls per repeat")
    args = parser.parse_args()
    batch, actuators = strains(args.data)
    names = [name for name in available_estimators() if not name.startswith("oracle")]
    width = max(len("estimator"), *map(len, names)) + 1
    print(
        f"{'estimator':{width}s} {'batch-1 (ms)':>13s} {'batch-16 (ms)':>14s} "
        f"{'batch-1024 (samples/s)':>23s}"
    )
    for name in names:
        estimator = make_estimator(name)

        def rows(n: int, e=estimator) -> None:
            e.estimate_with_actuators(batch[:n], actuators[:n])

        one = median_seconds(lambda: rows(1), args.number, repeats=5)
        estimator.reset()  # a Kalman smoother tracks one batch size per episode
        vector = median_seconds(lambda: rows(16), 20, repeats=5)
        estimator.reset()
        many = median_seconds(lambda: rows(batch.shape[0]), 3, repeats=5)
        rate = batch.shape[0] / many
        print(f"{name:{width}s} {1e3 * one:13.3f} {1e3 * vector:14.3f} {rate:23.0f}")


if __name__ == "__main__":
    main()
