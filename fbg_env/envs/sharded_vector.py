"""The native vector env spread over processes: one batched shard of scopes per core.

``gym.make_vec("FBGUreteroscope-v0", num_envs=16, vectorization_mode="vector_entry_point",
num_workers=2)`` makes a :class:`ShardedVectorEnv`. Sub-envs ``0 .. N-1`` are split into
``num_workers`` contiguous shards (about equal; shard 0 one larger, :func:`shard_bounds`).
Shard 0 is stepped in this process, by an in-process
:class:`~fbg_env.envs.ureteroscope_vector.FBGUreteroscopeVectorEnv` of its scopes; each other
shard by one worker process holding such an env of its own (its
batched physics, one estimator call per step for the shard). A step sends each worker its rows
of the actions, steps shard 0 here while the workers step theirs, and joins the shards'
observations, rewards, flags and ``info`` dicts into those of one vector env of N. With
``num_workers=2`` on 2 cores that is this process and one worker, one core each
(``benchmarks/bench_vector_env.py`` compares it with the in-process env of the same N).

Everything a user sees is that of the in-process vector env of the same N: sub-env ``i`` is
seeded ``seed + i``, the autoreset modes and ``info`` layout are the same (the tests hold a
sharded env equal to the unsharded one, info dicts included). What differs:

* there is no ``envs`` list; ``call``, ``get_attr`` and ``set_attr`` (and
  :meth:`ShardedVectorEnv.call_at` / :meth:`ShardedVectorEnv.set_attr_at` for some sub-envs)
  run where the sub-env lives: shard 0's return its objects themselves, a worker's return what
  pickles (copies), and a worker's errors come back as a ``RuntimeError``;
* the estimator must be a registry name (each process builds its own);
* each worker runs single-threaded (``OMP_NUM_THREADS`` and friends are 1 when it starts, and
  torch is told one thread): the parallelism is the shards'. This process keeps its own thread
  settings; set ``OMP_NUM_THREADS=1`` so that its BLAS does not compete with the workers.

Workers start with the ``spawn`` method by default (``start_method``): nothing of the parent's
state (pybullet clients, torch threads) is inherited. A worker that raises sends its error back,
and the parent raises it as a ``RuntimeError`` naming the worker and the original traceback.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fbg_env.envs.ureteroscope_vector import (
    DEFAULT_MAX_EPISODE_STEPS,
    FBGUreteroscopeVectorEnv,
    checked_actions,
    checked_reset_mask,
    sub_env_seeds,
)
from fbg_env.estimation.interface import Estimator
from fbg_env.utils.validation import checked_int

#: Thread-count variables set to 1 in a worker's environment when it starts.
_THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)


#: The last shard's size from which shard 0 takes one of its sub-envs (:func:`shard_bounds`).
LOCAL_SHARD_EXTRA_FROM = 4


def shard_bounds(num_envs: int, num_workers: int) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` sub-env ranges of ``num_workers`` shards of ``num_envs``:
    sizes differing by at most one, the larger first, except that shard 0 (stepped in this
    process) takes one sub-env from the last shard when that one holds at least
    :data:`LOCAL_SHARD_EXTRA_FROM` (a worker's step also pickles its result and waits to be
    woken; with 9/7 instead of 8/8 scopes N=16 ran 1.12x as fast, alternated in one process)."""
    if num_workers < 1 or num_workers > num_envs:
        raise ValueError(f"num_workers must be in [1, num_envs={num_envs}], got {num_workers}")
    size, extra = divmod(num_envs, num_workers)
    sizes = [size + (1 if w < extra else 0) for w in range(num_workers)]
    if num_workers > 1 and sizes[-1] >= LOCAL_SHARD_EXTRA_FROM:
        sizes[0] += 1
        sizes[-1] -= 1
    bounds, start = [], 0
    for n in sizes:
        bounds.append((start, start + n))
        start += n
    return bounds


def merge_infos(parts: Sequence[tuple[int, dict[str, Any]]], num_envs: int) -> dict[str, Any]:
    """One vector ``info`` dict of ``num_envs`` sub-envs from shards' ``(offset, info)``: each
    key's array holds every shard's rows at its offset, and ``_key`` masks likewise (what
    Gymnasium's ``VectorEnv._add_info`` builds for one vector env: zeros or None where a sub-env
    did not report the key, the dtype of the first shard that did)."""
    merged: dict[str, Any] = {}
    for offset, info in parts:
        _merge_into(merged, offset, info, num_envs)
    return merged


