"""Multi-seed training: one :func:`~agents.sb3.training.train_agent` run per seed, as tasks of
:func:`fbg_env.utils.execution.map_unordered` (in this process, local processes or Ray tasks).

Seed ``s`` trains ``dataclasses.replace(config, seed=s)`` into ``out_dir/seed<s>/`` (its
``model.zip``, checkpoints and learning curve, written by the training itself as it goes, which
is what lets an interrupted run resume from its newest checkpoint on any backend; on a
multi-node Ray cluster ``out_dir`` must therefore be on storage every node shares). A rerun
with ``resume`` sends out only the unfinished seeds (all of them if a final evaluation is asked
for). Each task returns its summary (model path, the optional final evaluation); the driver
alone writes them to ``out_dir/seeds.json``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
from collections.abc import Sequence
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

from stable_baselines3.common.save_util import load_from_zip_file
from tqdm.auto import tqdm

from agents.sb3.config import AgentTrainConfig
from agents.sb3.evaluation import evaluate_policy_stats
from agents.sb3.training import train_agent
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.execution import TaskFailures, check_backend, describe_error, map_unordered
from fbg_env.utils.paths import PathArg, as_path
from fbg_env.utils.validation import checked_int

#: Where seed ``s`` of a multi-seed run goes, relative to its ``out_dir``.
SEED_DIR = "seed{seed}"


def seed_dir(out_dir: PathArg, seed: int) -> Path:
    """``out_dir/seed<seed>``: the folder of one seed of :func:`train_seeds`."""
    return as_path(out_dir, "out_dir") / SEED_DIR.format(seed=int(seed))


def _cpus(config: AgentTrainConfig) -> int:
    """The processes one training runs: one per env with ``SubprocVecEnv``, else one."""
    return config.n_envs if config.vec_env == "subproc" and config.n_envs > 1 else 1


def _train_one(task: tuple[AgentTrainConfig, str, bool, bool, int]) -> dict[str, Any]:
    """One seed's training (and final evaluation): the task of :func:`train_seeds`."""
    config, out, resume, progress, final_eval = task
    path = train_agent(config, out, resume=resume, progress=progress)
    summary: dict[str, Any] = {"seed": config.seed, "model": str(path)}
    if final_eval > 0:
        summary["final_eval"] = evaluate_policy_stats(
            path,
            config.estimator,
            final_eval,
            seed=config.seed + 20_000,
            max_episode_steps=config.max_episode_steps,
            num_anatomies=config.num_anatomies,
            target_group=config.target_group,
        )
    return summary


def train_seeds(
    config: AgentTrainConfig,
    seeds: Sequence[int],
    out_dir: PathArg,
    *,
    resume: bool = True,
    final_eval: int = 0,
    backend: str = "local",
    workers: int | None = 1,
    ray_address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Train ``config`` once per seed into ``out_dir/seed<s>/``; return the per-seed summaries.

    Args:
        config: the run's settings; its ``seed`` is replaced by each of ``seeds``.
        seeds: distinct training seeds.
        out_dir: the parent folder of the seeds' folders and of ``seeds.json``.
        resume: continue each seed from its newest checkpoint (see :func:`train_agent`).
        final_eval: episodes of a deterministic evaluation after each training (0: none; seeds
            ``seed + 20000 + i``).
        backend: ``"local"`` or ``"ray"`` (one Ray task per seed reserving a CPU per process
            it runs: ``config.n_envs`` with ``vec_env="subproc"``, else 1); see
            :func:`fbg_env.utils.execution.map_unordered`.
        workers: trainings at once (local: 1 runs them one by one in this process; None: every
            core; Ray: see ``map_unordered``).
        ray_address: the Ray cluster to join (``backend="ray"``; None: a local instance).
        progress: a bar over seeds (and, run in this process, each training's own output).

    Raises:
        TaskFailures: after every other seed finished, naming the seeds that failed.

    Returns:
        ``[{"seed", "model", "final_eval"?}, ...]`` in the order of ``seeds``.
    """
    config.validate()
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    checked_int(final_eval, "final_eval", minimum=0)
    check_backend(backend, ray_address)
    out = as_path(out_dir, "out_dir")
    in_process = backend == "local" and workers == 1
    summaries: dict[int, dict[str, Any]] = {}
    if resume and final_eval == 0:  # finished seeds are not sent out again
        for s in seeds:
            model = seed_dir(out, s) / "model.zip"
            if _timesteps(model) >= config.total_timesteps:
                summaries[s] = {"seed": s, "model": str(model)}
    tasks = [
        (
            replace(config, seed=s),
            str(seed_dir(out, s)),
            resume,
            progress and in_process,
            final_eval,
        )
        for s in seeds
        if s not in summaries
    ]
    failures: list[tuple[str, BaseException]] = []
    outcomes = map_unordered(
        _train_one,
        tasks,
        backend=backend,
        workers=workers,
        ray_address=ray_address,
        cpus_per_task=_cpus(config),
        mp_context=mp.get_context("spawn"),
    )
    with (
        closing(outcomes),
        tqdm(total=len(tasks), unit="seed", desc="training", disable=not progress) as bar,
    ):
        for task, outcome in outcomes:
            seed = task[0].seed
            bar.update(1)
            if isinstance(outcome, Exception):
                failures.append((f"seed {seed}", outcome))
                bar.write(f"seed {seed} failed: {describe_error(outcome)}", file=sys.stderr)
                continue
            summaries[seed] = outcome
    done = [summaries[s] for s in seeds if s in summaries]
    if done:
        _write_summaries(out / "seeds.json", done)
    if failures:
        raise TaskFailures(failures, what="seed")
    return done


def _timesteps(model: Path) -> int:
    """The timesteps a saved model was trained for (-1: no model, or not readable)."""
    if not model.exists():
        return -1
    try:
        data, _, _ = load_from_zip_file(model, device="cpu")
        return int(data["num_timesteps"])
    except Exception:  # a corrupt file: the task's own load reports it
        return -1


def _write_summaries(path: Path, summaries: list[dict[str, Any]]) -> None:
    """Merge ``summaries`` into ``seeds.json`` (one entry per seed; earlier runs' seeds kept)."""
    entries: dict[int, dict[str, Any]] = {}
    if path.exists():
        try:
            entries = {int(e["seed"]): e for e in json.loads(path.read_text())["seeds"]}
        except (OSError, ValueError, KeyError, TypeError):
            entries = {}  # unreadable: rewritten from this run's seeds
    entries.update({int(s["seed"]): s for s in summaries})
    record = {"seeds": [entries[s] for s in sorted(entries)]}
    atomic_write(path, lambda handle: json.dump(record, handle, indent=1), binary=False)


__all__ = ["SEED_DIR", "seed_dir", "train_seeds"]
