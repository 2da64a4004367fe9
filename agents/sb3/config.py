"""The settings of an agent-training run (:class:`AgentTrainConfig`) and its file names.

Timesteps are env steps summed over the vectorised envs (one step = ``control_period_s`` of
simulated time, 0.05 s by default); forces in N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from agents.rollout import env_estimator_choices
from estimators.registry import RECOMMENDED_ESTIMATOR
from fbg_env.envs.ureteroscope_v0 import check_target_group
from fbg_env.estimation.registry import RAW
from fbg_env.sim.scope import DYNAMICS
from fbg_env.utils.validation import checked_int

ALGOS: tuple[str, ...] = ("ppo", "sac")
#: How the training envs are vectorised: the native batched env (one process, the scopes
#: stepped together, :mod:`agents.sb3.vector`), ``SubprocVecEnv`` (one process per env when
#: ``n_envs > 1``) or ``DummyVecEnv`` (envs stepped one after another).
VEC_ENVS: tuple[str, ...] = ("native", "subproc", "dummy")
CHECKPOINT_PREFIX = "agent"
CURVE_COLUMNS: tuple[str, ...] = (
    "source",
    "timesteps",
    "episodes",
    "mean_return",
    "success_rate",
    "cost_rate",
    "lagrange_lambda",
    "wall_time_s",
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
        n_envs: parallel envs.
        vec_env: how they are vectorised (:data:`VEC_ENVS`): ``"native"`` (the batched env,
            default), ``"subproc"`` (``SubprocVecEnv`` when ``n_envs > 1``) or ``"dummy"``.
        env_workers: processes stepping the native env's scopes (``num_workers`` of
            :class:`~fbg_env.envs.sharded_vector.ShardedVectorEnv`: this one and
            ``env_workers - 1`` worker processes; 1: all scopes in this process).
        seed: seed of the envs (``seed + i`` for env i), of the eval env (``seed + 10_000``) and of
            the algorithm.
        net_arch: hidden layer sizes of the policy and value/Q networks.
        learning_rate: optimiser step size.
        n_steps: PPO rollout length per env (steps).
        batch_size: minibatch size (samples).
        n_epochs: PPO epochs per rollout.
        gamma: discount factor per step.
        gae_lambda: PPO's GAE lambda (bias-variance trade-off of the advantage).
        clip_range: PPO's policy-ratio clip.
        ent_coef: PPO entropy coefficient.
        log_std_init: PPO's initial log standard deviation of the Gaussian policy (actions are
            in [-1, 1], so 0 explores with a standard deviation of one full range).
        buffer_size: SAC replay buffer size (transitions).
        learning_starts: SAC steps before the first update.
        train_freq: SAC: vector-env steps between updates (each step adds ``n_envs``
            transitions).
        gradient_steps: SAC: gradient steps per update.
        tau: SAC's target-network soft-update coefficient.
        normalize_obs: wrap the training env in SB3's ``VecNormalize`` normalising the
            observations by their running mean and standard deviation. The statistics are
            stored inside every saved model (:data:`agents.rollout.OBS_NORMALIZATION_ATTR`) and
            applied by :func:`agents.rollout.deterministic`: the observation blocks are scaled
            into [-1, 1] by physical scales, so the target (about 40 mm of a 150 mm scale, 3 mm
            to succeed) spans a few hundredths of the unit without it.
        normalize_reward: ``VecNormalize`` scaling of the reward by the running standard
            deviation of the discounted return (training only: a policy never sees rewards).
        eval_every: timesteps between evaluations (0: no evaluation).
        eval_episodes: episodes per evaluation.
        checkpoint_every: timesteps between checkpoints (0: none).
        max_episode_steps: episode step limit (None: the env's 400).
        num_anatomies: procedural anatomies in each env.
        target_group: the env's ``target_group`` (``"any"``, a calyx group or ``"reachable"``).
        tensorboard_dir: TensorBoard log directory (used only if ``tensorboard`` is installed).
        dynamics: who integrates the scope chain (the env's ``dynamics``: ``"pybullet"`` or
            ``"compiled"``; None: the env's default, compiled in the native vector env and
            pybullet in single envs).
        force_profile_bins: the env's ``force_profile_bins``: P > 0 appends a coarse force
            profile (P arc bins of the estimate's force distribution) to the observation; 0
            (default): the dominant contact only. Stored in the saved model
            (:data:`agents.rollout.ENV_OPTIONS_ATTR`), so an evaluation builds the same
            observation.
        force_penalty_per_n: the env's reward penalty per N of force above the limit (None:
            the env's default, :class:`fbg_env.envs.task.TaskConfig`'s). Constrained training
            (``lagrangian``) sets it to 0, so the force limit enters only through the cost and
            its multiplier, not twice.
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
    estimator: str = RECOMMENDED_ESTIMATOR
    total_timesteps: int = 100_000
    n_envs: int = 2
    vec_env: str = "native"
    env_workers: int = 1
    seed: int = 0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    learning_rate: float = 3e-4
    n_steps: int = 512
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    log_std_init: float = 0.0
    buffer_size: int = 100_000
    learning_starts: int = 1000
    train_freq: int = 1
    gradient_steps: int = 1
    tau: float = 0.005
    normalize_obs: bool = False
    normalize_reward: bool = False
    eval_every: int = 10_000
    eval_episodes: int = 5
    checkpoint_every: int = 10_000
    max_episode_steps: int | None = None
    num_anatomies: int = 1
    target_group: str = "any"
    tensorboard_dir: str | None = None
    force_profile_bins: int = 0
    force_penalty_per_n: float | None = None
    dynamics: str | None = None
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
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {self.vec_env!r}")
        if not 1 <= self.env_workers <= self.n_envs:
            raise ValueError(
                f"env_workers must be in [1, n_envs={self.n_envs}], got {self.env_workers}"
            )
        if self.env_workers > 1 and self.vec_env != "native":
            raise ValueError("env_workers > 1 needs vec_env='native'")
        valid = valid_estimators()
        if self.estimator not in valid:
            raise ValueError(
                f"unknown estimator {self.estimator!r}; valid names: {', '.join(valid)}"
            )
        for name in (
            "total_timesteps",
            "n_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "train_freq",
            "gradient_steps",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("eval_every", "checkpoint_every", "learning_starts"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.eval_episodes < 1 or self.curve_window < 1 or self.num_anatomies < 1:
            raise ValueError("eval_episodes, curve_window and num_anatomies must be >= 1")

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
        if self.bc_episodes and self.normalize_obs:
            raise ValueError(
                "bc_episodes with normalize_obs: the clone would learn raw observations that "
                "the policy then sees normalised; use one or the other"
            )
        if not math.isfinite(self.bc_log_std):
            raise ValueError(f"bc_log_std must be finite, got {self.bc_log_std}")

        check_target_group(self.target_group)
        bins = checked_int(self.force_profile_bins, "force_profile_bins", minimum=0)
        if bins and self.estimator == RAW:
            raise ValueError(f"force_profile_bins needs an estimator: {RAW!r} carries no force")
        if not self.net_arch or any(int(n) < 1 for n in self.net_arch):
            raise ValueError(f"net_arch must be non-empty positive sizes, got {self.net_arch}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        for name in ("gamma", "gae_lambda", "tau"):
            value = getattr(self, name)
            if not 0 < value <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        if not (math.isfinite(self.clip_range) and self.clip_range > 0):
            raise ValueError(f"clip_range must be > 0, got {self.clip_range}")
        if not (math.isfinite(self.ent_coef) and self.ent_coef >= 0):
            raise ValueError(f"ent_coef must be >= 0, got {self.ent_coef}")
        if not math.isfinite(self.log_std_init):
            raise ValueError(f"log_std_init must be finite, got {self.log_std_init}")
        if self.dynamics is not None and self.dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS} or None, got {self.dynamics!r}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.force_penalty_per_n is not None and not (
            math.isfinite(self.force_penalty_per_n) and self.force_penalty_per_n >= 0
        ):
            raise ValueError(f"force_penalty_per_n must be >= 0, got {self.force_penalty_per_n}")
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
    return env_estimator_choices()


def env_kwargs(config: AgentTrainConfig) -> dict[str, Any]:
    """The ``gym.make`` keyword arguments of ``config``'s envs."""
    kwargs: dict[str, Any] = {
        "estimator": config.estimator,
        "num_anatomies": config.num_anatomies,
        "target_group": config.target_group,
    }
    if config.max_episode_steps is not None:
        kwargs["max_episode_steps"] = config.max_episode_steps
    if config.force_penalty_per_n is not None:
        kwargs["task_config"] = {"force_penalty_per_n": config.force_penalty_per_n}
    if config.dynamics is not None:
        kwargs["dynamics"] = config.dynamics
    kwargs.update(observation_env_kwargs(config))
    return kwargs


def observation_env_kwargs(config: AgentTrainConfig) -> dict[str, Any]:
    """The env arguments that shape ``config``'s observation beyond its estimator (empty for
    the default layout): what a policy trained under ``config`` needs to be evaluated."""
    return {"force_profile_bins": config.force_profile_bins} if config.force_profile_bins else {}
