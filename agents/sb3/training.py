"""Train SB3 PPO / SAC agents on FBGUreteroscope-v0: resumable, checkpointed, with a learning curve.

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

import argparse
import csv
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.cli_args import non_negative_int, positive_int

ENV_ID = "fbg_env:FBGUreteroscope-v0"
ALGOS: tuple[str, ...] = ("ppo", "sac")
CHECKPOINT_PREFIX = "agent"
CURVE_COLUMNS: tuple[str, ...] = (
    "source",
    "timesteps",
    "episodes",
    "mean_return",
    "success_rate",
    "cost_rate",
    "lagrange_lambda",
)


@dataclass
class AgentTrainConfig:
    """Settings of one agent-training run.

    Attributes:
        algo: ``"ppo"`` or ``"sac"``.
        estimator: the env's estimator name (``estimators.registry.available_estimators()`` or
            ``"raw"``).
        total_timesteps: env steps to train for, counted over all envs (a resumed run trains up to
            this total).
        n_envs: parallel envs (``SubprocVecEnv`` when > 1).
        seed: seed of the envs (``seed + i`` for env i), of the eval env (``seed + 10_000``) and of
            the algorithm.
        net_arch: hidden layer sizes of the policy and value/Q networks.
        learning_rate: optimiser step size.
        n_steps: PPO rollout length per env (steps).
        batch_size: minibatch size (samples).
        n_epochs: PPO epochs per rollout.
        gamma: discount factor per step.
        ent_coef: PPO entropy coefficient.
        buffer_size: SAC replay buffer size (transitions).
        learning_starts: SAC steps before the first update.
        eval_every: timesteps between evaluations (0: no evaluation).
        eval_episodes: episodes per evaluation.
        checkpoint_every: timesteps between checkpoints (0: none).
        max_episode_steps: episode step limit (None: the env's 400).
        num_anatomies: procedural anatomies in each env.
        target_group: the env's ``target_group`` (``"any"``, a calyx group or ``"reachable"``).
        tensorboard_dir: TensorBoard log directory (used only if ``tensorboard`` is installed).
        cost_penalty: initial Lagrange multiplier: reward units subtracted per step over the force
            limit (None: no penalty unless ``lagrangian``).
        lagrangian: update the multiplier by dual ascent (see :mod:`agents.constrained`).
        cost_limit: per-step cost budget of the dual ascent (fraction of steps).
        lambda_lr: dual ascent step size per episode.
        curve_window: training episodes averaged in each ``train`` row of the learning curve.
        bc_episodes: scripted-controller episodes to behaviour-clone into a fresh PPO policy
            before training (0: none; see :mod:`agents.demonstrations`). With ``"raw"``
            observations the demonstrator acts on oracle estimates (a privileged teacher).
        bc_epochs: behaviour-cloning epochs over the demonstrations (each round).
        bc_dagger_iterations: DAgger rounds after the scripted demonstrations.
        bc_dagger_episodes: episodes the clone drives (scripted labels) in each DAgger round.
        bc_log_std: the policy's log standard deviation after cloning (exploration noise).
    """

    algo: str = "ppo"
    estimator: str = "conv1d"
    total_timesteps: int = 100_000
    n_envs: int = 2
    seed: int = 0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    learning_rate: float = 3e-4
    n_steps: int = 512
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    ent_coef: float = 0.0
    buffer_size: int = 100_000
    learning_starts: int = 1000
    eval_every: int = 10_000
    eval_episodes: int = 5
    checkpoint_every: int = 10_000
    max_episode_steps: int | None = None
    num_anatomies: int = 1
    target_group: str = "reachable"
    tensorboard_dir: str | None = None
    cost_penalty: float | None = None
    lagrangian: bool = False
    cost_limit: float = 0.0
    lambda_lr: float = 0.05
    curve_window: int = 20
    bc_episodes: int = 0
    bc_epochs: int = 100
    bc_dagger_iterations: int = 3
    bc_dagger_episodes: int = 8
    bc_log_std: float = -1.0

    def validate(self) -> AgentTrainConfig:
        """Raise ``ValueError`` naming the first bad field; return ``self``."""
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        valid = valid_estimators()
        if self.estimator not in valid:
            raise ValueError(
                f"unknown estimator {self.estimator!r}; valid names: {', '.join(valid)}"
            )
        for name in ("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("eval_every", "checkpoint_every", "learning_starts"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.eval_episodes < 1 or self.curve_window < 1 or self.num_anatomies < 1:
            raise ValueError("eval_episodes, curve_window and num_anatomies must be >= 1")
        from fbg_env.envs.ureteroscope_v0 import check_target_group

        if (
            self.bc_episodes < 0
            or self.bc_epochs < 1
            or self.bc_dagger_iterations < 0
            or self.bc_dagger_episodes < 1
        ):
            raise ValueError(
                "bc_episodes and bc_dagger_iterations must be >= 0, bc_epochs and "
                f"bc_dagger_episodes >= 1, got {self.bc_episodes}, {self.bc_dagger_iterations}, "
                f"{self.bc_epochs}, {self.bc_dagger_episodes}"
            )
        if self.bc_episodes and self.algo != "ppo":
            raise ValueError("bc_episodes (behaviour-cloning warm start) needs algo='ppo'")
        if not math.isfinite(self.bc_log_std):
            raise ValueError(f"bc_log_std must be finite, got {self.bc_log_std}")

        check_target_group(self.target_group)
        if not self.net_arch or any(int(n) < 1 for n in self.net_arch):
            raise ValueError(f"net_arch must be non-empty positive sizes, got {self.net_arch}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.cost_penalty is not None and not (
            math.isfinite(self.cost_penalty) and self.cost_penalty >= 0
        ):
            raise ValueError(f"cost_penalty must be >= 0, got {self.cost_penalty}")
        if not (self.cost_limit >= 0 and self.lambda_lr >= 0):
            raise ValueError("cost_limit and lambda_lr must be >= 0")
        return self

    @property
    def uses_cost(self) -> bool:
        """Whether the reward is penalised by the cost (a fixed or a Lagrangian multiplier)."""
        return self.cost_penalty is not None or self.lagrangian


def valid_estimators() -> tuple[str, ...]:
    """Estimator names the env accepts: ``"raw"`` and the registry's."""
    from estimators.registry import available_estimators

    return ("raw", *available_estimators())


# ---------------------------------------------------------------------------- envs
def _wrap_env(env, lagrangian: dict[str, float] | None):
    """Per-process setup of an env worker: one torch thread, optional Lagrangian wrapper."""
    import torch

    torch.set_num_threads(1)
    if lagrangian is None:
        return env
    from agents.constrained import LagrangianCostWrapper

    return LagrangianCostWrapper(env, **lagrangian)


def _env_kwargs(config: AgentTrainConfig) -> dict[str, Any]:
    kwargs: dict[str, Any] = {
        "estimator": config.estimator,
        "num_anatomies": config.num_anatomies,
        "target_group": config.target_group,
    }
    if config.max_episode_steps is not None:
        kwargs["max_episode_steps"] = config.max_episode_steps
    return kwargs


def make_train_env(
    config: AgentTrainConfig, lambda_init: float | None = None, seed_offset: int = 0
):
    """The vectorised training env (``SubprocVecEnv`` for ``n_envs > 1``), Monitor-wrapped.

    Env ``i`` is seeded ``config.seed + seed_offset + i`` (a resumed run passes its timestep
    count as ``seed_offset`` so it does not replay the first run's episodes).
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    lagrangian = None
    if config.uses_cost:
        initial = config.cost_penalty if config.cost_penalty is not None else 0.1
        lagrangian = {
            "cost_limit": config.cost_limit,
            "lambda_init": initial if lambda_init is None else lambda_init,
            "lambda_lr": config.lambda_lr if config.lagrangian else 0.0,
        }
    return make_vec_env(
        ENV_ID,
        n_envs=config.n_envs,
        seed=config.seed + seed_offset,
        vec_env_cls=SubprocVecEnv if config.n_envs > 1 else DummyVecEnv,
        env_kwargs=_env_kwargs(config),
        wrapper_class=partial(_wrap_env, lagrangian=lagrangian),
    )


def make_eval_env(config: AgentTrainConfig):
    """A one-env ``DummyVecEnv`` for evaluation: unpenalised reward, its own seed."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    return make_vec_env(
        ENV_ID,
        n_envs=1,
        seed=config.seed + 10_000,
        vec_env_cls=DummyVecEnv,
        env_kwargs=_env_kwargs(config),
        wrapper_class=partial(_wrap_env, lagrangian=None),
    )


