"""The one episode loop of the agents, the environment id they make and how a policy is loaded.

:func:`run_episode` drives one episode of ``FBGUreteroscope-v0`` with any ``obs -> action``
callable and records what the callers need: the ablation (forces, costs, estimate errors), policy
evaluation (returns, lengths) and the demonstrations (observations and the scripted labels).
:func:`base_env` is the single typed way into the unwrapped environment.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import fbg_env  # noqa: F401  (registers the id for gym.make in this process)
from estimators.registry import available_estimators
from fbg_env.envs.ureteroscope_v0 import FBGUreteroscopeEnv
from fbg_env.estimation.registry import RAW
from fbg_env.utils.validation import checked_int

#: The id every agent makes; the ``fbg_env:`` prefix makes subprocess workers import the package.
ENV_ID = "fbg_env:FBGUreteroscope-v0"

#: A controller or policy: one observation in, one action (3,) in [-1, 1] out.
Policy = Callable[[np.ndarray], np.ndarray]


def env_estimator_choices() -> tuple[str, ...]:
    """Every ``estimator=`` the env accepts here: ``"raw"`` (strains), then the estimators."""
    return (RAW, *available_estimators())


def make_env(**env_kwargs: Any) -> gym.Env:
    """``gym.make(ENV_ID, **env_kwargs)`` (time limit and checkers included)."""
    return gym.make(ENV_ID, **env_kwargs)


def base_env(env: gym.Env) -> FBGUreteroscopeEnv:
    """The :class:`FBGUreteroscopeEnv` inside ``env``'s wrappers (TypeError if there is none)."""
    base = env.unwrapped
    if not isinstance(base, FBGUreteroscopeEnv):
        raise TypeError(f"expected an FBGUreteroscope env, got {type(base).__name__}")
    return base


