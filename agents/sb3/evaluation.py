"""Deterministic evaluation of a saved SB3 policy over seeded episodes (the shared rollout)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from agents.rollout import deterministic, load_policy, make_policy_env, run_episode
from estimators.registry import RECOMMENDED_ESTIMATOR
from fbg_env.utils.paths import PathArg


def evaluate_policy_stats(
    model_path: PathArg,
    estimator: str = RECOMMENDED_ESTIMATOR,
    episodes: int = 10,
    seed: int = 0,
    max_episode_steps: int | None = None,
    num_anatomies: int = 1,
    target_group: str = "any",
) -> dict[str, float]:
    """Run a saved policy deterministically for ``episodes`` (seeds ``seed + i``), on the
    observation layout stored in it (:func:`agents.rollout.make_policy_env`).

    Returns ``episodes``, ``success_rate``, ``cost_rate`` (fraction of all steps over the force
    limit), ``mean_return``, ``mean_episode_steps``, ``mean_contact_force_n`` (over all steps) and
    ``max_contact_force_n`` (N).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    torch.set_num_threads(1)
    model = load_policy(model_path)
    kwargs: dict[str, Any] = {
        "estimator": estimator,
        "num_anatomies": num_anatomies,
        "target_group": target_group,
    }
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = make_policy_env(model, str(model_path), **kwargs)
    act = deterministic(model)
    successes, returns, lengths, forces, costs = [], [], [], [], []
    try:
        for i in range(episodes):
            episode = run_episode(env, act, seed=seed + i)
            successes.append(float(episode.success))
            returns.append(episode.total_reward)
            lengths.append(episode.steps)
            forces.extend(episode.forces_n)
            costs.extend(episode.costs)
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