def _merge_into(merged: dict[str, Any], offset: int, info: dict[str, Any], num_envs: int) -> None:
    """Shard ``info``'s rows into ``merged`` at ``offset`` (nested dicts key by key)."""
    for key, value in info.items():
        if key.startswith("_") and key[1:] in info:
            continue  # a mask, handled with its key
        if isinstance(value, dict):
            _merge_into(merged.setdefault(key, {}), offset, value, num_envs)
        else:
            value = np.asarray(value)
            if key not in merged:
                if value.dtype == object:
                    merged[key] = np.full(num_envs, None, dtype=object)
                else:
                    merged[key] = np.zeros((num_envs, *value.shape[1:]), dtype=value.dtype)
            merged[key][offset : offset + len(value)] = value
        mask = merged.get(f"_{key}")
        if mask is None:
            mask = merged[f"_{key}"] = np.zeros(num_envs, dtype=np.bool_)
        mask[offset : offset + len(info[f"_{key}"])] |= info[f"_{key}"]


@contextlib.contextmanager
def _single_threaded_environment() -> Iterator[None]:
    """``os.environ`` with the thread-count variables at 1 (a spawned worker inherits it)."""
    saved = {name: os.environ.get(name) for name in _THREAD_VARIABLES}
    os.environ.update(dict.fromkeys(_THREAD_VARIABLES, "1"))
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


#: How long a worker polls for the next command (s) before it blocks, and how long this
#: process polls for a worker's reply: a blocked process is woken ~0.1 ms after the message
#: arrives here, a polling one at once. A worker's core is idle while it waits, and this
#: process waits only for the workers' last rows, so the polling costs no work.
_WORKER_SPIN_S = 0.002
_PARENT_SPIN_S = 0.05


def _await(connection: Connection, seconds: float) -> None:
    """Poll ``connection`` until a message is there or ``seconds`` have passed."""
    deadline = time.perf_counter() + seconds
    while not connection.poll() and time.perf_counter() < deadline:
        pass


def serve(env: FBGUreteroscopeVectorEnv, command: str, payload: Any) -> Any:
    """What a shard's vector env ``env`` returns for ``(command, payload)``: ``"step"``
    (actions), ``"reset"`` ((seeds, options)), ``"call"`` ((indices, name, args, kwargs)),
    ``"get_attr"`` (name) or ``"set_attr"`` ((indices, name, value))."""
    if command == "step":
        return env.step(payload)
    if command == "reset":
        seeds, options = payload
        return env.reset(seed=seeds, options=options)
    if command == "call":
        indices, name, args, kwargs = payload
        return env.call_at(indices, name, *args, **kwargs)
    if command == "get_attr":
        return env.get_attr(payload)
    if command == "set_attr":
        indices, name, value = payload
        return env.set_attr_at(indices, name, value)
    raise ValueError(f"unknown command {command!r}")


def _worker(connection: Connection, num_envs: int, kwargs: dict[str, Any], cpu: int | None) -> None:
    """A worker's loop: build the shard's vector env, then serve ``(command, payload)``
    (:func:`serve`, and ``"close"``)."""
    try:
        import torch

        torch.set_num_threads(1)
        if cpu is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {cpu})
        env = FBGUreteroscopeVectorEnv(num_envs=num_envs, **kwargs)
        connection.send(("ok", None))
    except BaseException:  # reported to the parent, which raises it
        connection.send(("error", traceback.format_exc()))
        connection.close()
        return
    while True:
        try:
            _await(connection, _WORKER_SPIN_S)
            command, payload = connection.recv()
        except EOFError:  # the parent went away
            break
        try:
            if command == "close":
                env.close()
                connection.send(("ok", None))
                break
            connection.send(("ok", serve(env, command, payload)))
        except BaseException:  # reported to the parent, which raises it
            connection.send(("error", traceback.format_exc()))
    connection.close()


