"""The SB3 callbacks of a training run: the training-episode learning curve, evaluations that
also count costs (steps over the force limit), checkpoints and a tqdm progress bar."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.vec_env import VecNormalize
from tqdm.auto import tqdm

from agents.rollout import OBS_NORMALIZATION_ATTR
from agents.sb3.config import CHECKPOINT_PREFIX, AgentTrainConfig
from agents.sb3.curve import LearningCurve


def store_obs_statistics(model: Any) -> None:
    """Copy the training env's ``VecNormalize`` observation statistics into the model
    (:data:`agents.rollout.OBS_NORMALIZATION_ATTR`), so every zip saved next carries them."""
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is None or not vec_normalize.norm_obs:
        return
    rms = vec_normalize.obs_rms
    setattr(
        model,
        OBS_NORMALIZATION_ATTR,
        {
            "mean": [float(x) for x in rms.mean],
            "var": [float(x) for x in rms.var],
            "count": float(rms.count),
            "epsilon": float(vec_normalize.epsilon),
            "clip_obs": float(vec_normalize.clip_obs),
        },
    )


def restore_obs_statistics(model: Any, env: Any) -> None:
    """Seed ``env``'s ``VecNormalize`` with the statistics stored in a resumed ``model``."""
    stats = getattr(model, OBS_NORMALIZATION_ATTR, None)
    if stats is None or not isinstance(env, VecNormalize) or not env.norm_obs:
        return
    env.obs_rms.mean = np.asarray(stats["mean"], dtype=np.float64)
    env.obs_rms.var = np.asarray(stats["var"], dtype=np.float64)
    env.obs_rms.count = float(stats["count"])


class ObsStatisticsCallback(BaseCallback):
    """Keep the model's copy of the observation statistics current (before checkpoints and the
    evaluation's best-model save, which come after it in the callback list)."""

    def _on_step(self) -> bool:
        store_obs_statistics(self.model)
        return True


class TrainCurveCallback(BaseCallback):
    """Append a ``train`` row to ``curve`` every ``every`` timesteps from finished training
    episodes (the last ``window`` of them)."""

    def __init__(self, every: int, curve: LearningCurve, window: int) -> None:
        super().__init__()
        self.every = max(1, every)
        self.curve = curve
        self.window = window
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
                self.episodes.append((float(ep["r"]), success, int(ep["l"]), self.running_cost[i]))
                self.running_cost[i] = 0.0
            elif done:
                self.running_cost[i] = 0.0
        if self.num_timesteps >= self.next_row:
            self.next_row += self.every
            self.write_row()
        return True

    def write_row(self) -> None:
        recent = self.episodes[-self.window :]
        if not recent or len(self.episodes) == self.last_row_episodes:
            return  # nothing new since the last row
        self.last_row_episodes = len(self.episodes)
        returns, successes, steps, costs = (np.asarray(x, float) for x in zip(*recent, strict=True))
        self.curve.append(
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
    """SB3's EvalCallback, also counting costs; appends an ``eval`` row to ``curve`` per
    evaluation (other arguments as ``EvalCallback``'s)."""

    def __init__(self, eval_env: Any, curve: LearningCurve, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.curve = curve
        self._costs: list[float] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        self._costs.append(float(locals_["info"].get("cost", 0.0)))

    def _on_step(self) -> bool:
        self._costs: list[float] = []
        will_eval = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        result = super()._on_step()
        if will_eval:
            self.curve.append(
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
        total = self.locals["total_timesteps"]
        self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step")

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.model.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


def make_callbacks(
    config: AgentTrainConfig,
    out_dir: Path,
    curve: LearningCurve,
    progress: bool,
    eval_env: Any | None = None,
) -> list[Any]:
    """The SB3 callbacks: training-episode curve, eval (on ``eval_env``, needed when
    ``config.eval_every > 0``), checkpoints, progress bar."""
    per_env = max(1, config.n_envs)
    eval_every = config.eval_every if config.eval_every > 0 else config.total_timesteps
    callbacks: list[Any] = [TrainCurveCallback(eval_every, curve, config.curve_window)]
    if config.normalize_obs:
        callbacks.insert(0, ObsStatisticsCallback())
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
        if eval_env is None:
            raise ValueError("eval_every > 0 needs an eval_env")
        callbacks.append(
            CostEvalCallback(
                eval_env,
                curve,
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
