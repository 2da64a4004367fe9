"""Where the generators' seeded tasks run: chunks of (index, seed) tasks are tasks of
:func:`fbg_env.utils.execution.map_unordered` (this process, local worker processes or Ray), each
worker process holding one :class:`~estimators.data.protocols.SimulationProtocol` that restores
its world before every sample, so the result does not depend on the backend, the number of
workers or the order in which chunks finish."""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from contextlib import closing

import numpy as np
from tqdm.auto import tqdm

from estimators.data.protocols import GeneratorSettings, SimulationProtocol
from fbg_env.utils.execution import (
    TaskFailures,
    check_backend,
    default_workers,
    describe_error,
    map_unordered,
)
from fbg_env.utils.validation import checked_int

# ---------------------------------------------------------------------- workers
# The generator of this process, reused by every chunk with the same settings (a worker process,
# local or Ray, builds its simulator once).
_WORKER: dict[str, object] = {}


def _generator(settings: GeneratorSettings) -> SimulationProtocol:
    if _WORKER.get("settings") != settings:
        _release_generator()
        _WORKER["generator"] = SimulationProtocol(settings)
        _WORKER["settings"] = settings
    generator = _WORKER["generator"]
    assert isinstance(generator, SimulationProtocol)
    return generator


def _release_generator() -> None:
    generator = _WORKER.pop("generator", None)
    _WORKER.pop("settings", None)
    if isinstance(generator, SimulationProtocol):
        generator.close()


Chunk = tuple[GeneratorSettings, list[tuple[int, np.random.SeedSequence]]]


def task_seeds(seed: int, count: int) -> list[np.random.SeedSequence]:
    """The seed of each of ``count`` samples / trajectories of a data set generated with
    ``seed``: one ``SeedSequence(seed)`` spawns a child per task (task ``i`` gets child ``i``)."""
    return np.random.SeedSequence(seed).spawn(count)


def _run_chunk(chunk: Chunk) -> list[tuple[int, list[dict], dict]]:
    """One task: the rows and diagnostics of each (index, seed) of the chunk."""
    settings, tasks = chunk
    generator = _generator(settings)
    return [(index, *generator.run(index, seed)) for index, seed in tasks]


def generate_rows(
    settings: GeneratorSettings,
    count: int,
    seed: int,
    workers: int | None,
    progress: bool,
    chunk_size: int,
    mp_context: str,
    unit: str,
    backend: str = "local",
    ray_address: str | None = None,
) -> tuple[list[dict], list[dict], dict]:
    """Run ``count`` tasks (seeded from ``seed``) in chunks of ``chunk_size`` on ``backend``;
    rows come back in task order.

    ``workers``: local processes (None: every core; 1: this process) or, on Ray, see
    :func:`~fbg_env.utils.execution.map_unordered`. ``mp_context`` is the local pool's start
    method. Raises :class:`~fbg_env.utils.execution.TaskFailures` naming every failed chunk.
    """
    checked_int(count, f"the number of {unit}s", minimum=1)
    workers = checked_int(workers, "workers (None: every core)", minimum=1, allow_none=True)
    check_backend(backend, ray_address)
    if workers is None and not (backend == "ray" and ray_address is not None):
        workers = default_workers()
    if workers is not None:
        workers = min(int(workers), count)
    seeds = task_seeds(seed, count)
    tasks = list(enumerate(seeds))
    chunks: list[Chunk] = [
        (settings, tasks[i : i + chunk_size]) for i in range(0, count, chunk_size)
    ]
    results: dict[int, tuple[list[dict], dict]] = {}
    failures: list[tuple[str, BaseException]] = []

    start = time.perf_counter()
    outcomes = map_unordered(
        _run_chunk,
        chunks,
        backend=backend,
        workers=workers,
        ray_address=ray_address,
        mp_context=mp.get_context(mp_context),
    )
    in_process = backend == "local" and workers == 1
    try:
        with (
            closing(outcomes),
            tqdm(total=count, unit=unit, disable=not progress, desc=f"{settings.kind} data") as bar,
        ):
            for (_, chunk), outcome in outcomes:
                if isinstance(outcome, Exception):
                    first, last = chunk[0][0], chunk[-1][0]
                    key = f"{unit}s {first}-{last}" if last > first else f"{unit} {first}"
                    failures.append((key, outcome))
                    bar.write(f"{key} failed: {describe_error(outcome)}", file=sys.stderr)
                else:
                    for index, rows, info in outcome:
                        results[index] = (rows, info)
                bar.update(len(chunk))
    finally:
        if in_process:
            _release_generator()
    if failures:
        raise TaskFailures(failures, what="chunk")
    wall = time.perf_counter() - start
    rows = [row for index in range(count) for row in results[index][0]]
    infos = [results[index][1] for index in range(count)]
    timing = {
        "wall_s": wall,
        "backend": backend,
        "workers": workers,
        {"sample": "samples", "trajectory": "trajectories"}.get(unit, unit) + "_per_s": (
            count / wall if wall > 0 else float("inf")
        ),
        "rows_per_s": len(rows) / wall if wall > 0 else float("inf"),
    }
    return rows, infos, timing
