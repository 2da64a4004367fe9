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
``--alternate NAME [NAME ...]`` times only those estimators at batch 1 and 16, in ``--rounds``
alternated rounds (every estimator once per round; the medians over rounds), so that their
ratios do not read a change of the host's speed between rows.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from estimators.data import StrainDataset
from estimators.registry import available_estimators, make_estimator
from fbg_env.envs.task import DEFAULT_CONTROL_PERIOD_S
from fbg_env.estimation import ACTUATOR_ROW_COLUMNS
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.benchmark import median_seconds


def strains(data: Path, count: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """(count, 40) strains, µε, and (count, 6) actuator rows (insertion mm, roll rad, bend
    rad and their changes over a control step): the data set's first rows, or seeded random
    ones."""
    if data.is_file():
        dataset = StrainDataset.load(data)
        values, rows = dataset.strains_ue, dataset.actuator_rows()
        if rows.shape[1] != ACTUATOR_ROW_COLUMNS:  # the change unknown: zeros
            rows = np.concatenate([rows, np.zeros_like(rows)], axis=1)
        return np.resize(values, (count, values.shape[1])), np.resize(rows, (count, rows.shape[1]))
    rng = np.random.default_rng(0)
    scope = ScopeConfig()
    step = scope.max_rates * DEFAULT_CONTROL_PERIOD_S
    actuators = np.column_stack(
        [
            rng.uniform(*scope.insertion_range_mm, count),
            rng.uniform(-np.pi, np.pi, count),
            rng.uniform(-scope.max_bend_rad, scope.max_bend_rad, count),
            rng.uniform(-step, step, (count, 3)),
        ]
    )
    return rng.normal(0.0, 800.0, size=(count, 40)), actuators


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/static.npz"))
    parser.add_argument("--number", type=int, default=200, help="batch-1 calls per repeat")
    parser.add_argument(
        "--alternate", nargs="+", metavar="NAME", help="time these estimators alternated"
    )
    parser.add_argument("--rounds", type=int, default=30, help="alternated rounds")
    args = parser.parse_args()
    batch, actuators = strains(args.data)
    if args.alternate:
        alternate(args.alternate, batch, actuators, args.number, args.rounds)
        return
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


def alternate(
    names: list[str], batch: np.ndarray, actuators: np.ndarray, number: int, rounds: int
) -> None:
    """Batch-1 and batch-16 latency (ms) of ``names``, each round timing every estimator once
    (``number`` batch-1 calls, ``number // 10`` batch-16 calls); medians over ``rounds``, and
    each estimator's ratio to the first."""
    estimators = [make_estimator(name) for name in names]
    times: dict[str, dict[int, list[float]]] = {name: {1: [], 16: []} for name in names}
    calls = {1: number, 16: max(1, number // 10)}
    for _ in range(rounds):
        for name, estimator in zip(names, estimators, strict=True):
            for size, count in calls.items():
                estimator.reset()
                start = time.perf_counter()
                for _ in range(count):
                    estimator.estimate_with_actuators(batch[:size], actuators[:size])
                times[name][size].append((time.perf_counter() - start) / count)
    medians = {n: {k: statistics.median(v) for k, v in t.items()} for n, t in times.items()}
    first = medians[names[0]]
    width = max(len("estimator"), *map(len, names)) + 1
    print(f"{'estimator':{width}s} {'batch-1 (ms)':>13s} {'ratio':>6s} {'batch-16 (ms)':>14s} "
          f"{'ratio':>6s}")  # fmt: skip
    for name in names:
        one, sixteen = medians[name][1], medians[name][16]
        print(
            f"{name:{width}s} {1e3 * one:13.3f} {one / first[1]:5.2f}x {1e3 * sixteen:14.3f} "
            f"{sixteen / first[16]:5.2f}x"
        )


if __name__ == "__main__":
    main()
