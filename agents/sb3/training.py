"""Train SB3 PPO / SAC agents on FBGUreteroscope-v0: resumable, checkpointed, with a curve.

``train_agent(AgentTrainConfig(...), out_dir)`` (or ``fbg train-agent``) writes into ``out_dir``:

* ``model.zip``: the final SB3 model (loadable by ``PPO.load`` / ``SAC.load`` and by
  ``fbg ablate --policy``);
* ``checkpoints/agent_<timesteps>_steps.zip`` every ``checkpoint_every`` timesteps (SAC also saves
  its replay buffer); a rerun into the same ``out_dir`` resumes from the newest one;
* ``eval/evaluations.npz`` and ``eval/best_model.zip`` (SB3 ``EvalCallback`` on a separate env);
* ``learning_curve.csv`` / ``learning_curve.png``: rows of timesteps, mean episode return (the env's
  reward, before any Lagrangian penalty), success rate, cost rate (fraction of steps over the force
  limit) and lambda, from training episodes (``source=train``) and evaluations (``source=eval``);
* ``config.json``: the configuration of the run.

Timesteps are env steps summed over the vectorised envs (one step = ``control_period_s`` of
simulated time, 0.05 s by default).
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from agents.constrained import LagrangianCostWrapper
from agents.demonstrations import behaviour_clone
from agents.rollout import ENV_ID, ENV_OPTIONS_ATTR
from agents.sb3.callbacks import make_callbacks, restore_obs_statistics, store_obs_statistics
from agents.sb3.config import (
    CHECKPOINT_PREFIX,
    AgentTrainConfig,
    env_kwargs,
    observation_env_kwargs,
)
from agents.sb3.curve import LearningCurve, plot_learning_curve
from agents.sb3.vector import make_native_vec_env
from fbg_env.estimation.registry import RAW
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.paths import PathArg, as_path


# ---------------------------------------------------------------------------- envs
def _wrap_env(env, lagrangian: dict[str, float] | None):
    """Per-process setup of an env worker: one torch thread, optional Lagrangian wrapper."""
    torch.set_num_threads(1)
    if lagrangian is None:
        return env
    return LagrangianCostWrapper(env, **lagrangian)


def make_train_env(
    config: AgentTrainConfig, lambda_init: float | None = None, seed_offset: int = 0
):
    """The vectorised training env: by ``config.vec_env``, the native batched env through
    :class:`~agents.sb3.vector.NativeVecEnv` (default), or Monitor-wrapped envs in a
    ``SubprocVecEnv`` (``n_envs > 1``) or ``DummyVecEnv``.

    Env ``i`` is seeded ``config.seed + seed_offset + i`` (a resumed run passes its timestep
    count as ``seed_offset`` so it does not replay the first run's episodes).
    """
    lagrangian = None
    if config.uses_cost:
        initial = config.cost_penalty if config.cost_penalty is not None else 0.1
        lagrangian = {
            "cost_limit": config.cost_limit,
            "lambda_init": initial if lambda_init is None else lambda_init,
            "lambda_lr": config.lambda_lr if config.lagrangian else 0.0,
        }
    if config.vec_env == "native":
        env = make_native_vec_env(
            config.n_envs,
            config.seed + seed_offset,
            env_kwargs(config),
            lagrangian,
            num_workers=config.env_workers,
        )
    else:
        subproc = config.vec_env == "subproc" and config.n_envs > 1
        env = make_vec_env(
            ENV_ID,
            n_envs=config.n_envs,
            seed=config.seed + seed_offset,
            vec_env_cls=SubprocVecEnv if subproc else DummyVecEnv,
            env_kwargs=env_kwargs(config),
            wrapper_class=partial(_wrap_env, lagrangian=lagrangian),
        )
    if config.normalize_obs or config.normalize_reward:
        env = VecNormalize(
            env,
            norm_obs=config.normalize_obs,
            norm_reward=config.normalize_reward,
            gamma=config.gamma,
        )
    return env


def make_eval_env(config: AgentTrainConfig):
    """The vectorised env of the evaluations, of the training env's kind: the native one with
    one scope per evaluation episode (up to 16, stepped together), or a one-env
    ``DummyVecEnv``; unpenalised reward, its own seed."""
    if config.vec_env == "native":
        scopes = min(config.eval_episodes, 16)
        env = make_native_vec_env(scopes, config.seed + 10_000, env_kwargs(config))
    else:
        env = make_vec_env(
            ENV_ID,
            n_envs=1,
            seed=config.seed + 10_000,
            vec_env_cls=DummyVecEnv,
            env_kwargs=env_kwargs(config),
            wrapper_class=partial(_wrap_env, lagrangian=None),
        )
    if config.normalize_obs:
        # frozen statistics, copied from the training env before every evaluation (SB3's
        # EvalCallback syncs VecNormalize wrappers)
        env = VecNormalize(env, training=False, norm_obs=True, norm_reward=False)
    return env


# ---------------------------------------------------------------------------- training
def latest_checkpoint(out_dir: PathArg) -> Path | None:
    """The checkpoint zip with the most timesteps in ``out_dir/checkpoints`` (None if none)."""
    folder = as_path(out_dir, "out_dir") / "checkpoints"
    pattern = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")
    found = [
        (int(m.group(1)), p)
        for p in folder.glob("*.zip")
        if (m := pattern.match(p.name)) is not None
    ]
    return max(found)[1] if found else None


def _algo_class(algo: str) -> type[BaseAlgorithm]:
    return {"ppo": PPO, "sac": SAC}[algo]


def _new_model(config: AgentTrainConfig, env, tensorboard_log: str | None):
    cls = _algo_class(config.algo)
    common = {
        "policy": "MlpPolicy",
        "env": env,
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        "batch_size": config.batch_size,
        "policy_kwargs": {"net_arch": [int(n) for n in config.net_arch]},
        "seed": config.seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": tensorboard_log,
    }
    if config.algo == "ppo":
        common["policy_kwargs"]["log_std_init"] = config.log_std_init
        return cls(
            **common,
            n_steps=config.n_steps,
            n_epochs=config.n_epochs,
            gae_lambda=config.gae_lambda,
            clip_range=config.clip_range,
            ent_coef=config.ent_coef,
        )
    return cls(
        **common,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        tau=config.tau,
    )


def _tensorboard_log(config: AgentTrainConfig) -> str | None:
    if config.tensorboard_dir is None:
        return None
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        print(
            "tensorboard is not installed: TensorBoard logging is off "
            "(pip install tensorboard to enable it); the CSV learning curve is still written."
        )
        return None
    return str(config.tensorboard_dir)


def train_agent(
    config: AgentTrainConfig, out_dir: PathArg, resume: bool = True, progress: bool = True
) -> Path:
    """Train (or resume training) an agent and return the path of ``out_dir/model.zip``.

    With ``resume`` and a checkpoint in ``out_dir/checkpoints``, the newest checkpoint is loaded
    and training continues to ``config.total_timesteps`` with ``reset_num_timesteps=False`` (the
    Lagrange multiplier resumes from the learning curve's last value). A finished run (final model
    already at or beyond the total) returns at once.
    """
    config.validate()
    torch.set_num_threads(1)
    out = as_path(out_dir, "out_dir")
    out.mkdir(parents=True, exist_ok=True)
    final = out / "model.zip"
    cls = _algo_class(config.algo)
    checkpoint = latest_checkpoint(out) if resume else None
    resume_steps = _steps(checkpoint) if checkpoint is not None else 0
    if resume and final.exists():
        done = _load_model(cls, final, config.algo)
        if done.num_timesteps >= config.total_timesteps:
            return final
        if done.num_timesteps > resume_steps:
            # a finished shorter run: continue it from its final model
            checkpoint, resume_steps = final, int(done.num_timesteps)
    if checkpoint is not None:
        _check_same_run(out / "config.json", config)
    curve = LearningCurve(out / "learning_curve.csv", resume=checkpoint is not None)
    curve.drop_after(resume_steps if checkpoint is not None else -1)
    _write_json(out / "config.json", asdict(config))
    env = make_train_env(
        config,
        lambda_init=curve.last_lambda() if checkpoint is not None else None,
        seed_offset=resume_steps,
    )
    tb = _tensorboard_log(config)
    try:
        if checkpoint is not None:
            model = _load_model(cls, checkpoint, config.algo, env=env, tensorboard_log=tb)
            buffer = checkpoint.with_name(
                checkpoint.name.replace(
                    f"{CHECKPOINT_PREFIX}_", f"{CHECKPOINT_PREFIX}_replay_buffer_"
                )
            ).with_suffix(".pkl")
            if config.algo == "sac" and buffer.exists():
                model.load_replay_buffer(buffer)
            restore_obs_statistics(model, env)
            reset = False
            if progress:
                print(f"resuming from {checkpoint} at {model.num_timesteps} timesteps")
        else:
            model = _new_model(config, env, tb)
            reset = True
            if config.bc_episodes > 0:
                _warm_start(model, config, out, progress)
        if tb is None:
            # SB3's default logger makes an empty /tmp/SB3-<time> folder per learn() call even
            # when it writes nothing; the learning curve is this run's own CSV.
            model.set_logger(Logger(folder=None, output_formats=[]))
        # saved with the model and every checkpoint: evaluations rebuild this observation
        setattr(model, ENV_OPTIONS_ATTR, observation_env_kwargs(config))
        remaining = config.total_timesteps - model.num_timesteps
        if remaining > 0:
            eval_env = make_eval_env(config) if config.eval_every > 0 else None
            callbacks = make_callbacks(config, out, curve, progress, eval_env)
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                reset_num_timesteps=reset,
                tb_log_name=f"{config.algo}_{config.estimator}",
            )
        store_obs_statistics(model)
        partial_path = out / "model.partial.zip"
        model.save(partial_path)
        os.replace(partial_path, final)
    finally:
        env.close()
    plot_learning_curve(out / "learning_curve.csv", out / "learning_curve.png")
    return final


def _load_model(cls, path: Path, algo: str, **kwargs):
    """``cls.load(path)`` on the CPU; a corrupt or truncated file is a ValueError naming it."""
    try:
        return cls.load(path, device="cpu", **kwargs)
    except Exception as error:  # SB3 raises many types for bad files (zip, pickle, torch, keys)
        raise ValueError(
            f"cannot load {path}: corrupt or not a {algo} model ({type(error).__name__}: "
            f"{error}); delete it or pass resume=False (--no-resume)"
        ) from error


def _warm_start(model, config: AgentTrainConfig, out: Path, progress: bool) -> None:
    """Behaviour-clone scripted demonstrations (plus DAgger rounds) into a fresh PPO model;
    write ``bc.json``. Demonstration seeds start at ``seed + 30000`` (away from training and
    evaluation seeds)."""
    started = time.perf_counter()
    stats = behaviour_clone(
        model,
        env_kwargs(config),
        config.bc_episodes,
        dagger_iterations=config.bc_dagger_iterations,
        dagger_episodes=config.bc_dagger_episodes,
        epochs=config.bc_epochs,
        log_std=config.bc_log_std,
        seed=config.seed + 30_000,
        gamma=config.gamma,
        teacher="oracle" if config.estimator == RAW else None,
    )
    stats["wall_time_s"] = time.perf_counter() - started
    _write_json(out / "bc.json", stats)
    if progress:
        print(f"behaviour cloning: {json.dumps(stats)}")


def _check_same_run(config_path: Path, config: AgentTrainConfig) -> None:
    """Refuse to resume a run made with another algorithm, estimator, observation or network."""
    if not config_path.exists():
        return
    previous = json.loads(config_path.read_text())
    for key in ("algo", "estimator", "force_profile_bins", "net_arch"):
        if key in previous and previous[key] != getattr(config, key):
            raise ValueError(
                f"{config_path.parent} holds a run with {key}={previous[key]!r}, not "
                f"{getattr(config, key)!r}: pass resume=False (--no-resume) or another out_dir"
            )


def _steps(checkpoint: Path) -> int:
    m = re.search(r"_(\d+)_steps\.zip$", checkpoint.name)
    return int(m.group(1)) if m else 0


def _write_json(path: Path, record: dict[str, Any]) -> None:
    atomic_write(path, lambda handle: json.dump(record, handle, indent=1), binary=False)