# ---------------------------------------------------------------------------- learning curve
class LearningCurve:
    """Rows of :data:`CURVE_COLUMNS`, rewritten atomically as CSV after each append."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows: list[dict[str, Any]] = []
        if resume and path.exists():
            with path.open(newline="") as handle:
                self.rows = list(csv.DictReader(handle))

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append({k: row.get(k, "") for k in CURVE_COLUMNS})

        def write(handle) -> None:
            writer = csv.DictWriter(handle, fieldnames=list(CURVE_COLUMNS))
            writer.writeheader()
            writer.writerows(self.rows)

        atomic_write(self.path, write, binary=False)

    def drop_after(self, timesteps: int) -> None:
        """Forget rows beyond ``timesteps`` (written after the checkpoint a run resumes from);
        ``timesteps < 0`` keeps everything."""
        if timesteps >= 0:
            self.rows = [r for r in self.rows if float(r["timesteps"]) <= timesteps]

    def last_lambda(self) -> float | None:
        """The newest training row's multiplier (to resume the dual variable), if any."""
        for row in reversed(self.rows):
            if row.get("source") == "train" and row.get("lagrange_lambda") not in ("", None):
                value = float(row["lagrange_lambda"])
                if math.isfinite(value):
                    return value
        return None


def _callbacks(config: AgentTrainConfig, out_dir: Path, curve: LearningCurve, progress: bool):
    """The SB3 callbacks: training-episode curve, eval, checkpoints, progress bar."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

    class TrainCurveCallback(BaseCallback):
        """Append a ``train`` row every ``every`` timesteps from finished training episodes."""

        def __init__(self, every: int) -> None:
            super().__init__()
            self.every = max(1, every)
            self.episodes: list[tuple[float, float, int, float]] = []  # return, success, steps, c
            self.running_cost: np.ndarray | None = None
            self.last_lambda: float | str = ""  # "" when no Lagrangian wrapper
            self.next_row = 0
            self.last_row_episodes = 0

        def _on_training_start(self) -> None:
            self.running_cost = np.zeros(self.training_env.num_envs)
            self.next_row = self.num_timesteps + self.every

        def _on_step(self) -> bool:
            assert self.running_cost is not None
            for i, (info, done) in enumerate(
                zip(self.locals["infos"], self.locals["dones"], strict=True)
            ):
                self.running_cost[i] += float(info.get("cost", 0.0))
                if "lagrange_lambda" in info:
                    self.last_lambda = float(info["lagrange_lambda"])
                if done and "episode" in info:
                    ep = info["episode"]
                    success = float(bool(info.get("is_success", False)))
                    self.episodes.append(
                        (float(ep["r"]), success, int(ep["l"]), self.running_cost[i])
                    )
                    self.running_cost[i] = 0.0
                elif done:
                    self.running_cost[i] = 0.0
            if self.num_timesteps >= self.next_row:
                self.next_row += self.every
                self.write_row()
            return True

        def write_row(self) -> None:
            recent = self.episodes[-config.curve_window :]
            if not recent or len(self.episodes) == self.last_row_episodes:
                return  # nothing new since the last row
            self.last_row_episodes = len(self.episodes)
            returns, successes, steps, costs = (
                np.asarray(x, float) for x in zip(*recent, strict=True)
            )
            curve.append(
                {
                    "source": "train",
                    "timesteps": self.num_timesteps,
                    "episodes": len(self.episodes),
                    "mean_return": float(returns.mean()),
                    "success_rate": float(successes.mean()),
                    "cost_rate": float(costs.sum() / max(steps.sum(), 1.0)),
                    "lagrange_lambda": self.last_lambda,
                }
            )

        def _on_training_end(self) -> None:
            self.write_row()

    class CostEvalCallback(EvalCallback):
        """SB3's EvalCallback, also counting costs; appends an ``eval`` row per evaluation."""

        def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
            super()._log_success_callback(locals_, globals_)
            self._costs.append(float(locals_["info"].get("cost", 0.0)))

        def _on_step(self) -> bool:
            self._costs: list[float] = []
            will_eval = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            result = super()._on_step()
            if will_eval:
                curve.append(
                    {
                        "source": "eval",
                        "timesteps": self.num_timesteps,
                        "episodes": self.n_eval_episodes,
                        "mean_return": self.last_mean_reward,
                        "success_rate": float(np.mean(self._is_success_buffer))
                        if self._is_success_buffer
                        else math.nan,
                        "cost_rate": float(np.mean(self._costs)) if self._costs else math.nan,
                        "lagrange_lambda": "",
                    }
                )
            return result

    class TqdmCallback(BaseCallback):
        """A tqdm progress bar over timesteps (SB3's own needs ``rich``)."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            total = self.locals["total_timesteps"]
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step")

        def _on_step(self) -> bool:
            assert self.bar is not None
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    per_env = max(1, config.n_envs)
    eval_every = config.eval_every if config.eval_every > 0 else config.total_timesteps
    callbacks: list[Any] = [TrainCurveCallback(eval_every)]
    if config.checkpoint_every > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=max(1, config.checkpoint_every // per_env),
                save_path=str(out_dir / "checkpoints"),
                name_prefix=CHECKPOINT_PREFIX,
                save_replay_buffer=config.algo == "sac",
            )
        )
    if config.eval_every > 0:
        callbacks.append(
            CostEvalCallback(
                make_eval_env(config),
                n_eval_episodes=config.eval_episodes,
                eval_freq=max(1, config.eval_every // per_env),
                log_path=str(out_dir / "eval"),
                best_model_save_path=str(out_dir / "eval"),
                deterministic=True,
                verbose=0,
            )
        )
    if progress:
        callbacks.append(TqdmCallback())
    return callbacks


# ---------------------------------------------------------------------------- training
def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The checkpoint zip with the most timesteps in ``out_dir/checkpoints`` (None if none)."""
    folder = Path(out_dir) / "checkpoints"
    pattern = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")
    found = [
        (int(m.group(1)), p)
        for p in folder.glob("*.zip")
        if (m := pattern.match(p.name)) is not None
    ]
    return max(found)[1] if found else None


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC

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
        return cls(
            **common, n_steps=config.n_steps, n_epochs=config.n_epochs, ent_coef=config.ent_coef
        )
    return cls(**common, buffer_size=config.buffer_size, learning_starts=config.learning_starts)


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
    config: AgentTrainConfig, out_dir: str | Path, resume: bool = True, progress: bool = True
) -> Path:
    """Train (or resume training) an agent and return the path of ``out_dir/model.zip``.

    With ``resume`` and a checkpoint in ``out_dir/checkpoints``, the newest checkpoint is loaded
    and training continues to ``config.total_timesteps`` with ``reset_num_timesteps=False`` (the
    Lagrange multiplier resumes from the learning curve's last value). A finished run (final model
    already at or beyond the total) returns at once.
    """
    import torch

    config.validate()
    torch.set_num_threads(1)
    out = Path(out_dir)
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
            reset = False
            if progress:
                print(f"resuming from {checkpoint} at {model.num_timesteps} timesteps")
        else:
            model = _new_model(config, env, tb)
            reset = True
            if config.bc_episodes > 0:
                _warm_start(model, config, out, progress)
        remaining = config.total_timesteps - model.num_timesteps
        if remaining > 0:
            callbacks = _callbacks(config, out, curve, progress)
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                reset_num_timesteps=reset,
                tb_log_name=f"{config.algo}_{config.estimator}",
            )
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
    import time

    from agents.demonstrations import behaviour_clone

    started = time.perf_counter()
    stats = behaviour_clone(
        model,
        _env_kwargs(config),
        config.bc_episodes,
        dagger_iterations=config.bc_dagger_iterations,
        dagger_episodes=config.bc_dagger_episodes,
        epochs=config.bc_epochs,
        log_std=config.bc_log_std,
        seed=config.seed + 30_000,
        gamma=config.gamma,
        teacher="oracle" if config.estimator == "raw" else None,
    )
    stats["wall_time_s"] = time.perf_counter() - started
    _write_json(out / "bc.json", stats)
    if progress:
        print(f"behaviour cloning: {json.dumps(stats)}")


