"""The process pool of the generators: seeded tasks run in task order on worker processes, each
holding one :class:`~estimators.data.protocols.SimulationProtocol` (the result does not depend
on the number of workers)."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
from tqdm.auto import tqdm

from estimators.data.protocols import GeneratorSettings, SimulationProtocol

# ---------------------------------------------------------------------- workers
_WORKER: dict[str, SimulationProtocol] = {}


def _init_worker(settings: GeneratorSettings) -> None:
    _WORKER["generator"] = SimulationProtocol(settings)


def _run_tasks(
    tasks: list[tuple[int, np.random.SeedSequence]],
) -> list[tuple[int, list[dict], dict]]:
    generator = _WORKER["generator"]
    return [(index, *generator.run(index, seed)) for index, seed in tasks]


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def generate_rows(
    settings: GeneratorSettings,
    count: int,
    seed: int,
    workers: int | None,
    progress: bool,
    chunk_size: int,
    mp_context: str,
    unit: str,
) -> tuple[list[dict], list[dict], dict]:
    """Run ``count`` tasks (seeded from ``seed``) on ``workers`` processes, in task order."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"the number of {unit}s must be an int >= 1, got {count!r}")
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1 (or None for all cores), got {workers}")
    workers = min(workers, count)
    seeds = np.random.SeedSequence(seed).spawn(count)
    tasks = list(enumerate(seeds))
    chunks = [tasks[i : i + chunk_size] for i in range(0, count, chunk_size)]
    results: dict[int, tuple[list[dict], dict]] = {}

    start = time.perf_counter()
    with tqdm(total=count, unit=unit, disable=not progress, desc=f"{settings.kind} data") as bar:
        if workers == 1:
            generator = SimulationProtocol(settings)
            try:
                for index, child in tasks:
                    results[index] = generator.run(index, child)
                    bar.update(1)
            finally:
                generator.close()
        else:
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=mp.get_context(mp_context),
                initializer=_init_worker,
                initargs=(settings,),
            ) as pool:
                futures = [pool.submit(_run_tasks, chunk) for chunk in chunks]
                for future in as_completed(futures):
                    for index, rows, info in future.result():
                        results[index] = (rows, info)
                    bar.update(len(future.result()))
    wall = time.perf_counter() - start
    rows = [row for index in range(count) for row in results[index][0]]
    infos = [results[index][1] for index in range(count)]
    timing = {
        "wall_s": wall,
        "workers": workers,
        {"sample": "samples", "trajectory": "trajectories"}.get(unit, unit) + "_per_s": (
            count / wall if wall > 0 else float("inf")
        ),
        "rows_per_s": len(rows) / wall if wall > 0 else float("inf"),
    }
    return rows, infos, timing
