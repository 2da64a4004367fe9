"""Where independent tasks run: in this process, in a local process pool, or on a Ray cluster.

:func:`map_unordered` is the one execution backend of the sweeps (``fbg ablate``, ``fbg dataset``,
``fbg train-agent --seeds``): it runs ``fn(item)`` for every item and yields ``(item, outcome)``
pairs as tasks finish, where ``outcome`` is the task's return value or the exception it raised
(a failing task never stops the others). The caller, on the driver, is the only one that writes
results, so what a task returns must be all it produces. Tasks carry their own seeds, so a
result does not depend on the backend, the worker count or the order of completion.

Backends:

* ``"local"``: ``workers == 1`` runs the tasks one by one in this process; more workers use a
  :class:`~concurrent.futures.ProcessPoolExecutor`.
* ``"ray"``: every item is one Ray task (``ray.remote(fn)``). Without ``ray_address`` a private
  local Ray instance is started (``ray.init(address="local")``) with ``workers * cpus_per_task``
  CPUs and shut down afterwards; with an address (``"<host>:6379"`` of a cluster started with
  ``ray start --head``, or ``"auto"``) the driver joins that cluster and ``workers``, if given,
  caps the tasks in flight. A Ray connection this process already has is used as it is (and left
  open). Ray is imported only here, only for this backend: ``pip install -e ".[ray]"``.

Workers must be able to import ``fn``'s module: on a local instance they inherit this process's
environment (``PYTHONPATH``, the editable install); on a cluster every node needs the package
installed at the same version.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from fbg_env.utils.validation import checked_int

#: The execution backends of :func:`map_unordered` (and of the CLIs' ``--backend``).
BACKENDS: tuple[str, ...] = ("local", "ray")
#: How to get the Ray backend.
RAY_INSTALL_HINT = 'pip install -e ".[ray]"'

Item = TypeVar("Item")
Result = TypeVar("Result")


class TaskFailures(RuntimeError):
    """Some tasks of a sweep failed; ``failures`` holds ``(task key, exception)`` pairs.

    Raised by the callers of :func:`map_unordered` after every other task has finished (and its
    result was kept), so that the command exits non-zero naming every failed task.
    """

    def __init__(self, failures: Sequence[tuple[str, BaseException]], what: str = "task") -> None:
        self.failures = list(failures)
        lines = [f"{len(self.failures)} {what}(s) failed:"]
        lines += [f"  {key}: {describe_error(error)}" for key, error in self.failures]
        super().__init__("\n".join(lines))


def describe_error(error: BaseException) -> str:
    """``"<ExceptionType>: <message>"`` (the first line of the message)."""
    lines = str(error).strip().splitlines()
    name = type(error).__name__
    return f"{name}: {lines[0]}" if lines else name


def default_workers() -> int:
    """The cores this process may run on (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_backend(backend: str, ray_address: str | None = None) -> None:
    """Raise ``ValueError`` for an unknown ``backend`` or a ``ray_address`` without ``"ray"``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    if ray_address is None:
        return
    if backend != "ray":
        raise ValueError(
            f"a Ray address ({ray_address!r}) needs backend 'ray', got backend {backend!r}: "
            "pass --backend ray, or drop --ray-address to run locally"
        )
    if not isinstance(ray_address, str) or not ray_address.strip():
        raise ValueError(
            f"the Ray address must be '<host>:<port>' (e.g. 10.0.0.5:6379) or 'auto', "
            f"got {ray_address!r}"
        )


def import_ray() -> Any:
    """The ``ray`` module, or an ``ImportError`` saying how to install it."""
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            f"the 'ray' backend needs Ray, which is not installed: {RAY_INSTALL_HINT} "
            "(or pip install 'ray>=2.9')"
        ) from error
    return ray


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--backend local|ray`` and ``--ray-address`` to a subcommand's parser."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where tasks run: local processes (default) or Ray tasks "
        f"(needs the ray extra: {RAY_INSTALL_HINT})",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="HOST:PORT",
        help="with --backend ray: join this cluster (the head's address, e.g. 10.0.0.5:6379, "
        "or 'auto'); default: start a local Ray instance",
    )


def check_backend_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` for a bad ``--backend``/``--ray-address`` pair or a missing Ray."""
    try:
        check_backend(args.backend, args.ray_address)
        if args.backend == "ray":
            import_ray()
    except (ValueError, ImportError) as error:
        parser.error(str(error))


def map_unordered(
    fn: Callable[[Item], Result],
    items: Iterable[Item],
    *,
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    cpus_per_task: int = 1,
    mp_context: Any = None,
) -> Iterator[tuple[Item, Result | Exception]]:
    """Run ``fn(item)`` for every item; yield ``(item, result or exception)`` as tasks finish.

    Args:
        fn: a module-level function (it is pickled by reference), pure given its item.
        items: the tasks' inputs (picklable).
        backend: ``"local"`` or ``"ray"`` (see the module docstring).
        workers: tasks at once. Local: processes (None: every core; 1: this process). Ray
            started here: the instance gets ``workers * cpus_per_task`` CPUs (None: every
            core). Ray cluster (``ray_address``): a cap on tasks in flight (None: no cap, the
            cluster's CPUs decide).
        ray_address: the cluster to join (``backend="ray"`` only); None starts a local instance.
        cpus_per_task: CPUs a Ray task reserves (e.g. a training's vectorised envs).
        mp_context: the local pool's multiprocessing context (None: the platform's default).

    Yields:
        ``(item, outcome)``; ``outcome`` is the exception when ``fn`` raised (on Ray the task's
        own exception, unwrapped from ``RayTaskError``). Closing the generator early (e.g. on
        ``KeyboardInterrupt``) cancels the tasks not yet finished.
    """
    check_backend(backend, ray_address)
    workers = checked_int(workers, "workers", minimum=1, allow_none=True)
    cpus_per_task = checked_int(cpus_per_task, "cpus_per_task", minimum=1)
    items = list(items)
    if not items:
        return
    if backend == "ray":
        yield from _map_ray(fn, items, workers, ray_address, cpus_per_task)
        return
    workers = min(default_workers() if workers is None else workers, len(items))
    if workers == 1:
        for item in items:
            try:
                outcome: Any = fn(item)
            except Exception as error:
                outcome = error
            yield item, outcome
        return
    yield from _map_pool(fn, items, workers, mp_context)


def _map_pool(
    fn: Callable[[Item], Result], items: list[Item], workers: int, mp_context: Any
) -> Iterator[tuple[Item, Any]]:
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp_context)
    try:
        pending: dict[Future, Item] = {pool.submit(fn, item): item for item in items}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                item = pending.pop(future)
                error = future.exception()
                yield item, (error if error is not None else future.result())
    finally:
        # On an early close (interrupt, the caller's error) drop the queued tasks; the running
        # ones finish, their results unused.
        pool.shutdown(wait=True, cancel_futures=True)