def _check_same_run(config_path: Path, config: AgentTrainConfig) -> None:
    """Refuse to resume a run made with another algorithm, estimator or network."""
    if not config_path.exists():
        return
    previous = json.loads(config_path.read_text())
    for key in ("algo", "estimator", "net_arch"):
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


def plot_learning_curve(csv_path: str | Path, png_path: str | Path) -> Path | None:
    """Plot return, success rate and cost rate against timesteps (train and eval rows)."""
    csv_path, png_path = Path(csv_path), Path(png_path)
    if not csv_path.exists():
        return None
    with csv_path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    panels = (
        ("mean_return", "mean episode return"),
        ("success_rate", "success rate"),
        ("cost_rate", "cost rate (steps over limit)"),
    )
    for source, style in (("train", "-"), ("eval", "o--")):
        sel = [r for r in rows if r["source"] == source]
        if not sel:
            continue
        x = [float(r["timesteps"]) for r in sel]
        for ax, (key, label) in zip(axes, panels, strict=True):
            y = [float(r[key]) if r[key] not in ("", None) else math.nan for r in sel]
            ax.plot(x, y, style, label=source)
            ax.set_xlabel("timesteps")
            ax.set_ylabel(label)
    axes[0].legend()
    fig.tight_layout()
    atomic_write(png_path, lambda stream: fig.savefig(stream, format="png", dpi=100))
    plt.close(fig)
    return png_path


