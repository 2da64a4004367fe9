"""The native vector env spread over worker processes: one batched shard of scopes per core.

``gym.make_vec("FBGUreteroscope-v0", num_envs=16, vectorization_mode="vector_entry_point",
num_workers=2)`` makes a :class:`ShardedVectorEnv`. Sub-envs ``0 .. N-1`` are split into
``num_workers`` contiguous shards (sizes differing by at most one). Each worker process holds an
in-process :class:`~fbg_env.envs.ureteroscope_vector.FBGUreteroscopeVectorEnv` of its shard, with
its batched physics and one estimator call per step for the shard. The parent sends each shard
its rows of the actions, the workers step at the same time, and the parent joins their
observations, rewards, flags and ``info`` dicts into those of one vector env of N.

Everything a user sees is that of the in-process vector env of the same N: sub-env ``i`` is
seeded ``seed + i``, the autoreset modes and ``info`` layout are the same (the tests hold a
sharded env equal to the unsharded one, info dicts included). What differs:

* there is no ``envs`` list in this process; ``call``, ``get_attr`` and ``set_attr`` (and
  :meth:`ShardedVectorEnv.call_at` / :meth:`ShardedVectorEnv.set_attr_at` for some sub-envs)
  run in the workers and return what pickles;
* the estimator must be a registry name (each worker builds its own);
* each worker runs single-threaded (``OMP_NUM_THREADS`` and friends are 1 when it starts, and
  torch is told one thread): the parallelism is the workers'.

Workers start with the ``spawn`` method by default (``start_method``): nothing of the parent's
state (pybullet clients, torch threads) is inherited. A worker that raises sends its error back,
and the parent raises it as a ``RuntimeError`` naming the worker and the original traceback.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import traceback
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection
from numbers import Integral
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

#: Thread-count variables set to 1 in a worker's environment when it starts.
_THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)


def shard_bounds(num_envs: int, num_workers: int) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` sub-env ranges of ``num_workers`` shards of ``num_envs``
    (sizes differing by at most one, the larger first)."""
    if num_workers < 1 or num_workers > num_envs:
        raise ValueError(f"num_workers must be in [1, num_envs={num_envs}], got {num_workers}")
    size, extra = divmod(num_envs, num_workers)
    bounds, start = [], 0
    for w in range(num_workers):
        stop = start + size + (1 if w < extra else 0)
        bounds.append((start, stop))
        start = stop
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


def _worker(connection: Connection, num_envs: int, kwargs: dict[str, Any], cpu: int | None) -> None:
    """A worker's loop: build the shard's vector env, then serve ``(command, payload)``."""
    try:
        import torch

        torch.set_num_threads(1)
        if cpu is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {cpu})
        env = FBGUreteroscopeVectorEnv(num_envs=num_envs, **kwargs)
        connection.send(
            ("ok", (env.single_observation_space, env.single_action_space, env.metadata))
        )
    except BaseException:  # reported to the parent, which raises it
        connection.send(("error", traceback.format_exc()))
        connection.close()
        return
    while True:
        try:
            command, payload = connection.recv()
        except EOFError:  # the parent went away
            break
        try:
            if command == "step":
                result = env.step(payload)
            elif command == "reset":
                seeds, options = payload
                result = env.reset(seed=seeds, options=options)
            elif command == "call":
                indices, name, args, kwargs_ = payload
                result = env.call_at(indices, name, *args, **kwargs_)
            elif command == "get_attr":
                result = env.get_attr(payload)
            elif command == "set_attr":
                indices, name, value = payload
                result = env.set_attr_at(indices, name, value)
            elif command == "close":
                env.close()
                connection.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown command {command!r}")
            connection.send(("ok", result))
        except BaseException:  # reported to the parent, which raises it
            connection.send(("error", traceback.format_exc()))
    connection.close()