class ShardedVectorEnv(VectorEnv):
    """``num_envs`` FBGUreteroscope-v0 envs stepped in ``num_workers`` shards, shard 0 in this
    process and each other one in a worker process (see the module docstring).

    Args:
        num_envs: sub-envs, >= 1.
        num_workers: shards, in [1, num_envs] (each a contiguous range of sub-envs): this
            process and ``num_workers - 1`` worker processes.
        max_episode_steps: steps after which an episode is truncated (None: no limit).
        autoreset_mode: an :class:`~gymnasium.vector.AutoresetMode` or its value string.
        estimator: a registry name (each process builds its own).
        start_method: the ``multiprocessing`` start method of the workers.
        worker_cpus: CPUs to pin the worker processes to (the worker of shard ``w`` on
            ``worker_cpus[(w - 1) % len]``, Linux only; this process is not pinned), or None to
            let the OS place them.
        **env_kwargs: the single env's other constructor arguments (they must pickle).
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 2,
        num_workers: int = 2,
        max_episode_steps: int | None = DEFAULT_MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        estimator: str = "oracle",
        start_method: str = "spawn",
        worker_cpus: Sequence[int] | None = None,
        **env_kwargs: Any,
    ) -> None:
        num_envs = checked_int(num_envs, "num_envs", minimum=1)
        num_workers = checked_int(num_workers, "num_workers")  # its range: shard_bounds
        self._bounds = shard_bounds(num_envs, num_workers)
        if isinstance(estimator, Estimator):
            raise ValueError(
                f"a sharded vector env needs the estimator's registry name, got an instance "
                f"({estimator.name}); each process builds its own"
            )
        if start_method not in mp.get_all_start_methods():
            raise ValueError(
                f"start_method must be one of {mp.get_all_start_methods()}, got {start_method!r}"
            )
        cpus = None if worker_cpus is None else [int(c) for c in worker_cpus]
        if cpus is not None:
            available = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
            if not cpus or any(c not in available for c in cpus):
                raise ValueError(
                    f"worker_cpus must be CPUs this process may use ({sorted(available)}), "
                    f"got {worker_cpus!r}"
                )
        self.num_envs = int(num_envs)
        self.num_workers = int(num_workers)
        kwargs = {
            "max_episode_steps": max_episode_steps,
            "autoreset_mode": autoreset_mode,
            "estimator": estimator,
            **env_kwargs,
        }
        self._closed_workers = False
        self._connections: dict[int, Connection] = {}
        self._processes: list[mp.process.BaseProcess] = []
        context = mp.get_context(start_method)
        with _single_threaded_environment():
            for w in range(1, self.num_workers):
                start, stop = self._bounds[w]
                parent, child = context.Pipe()
                cpu = None if cpus is None else cpus[(w - 1) % len(cpus)]
                process = context.Process(
                    target=_worker, args=(child, stop - start, kwargs, cpu), daemon=True
                )
                process.start()
                child.close()
                self._connections[w] = parent
                self._processes.append(process)
        # Shard 0 is built here while the workers build theirs; bad arguments raise its error,
        # the in-process env's, and the workers are stopped.
        try:
            start, stop = self._bounds[0]
            self._local = FBGUreteroscopeVectorEnv(num_envs=stop - start, **kwargs)
        except BaseException:
            self._closed_workers = True
            self._terminate(wait_s=0.0)
            raise
        try:
            self._receive(list(self._connections))
        except BaseException:
            self.close()
            raise
        local = self._local
        self.metadata = local.metadata
        self.autoreset_mode = local.autoreset_mode
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = local.single_observation_space
        self.single_action_space = local.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._last_obs = np.zeros(self.observation_space.shape, dtype=self.observation_space.dtype)

    # ------------------------------------------------------------------ vector API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """As :meth:`FBGUreteroscopeVectorEnv.reset`: ``seed`` an int (sub-env i gets
        ``seed + i``), a list of N seeds or None; ``options["reset_mask"]`` a (N,) bool array."""
        seeds = sub_env_seeds(seed, self.num_envs)
        options = dict(options) if options is not None else {}
        mask = checked_reset_mask(options.pop("reset_mask", None), self.num_envs)
        requests: dict[int, tuple[str, Any]] = {}
        for w, (start, stop) in enumerate(self._bounds):
            shard_options = dict(options)
            if mask is not None:
                if not mask[start:stop].any():
                    continue
                shard_options["reset_mask"] = mask[start:stop].copy()
            requests[w] = ("reset", (seeds[start:stop], shard_options or None))
        replies = self._request(requests)
        obs = self._last_obs.copy()
        for w, reply in replies.items():
            start, stop = self._bounds[w]
            obs[start:stop] = reply[0]
        self._last_obs = obs
        info = merge_infos(
            [(self._bounds[w][0], reply[1]) for w, reply in replies.items()], self.num_envs
        )
        return obs.copy(), info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its row of ``actions`` (N, 3), the shards in parallel."""
        actions = checked_actions(actions, self.num_envs, self.single_action_space.shape)
        requests = {
            w: ("step", actions[start:stop]) for w, (start, stop) in enumerate(self._bounds)
        }
        replies = list(self._request(requests).values())
        obs = np.concatenate([r[0] for r in replies])
        self._last_obs = obs
        rewards = np.concatenate([r[1] for r in replies])
        terminated = np.concatenate([r[2] for r in replies])
        truncated = np.concatenate([r[3] for r in replies])
        info = merge_infos(
            [(start, r[4]) for (start, _), r in zip(self._bounds, replies, strict=True)],
            self.num_envs,
        )
        return obs.copy(), rewards, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        if self._closed_workers:
            return
        self._closed_workers = True
        self._local.close()
        for w, process in zip(self._connections, self._processes, strict=True):
            if process.is_alive():
                with contextlib.suppress(BrokenPipeError, EOFError, OSError):
                    self._connections[w].send(("close", None))
                    if self._connections[w].poll(30):
                        self._connections[w].recv()
        self._terminate()

    # ------------------------------------------------------------------ sub-env access
    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``getattr(sub_env, name)`` of every sub-env (where it lives), called with the
        arguments if callable; a worker's results must pickle."""
        return tuple(self.call_at(range(self.num_envs), name, *args, **kwargs))

    def call_at(self, indices: Sequence[int], name: str, *args: Any, **kwargs: Any) -> list[Any]:
        """:meth:`call` for the sub-envs ``indices`` only, in their order."""
        indices = self._indices(indices)
        groups = self._by_shard(indices)
        replies = self._request(
            {w: ("call", (local, name, args, kwargs)) for w, local in groups.items()}
        )
        results = {w: iter(reply) for w, reply in replies.items()}
        return [next(results[self._shard_of(i)]) for i in indices]

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute ``name`` of every sub-env (not called, as the in-process env's)."""
        replies = self._request(dict.fromkeys(range(self.num_workers), ("get_attr", name)))
        return tuple(value for w in range(self.num_workers) for value in replies[w])

    def set_attr(self, name: str, values: Any | Sequence[Any]) -> None:
        """Set attribute ``name`` of the sub-envs: one value for all, or a list of N."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr needs {self.num_envs} values, got {len(values)}")
        for i, value in enumerate(values):
            self.set_attr_at([i], name, value)

    def set_attr_at(self, indices: Sequence[int], name: str, value: Any) -> None:
        """Set attribute ``name`` of the sub-envs ``indices`` to ``value``."""
        groups = self._by_shard(self._indices(indices))
        self._request({w: ("set_attr", (local, name, value)) for w, local in groups.items()})

    # ------------------------------------------------------------------ internals
    def _indices(self, indices: Sequence[int]) -> list[int]:
        out = [int(i) for i in indices]
        bad = [i for i in out if not 0 <= i < self.num_envs]
        if bad:
            raise ValueError(f"sub-env indices must be in [0, {self.num_envs}), got {bad}")
        return out

    def _shard_of(self, i: int) -> int:
        for w, (start, stop) in enumerate(self._bounds):
            if start <= i < stop:
                return w
        raise ValueError(f"sub-env index {i} out of range")

    def _by_shard(self, indices: Sequence[int]) -> dict[int, list[int]]:
        groups: dict[int, list[int]] = {}
        for i in indices:
            w = self._shard_of(i)
            groups.setdefault(w, []).append(i - self._bounds[w][0])
        return groups

    def _request(self, requests: dict[int, tuple[str, Any]]) -> dict[int, Any]:
        """Each shard's ``(command, payload)`` of ``requests`` served: the workers' sent first,
        shard 0's served here while they work, then the workers' replies read; the results by
        shard, in shard order. Every sent request's reply is read, even when shard 0 raises."""
        remote = [w for w in sorted(requests) if w != 0]
        for w in remote:
            self._connections[w].send(requests[w])
        results: dict[int, Any] = {}
        try:
            if 0 in requests:
                results[0] = serve(self._local, *requests[0])
        finally:
            replies = self._receive(remote)
        results.update(zip(remote, replies, strict=True))
        return dict(sorted(results.items()))

    def _receive(self, workers: Sequence[int]) -> list[Any]:
        """The replies of the workers of shards ``workers``, in order; a worker's error raised
        here."""
        replies, errors = [], []
        for w in workers:
            try:
                _await(self._connections[w], _PARENT_SPIN_S)
                status, payload = self._connections[w].recv()
            except EOFError:
                status, payload = "error", "the worker process exited"
            if status == "error":
                start, stop = self._bounds[w]
                errors.append(f"worker {w} (sub-envs {start}-{stop - 1}):\n{payload}")
            replies.append(payload)
        if errors:
            raise RuntimeError("a sharded vector env worker failed: " + "\n".join(errors))
        return replies

    def _terminate(self, wait_s: float = 5.0) -> None:
        """Join the worker processes (``wait_s`` s each), terminating those still alive."""
        for process in self._processes:
            process.join(timeout=wait_s)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)
        for connection in self._connections.values():
            connection.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        with contextlib.suppress(Exception):
            self.close()