# ---------------------------------------------------------------------------- evaluation
def evaluate_policy_stats(
    model_path: str | Path,
    estimator: str = "conv1d",
    episodes: int = 10,
    seed: int = 0,
    max_episode_steps: int | None = None,
    num_anatomies: int = 1,
    target_group: str = "reachable",
) -> dict[str, float]:
    """Run a saved policy deterministically for ``episodes`` (seeds ``seed + i``).

    Returns ``episodes``, ``success_rate``, ``cost_rate`` (fraction of all steps over the force
    limit), ``mean_return``, ``mean_episode_steps``, ``mean_contact_force_n`` (over all steps) and
    ``max_contact_force_n`` (N).
    """
    import gymnasium as gym
    import torch

    from agents.ablation import _load_policy

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    torch.set_num_threads(1)
    model = _load_policy(str(model_path))
    kwargs: dict[str, Any] = {
        "estimator": estimator,
        "num_anatomies": num_anatomies,
        "target_group": target_group,
    }
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = gym.make(ENV_ID, **kwargs)
    successes, returns, lengths, forces, costs = [], [], [], [], []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            total, steps, success = 0.0, 0, False
            while True:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                steps += 1
                forces.append(float(info.get("contact_force_n", 0.0)))
                costs.append(float(info["cost"]))
                success = bool(info.get("is_success", False))
                if terminated or truncated:
                    break
            successes.append(float(success))
            returns.append(total)
            lengths.append(steps)
    finally:
        env.close()
    return {
        "episodes": float(episodes),
        "success_rate": float(np.mean(successes)),
        "cost_rate": float(np.mean(costs)),
        "mean_return": float(np.mean(returns)),
        "mean_episode_steps": float(np.mean(lengths)),
        "mean_contact_force_n": float(np.mean(forces)),
        "max_contact_force_n": float(np.max(forces)),
    }