class ShardedVectorEnv(VectorEnv):
    """``num_envs`` FBGUreteroscope-v0 envs stepped in ``num_workers`` processes (see the module
    docstring).

    Args:
        num_envs: sub-envs, >= 1.
        num_workers: worker processes, in [1, num_envs] (each steps a contiguous shard).
        max_episode_steps: steps after which an episode is truncated (None: no limit).
        autoreset_mode: an :class:`~gymnasium.vector.AutoresetMode` or its value string.
        estimator: a registry name (each worker builds its own).
        start_method: the ``multiprocessing`` start method of the workers.
        worker_cpus: CPUs to pin the workers to (worker ``w`` on ``worker_cpus[w % len]``, Linux
            only), or None to let the OS place them.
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
        for name, value in (("num_envs", num_envs), ("num_workers", num_workers)):
            if isinstance(value, bool) or not isinstance(value, Integral):
                raise TypeError(f"{name} must be an int, got {type(value).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self._bounds = shard_bounds(int(num_envs), int(num_workers))
        if isinstance(estimator, Estimator):
            raise ValueError(
                f"a sharded vector env needs the estimator's registry name, got an instance "
                f"({estimator.name}); each worker builds its own"
            )
        if start_method not in mp.get_all_start_methods():
            raise ValueError(
                f"start_method must be one of {mp.get_all_start_methods()}, got {start_method!r}"
            )
        self.num_envs = int(num_envs)
        self.num_workers = int(num_workers)
        kwargs = {
            "max_episode_steps": max_episode_steps,
            "autoreset_mode": autoreset_mode,
            "estimator": estimator,
            **env_kwargs,
        }
        cpus = None if worker_cpus is None else [int(c) for c in worker_cpus]
        if cpus is not None:
            available = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
            if not cpus or any(c not in available for c in cpus):
                raise ValueError(
                    f"worker_cpus must be CPUs this process may use ({sorted(available)}), "
                    f"got {worker_cpus!r}"
                )
        context = mp.get_context(start_method)
        self._connections: list[Connection] = []
        self._processes: list[mp.process.BaseProcess] = []
        self._closed_workers = False
        with _single_threaded_environment():
            for w, (start, stop) in enumerate(self._bounds):
                parent, child = context.Pipe()
                cpu = None if cpus is None else cpus[w % len(cpus)]
                process = context.Process(
                    target=_worker, args=(child, stop - start, kwargs, cpu), daemon=True
                )
                process.start()
                child.close()
                self._connections.append(parent)
                self._processes.append(process)
        try:
            replies = self._receive_all()
        except BaseException:
            self._terminate()
            raise
        observation_space, action_space, metadata = replies[0]
        self.metadata = metadata
        self.autoreset_mode = metadata["autoreset_mode"]
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = observation_space
        self.single_action_space = action_space
        self.observation_space = batch_space(observation_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)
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
        asked = []
        for w, (start, stop) in enumerate(self._bounds):
            shard_options = dict(options)
            if mask is not None:
                if not mask[start:stop].any():
                    continue
                shard_options["reset_mask"] = mask[start:stop].copy()
            self._connections[w].send(("reset", (seeds[start:stop], shard_options or None)))
            asked.append(w)
        replies = self._receive(asked)
        if mask is None:
            obs = np.concatenate([reply[0] for reply in replies])
        else:
            obs = self._last_obs.copy()
            for w, reply in zip(asked, replies, strict=True):
                start, stop = self._bounds[w]
                obs[start:stop] = reply[0]
        self._last_obs = obs
        info = merge_infos(
            [(self._bounds[w][0], reply[1]) for w, reply in zip(asked, replies, strict=True)],
            self.num_envs,
        )
        return obs.copy(), info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its row of ``actions`` (N, 3), the shards in parallel."""
        actions = checked_actions(actions, self.num_envs, self.single_action_space.shape)
        for connection, (start, stop) in zip(self._connections, self._bounds, strict=True):
            connection.send(("step", actions[start:stop]))
        replies = self._receive_all()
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
        for connection, process in zip(self._connections, self._processes, strict=True):
            if process.is_alive():
                with contextlib.suppress(BrokenPipeError, EOFError, OSError):
                    connection.send(("close", None))
                    if connection.poll(30):
                        connection.recv()
        self._terminate()

    # ------------------------------------------------------------------ sub-env access
    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``getattr(sub_env, name)`` of every sub-env (in its worker), called with the
        arguments if callable; the results must pickle."""
        return tuple(self.call_at(range(self.num_envs), name, *args, **kwargs))

    def call_at(self, indices: Sequence[int], name: str, *args: Any, **kwargs: Any) -> list[Any]:
        """:meth:`call` for the sub-envs ``indices`` only, in their order."""
        indices = self._indices(indices)
        groups = self._by_worker(indices)
        for w, local in groups.items():
            self._connections[w].send(("call", (local, name, args, kwargs)))
        results = {
            w: iter(reply) for w, reply in zip(groups, self._receive(list(groups)), strict=True)
        }
        return [next(results[self._worker_of(i)]) for i in indices]

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute ``name`` of every sub-env (not called, as the in-process env's)."""
        for connection in self._connections:
            connection.send(("get_attr", name))
        return tuple(value for reply in self._receive_all() for value in reply)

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
        groups = self._by_worker(self._indices(indices))
        for w, local in groups.items():
            self._connections[w].send(("set_attr", (local, name, value)))
        self._receive(list(groups))

    # ------------------------------------------------------------------ internals
    def _indices(self, indices: Sequence[int]) -> list[int]:
        out = [int(i) for i in indices]
        bad = [i for i in out if not 0 <= i < self.num_envs]
        if bad:
            raise ValueError(f"sub-env indices must be in [0, {self.num_envs}), got {bad}")
        return out

    def _worker_of(self, i: int) -> int:
        for w, (start, stop) in enumerate(self._bounds):
            if start <= i < stop:
                return w
        raise ValueError(f"sub-env index {i} out of range")

    def _by_worker(self, indices: Sequence[int]) -> dict[int, list[int]]:
        groups: dict[int, list[int]] = {}
        for i in indices:
            w = self._worker_of(i)
            groups.setdefault(w, []).append(i - self._bounds[w][0])
        return groups

    def _receive_all(self) -> list[Any]:
        return self._receive(range(self.num_workers))

    def _receive(self, workers: Sequence[int] | range) -> list[Any]:
        """The replies of ``workers``, in order; a worker's error raised here."""
        replies, errors = [], []
        for w in workers:
            try:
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

    def _terminate(self) -> None:
        for process in self._processes:
            process.join(timeout=5)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)
        for connection in self._connections:
            connection.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        with contextlib.suppress(Exception):
            self.close()