def _map_ray(
    fn: Callable[[Item], Result],
    items: list[Item],
    workers: int | None,
    ray_address: str | None,
    cpus_per_task: int,
) -> Iterator[tuple[Item, Any]]:
    ray = import_ray()
    started_here = False
    if not ray.is_initialized():
        options: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": "warning",
        }
        if ray_address is None:
            cpus = None if workers is None else workers * cpus_per_task
            ray.init(address="local", num_cpus=cpus, **options)
        else:
            ray.init(address=ray_address, **options)
        started_here = True
    try:
        _check_feasible(ray, cpus_per_task)
        remote = ray.remote(num_cpus=cpus_per_task)(fn)
        cap = len(items) if workers is None or ray_address is None else workers
        queue = iter(items)
        in_flight: dict[Any, Item] = {}

        def submit() -> None:
            for item in queue:
                in_flight[remote.remote(item)] = item
                if len(in_flight) >= cap:
                    return

        submit()
        try:
            while in_flight:
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in ready:
                    item = in_flight.pop(ref)
                    try:
                        outcome: Any = ray.get(ref)
                    except ray.exceptions.RayTaskError as error:
                        outcome = error.cause if isinstance(error.cause, Exception) else error
                    except ray.exceptions.RayError as error:  # the worker died, ...
                        outcome = error
                    yield item, outcome
                submit()
        finally:
            for ref in in_flight:
                ray.cancel(ref, force=True)
    finally:
        if started_here:
            ray.shutdown()


def _check_feasible(ray: Any, cpus_per_task: int) -> None:
    """A task that needs more CPUs than any node has would wait forever: refuse it."""
    largest = max(
        (node.get("Resources", {}).get("CPU", 0.0) for node in ray.nodes() if node.get("Alive")),
        default=0.0,
    )
    if cpus_per_task > largest:
        raise ValueError(
            f"a task needs {cpus_per_task} CPU(s) but the largest Ray node has {largest:g}: "
            "give more --workers (a local instance) or fewer CPUs per task"
        )


__all__ = [
    "BACKENDS",
    "RAY_INSTALL_HINT",
    "TaskFailures",
    "add_backend_arguments",
    "check_backend",
    "check_backend_arguments",
    "default_workers",
    "describe_error",
    "import_ray",
    "map_unordered",
]