# ---------------------------------------------------------------------------- CLI
def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``fbg train-agent`` argument parser."""
    from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS

    d = AgentTrainConfig()
    p = argparse.ArgumentParser(
        prog="fbg train-agent",
        description="Train an SB3 PPO/SAC agent on FBGUreteroscope-v0 (resumable; writes "
        "model.zip, checkpoints, learning_curve.csv/png into --out).",
    )
    p.add_argument("--algo", choices=ALGOS, default=d.algo)
    p.add_argument("--estimator", default=d.estimator, help="estimator name, or 'raw' (strains)")
    p.add_argument("--timesteps", type=positive_int, default=d.total_timesteps, help="env steps")
    p.add_argument("--envs", type=positive_int, default=d.n_envs, help="parallel envs")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=Path("agent"), help="output directory")
    p.add_argument("--net", type=positive_int, nargs="+", default=d.net_arch, help="layer sizes")
    p.add_argument("--lr", type=_positive_float, default=d.learning_rate, help="learning rate")
    p.add_argument("--n-steps", type=positive_int, default=d.n_steps, help="PPO rollout per env")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size)
    p.add_argument("--eval-every", type=non_negative_int, default=d.eval_every, help="timesteps")
    p.add_argument("--eval-episodes", type=positive_int, default=d.eval_episodes)
    p.add_argument("--checkpoint-every", type=non_negative_int, default=d.checkpoint_every)
    p.add_argument("--max-episode-steps", type=positive_int, default=None)
    p.add_argument("--anatomies", type=positive_int, default=d.num_anatomies)
    p.add_argument(
        "--bc-episodes",
        type=non_negative_int,
        default=d.bc_episodes,
        help="scripted episodes to behaviour-clone before PPO (0: none)",
    )
    p.add_argument("--bc-epochs", type=positive_int, default=d.bc_epochs)
    p.add_argument("--bc-dagger-iterations", type=non_negative_int, default=d.bc_dagger_iterations)
    p.add_argument("--bc-dagger-episodes", type=positive_int, default=d.bc_dagger_episodes)
    p.add_argument("--bc-log-std", type=float, default=d.bc_log_std)
    p.add_argument(
        "--target-group",
        choices=TARGET_GROUPS,
        default=d.target_group,
        help=(
            "calyces targets are drawn from (default: reachable, see fbg_env.anatomy.reachability)"
        ),
    )
    p.add_argument(
        "--cost-penalty",
        type=_non_negative_float,
        default=None,
        help="reward subtracted per step over the force limit (initial lambda)",
    )
    p.add_argument("--lagrangian", action="store_true", help="dual-ascent update of lambda")
    p.add_argument(
        "--cost-limit",
        type=_non_negative_float,
        default=d.cost_limit,
        help="per-step cost budget of the dual ascent",
    )
    p.add_argument("--lambda-lr", type=_non_negative_float, default=d.lambda_lr)
    p.add_argument("--tensorboard", default=None, help="TensorBoard log dir (if installed)")
    p.add_argument("--no-resume", action="store_true", help="ignore checkpoints in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--final-eval",
        type=non_negative_int,
        default=0,
        help="episodes of a final deterministic evaluation (0: none)",
    )
    return p


def main_train_agent(argv: Sequence[str]) -> int:
    """``fbg train-agent``: parse ``argv``, train, print where the model went."""
    parser = build_parser()
    args = parser.parse_args(list(argv))
    valid = valid_estimators()
    if args.estimator not in valid:
        parser.error(f"unknown estimator {args.estimator!r}; valid names: {', '.join(valid)}")
    config = AgentTrainConfig(
        algo=args.algo,
        estimator=args.estimator,
        total_timesteps=args.timesteps,
        n_envs=args.envs,
        seed=args.seed,
        net_arch=list(args.net),
        learning_rate=args.lr,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every,
        max_episode_steps=args.max_episode_steps,
        num_anatomies=args.anatomies,
        target_group=args.target_group,
        bc_episodes=args.bc_episodes,
        bc_epochs=args.bc_epochs,
        bc_dagger_iterations=args.bc_dagger_iterations,
        bc_dagger_episodes=args.bc_dagger_episodes,
        bc_log_std=args.bc_log_std,
        tensorboard_dir=args.tensorboard,
        cost_penalty=args.cost_penalty,
        lagrangian=args.lagrangian,
        cost_limit=args.cost_limit,
        lambda_lr=args.lambda_lr,
    )
    try:
        config.validate()
    except ValueError as error:
        parser.error(str(error))
    path = train_agent(config, args.out, resume=not args.no_resume, progress=not args.no_progress)
    print(f"wrote {path}")
    if args.final_eval > 0:
        stats = evaluate_policy_stats(
            path,
            config.estimator,
            args.final_eval,
            seed=config.seed + 20_000,
            max_episode_steps=config.max_episode_steps,
            num_anatomies=config.num_anatomies,
            target_group=config.target_group,
        )
        print(json.dumps(stats, indent=1))
    return 0