def load_policy(path: str | os.PathLike[str]) -> Any:
    """A saved stable-baselines3 PPO or SAC model (on the CPU); ValueError naming both errors."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    from stable_baselines3 import PPO, SAC  # lazy: SB3 (and torch) cost seconds to import

    errors = []
    for algo in (PPO, SAC):
        try:
            return algo.load(str(path), device="cpu")
        except Exception as error:  # any load failure: try the next algorithm
            errors.append(f"{algo.__name__}: {error}")
    raise ValueError(f"could not load policy {str(path)!r} as PPO or SAC: {'; '.join(errors)}")


#: The model attribute holding the observation statistics a policy was trained with (set by
#: ``fbg train-agent --normalize-obs``; saved inside the model zip, so no extra file travels
#: with it): ``{"mean": [...], "var": [...], "count": n, "epsilon": e, "clip_obs": c}``.
OBS_NORMALIZATION_ATTR = "fbg_obs_normalization"

#: The model attribute holding the env arguments that shape the observation a policy was
#: trained on beyond its estimator (set by ``fbg train-agent``, saved inside the zip):
#: ``{"force_profile_bins": P}``, or absent/empty for the default layout.
ENV_OPTIONS_ATTR = "fbg_env_options"


def policy_env_options(model: Any) -> dict[str, Any]:
    """The observation arguments stored in ``model`` (:data:`ENV_OPTIONS_ATTR`; ``{}`` if
    none), to build the env it was trained on: ``make_env(estimator=..., **options)``."""
    options = getattr(model, ENV_OPTIONS_ATTR, None) or {}
    if not isinstance(options, dict):
        raise ValueError(f"{ENV_OPTIONS_ATTR} of a policy must be a dict, got {options!r}")
    return dict(options)


def check_policy_fits(model: Any, env: gym.Env, label: str = "policy") -> None:
    """Raise ValueError unless ``model`` (an SB3 model) observes ``env``'s observation shape:
    a policy evaluated under another estimator kind (``raw`` against an estimate) or another
    layout (``force_profile_bins``) would otherwise fail deep inside torch."""
    have = tuple(getattr(model, "observation_space", env.observation_space).shape)
    want = tuple(env.observation_space.shape)
    if have != want:
        raise ValueError(
            f"{label} observes shape {have}, the env gives {want}: evaluate it under the "
            f"estimator kind and observation options it was trained with "
            f"(stored options: {policy_env_options(model)})"
        )


def make_policy_env(model: Any, label: str = "policy", **env_kwargs: Any) -> gym.Env:
    """:func:`make_env` with ``env_kwargs`` on the observation layout stored in ``model``
    (:func:`policy_env_options`), checked to fit it (:func:`check_policy_fits`: ValueError,
    the env closed, otherwise)."""
    env = make_env(**env_kwargs, **policy_env_options(model))
    try:
        check_policy_fits(model, env, label)
    except ValueError:
        env.close()
        raise
    return env


def normalize_observation(model: Any, obs: np.ndarray) -> np.ndarray:
    """``obs`` as the policy saw it in training: SB3 ``VecNormalize``'s
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` with the statistics stored
    in the model (:data:`OBS_NORMALIZATION_ATTR`), or ``obs`` unchanged if it has none."""
    stats = getattr(model, OBS_NORMALIZATION_ATTR, None)
    if stats is None:
        return obs
    mean = np.asarray(stats["mean"], dtype=np.float64)
    scale = np.sqrt(np.asarray(stats["var"], dtype=np.float64) + float(stats["epsilon"]))
    clip = float(stats["clip_obs"])
    return np.clip((np.asarray(obs, dtype=np.float64) - mean) / scale, -clip, clip).astype(
        np.float32
    )


def deterministic(model: Any) -> Policy:
    """``obs -> action`` of a stable-baselines3 model acting deterministically (on normalised
    observations if it was trained on them, see :func:`normalize_observation`)."""

    def act(obs: np.ndarray) -> np.ndarray:
        action = model.predict(normalize_observation(model, obs), deterministic=True)[0]
        return np.asarray(action, dtype=np.float64)

    return act


@dataclass
class Episode:
    """What happened in one episode (per-step lists have one entry per ``env.step``).

    Attributes:
        seed: the reset seed.
        options: the reset options (``anatomy``/``target``), or an empty dict.
        rewards: step rewards.
        costs: step costs (1 above the force limit).
        forces_n: the largest true contact force of each step, N.
        tip_errors_mm: estimated-vs-true tip distance of each step with an estimate, mm.
        force_errors_mn: |estimated - true| force of each step with a force estimate, mN.
        observations: the observation each step acted on (float32), with ``record=True``.
        labels: the labeller's action for each observation, with a ``label`` callable.
        success: whether the last step reached the target.
        physics_fault: whether any step reported a physics fault.
        wall_time_s: wall-clock time of the steps, s.
    """

    seed: int
    options: dict[str, int]
    rewards: list[float] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)
    forces_n: list[float] = field(default_factory=list)
    tip_errors_mm: list[float] = field(default_factory=list)
    force_errors_mn: list[float] = field(default_factory=list)
    observations: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    success: bool = False
    physics_fault: bool = False
    wall_time_s: float = 0.0

    @property
    def steps(self) -> int:
        return len(self.rewards)

    @property
    def total_reward(self) -> float:
        return float(sum(self.rewards))


def run_episode(
    env: gym.Env,
    act: Policy | None,
    *,
    seed: int,
    options: Mapping[str, int] | None = None,
    on_reset: Callable[[], None] | None = None,
    label: Policy | None = None,
    max_steps: int | None = None,
    track_estimates: bool = False,
    record: bool = False,
) -> Episode:
    """Reset ``env`` with ``seed`` (and ``options``) and step it until the episode ends.

    Args:
        env: an FBGUreteroscope env (possibly wrapped).
        act: the acting ``obs -> action``; None acts with ``label``'s action.
        seed: reset seed.
        options: reset options (``{"anatomy": i, "target": j}``).
        on_reset: called right after the reset (e.g. a controller's ``reset``).
        label: a labeller called on every observation before ``act`` (DAgger's expert); its
            actions are recorded in :attr:`Episode.labels`.
        max_steps: stop after this many steps (None: the env's own time limit).
        track_estimates: record the estimate's tip and force errors against the ground truth.
        record: keep the observations.
    """
    if act is None and label is None:
        raise ValueError("run_episode needs act or label")
    checked_int(seed, "seed")
    max_steps = checked_int(max_steps, "max_steps", minimum=0, allow_none=True)
    base = base_env(env) if track_estimates else None
    episode = Episode(seed=int(seed), options=dict(options or {}))
    obs, _ = env.reset(seed=int(seed), options=episode.options or None)
    if on_reset is not None:
        on_reset()
    limit = max_steps if max_steps is not None else math.inf
    started = time.perf_counter()
    while episode.steps < limit:
        labelled = label(obs) if label is not None else None
        if record:
            episode.observations.append(np.asarray(obs, dtype=np.float32))
        if labelled is not None:
            episode.labels.append(labelled)
        action = labelled if act is None else act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        episode.rewards.append(float(reward))
        episode.forces_n.append(float(info.get("contact_force_n", 0.0)))
        episode.costs.append(float(info["cost"]))
        if base is not None:
            _track(base, episode)
        episode.success = bool(info.get("is_success", False))
        episode.physics_fault = episode.physics_fault or bool(info.get("physics_fault", False))
        if terminated or truncated:
            break
    episode.wall_time_s = time.perf_counter() - started
    return episode


def _track(base: FBGUreteroscopeEnv, episode: Episode) -> None:
    """Append this step's estimate errors (tip, mm; force, mN) when there is an estimate."""
    truth, estimate = base.ground_truth, base.last_estimate
    if estimate is None or truth is None:
        return
    episode.tip_errors_mm.append(
        float(np.linalg.norm(estimate.tip_mm[0] - truth.tip_position_base_mm))
    )
    force_estimate = float(estimate.force_n[0])
    if math.isfinite(force_estimate):
        episode.force_errors_mn.append(1000.0 * abs(force_estimate - truth.max_contact_force_n))


__all__ = [
    "ENV_ID",
    "ENV_OPTIONS_ATTR",
    "OBS_NORMALIZATION_ATTR",
    "Episode",
    "Policy",
    "base_env",
    "check_policy_fits",
    "deterministic",
    "env_estimator_choices",
    "load_policy",
    "make_env",
    "make_policy_env",
    "normalize_observation",
    "policy_env_options",
    "run_episode",
]
