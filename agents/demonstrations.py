"""Warm-starting PPO from the scripted controller: demonstrations and behaviour cloning.

PPO from scratch rarely finds the target inside a short budget: the roll that puts the target in
the bending plane, then a bend timed with the insertion, is a narrow sequence for random
exploration. :func:`collect_scripted_demos` records episodes of
:class:`~agents.scripted.ForceAwareController` acting on the *same estimated observations* the
agent will see, and :func:`pretrain_ppo` fits the PPO policy's action mean to the scripted
actions (mean squared error) and its value head to the demonstrations' discounted returns, then
sets the policy's exploration noise to ``log_std``. PPO then fine-tunes on the env's reward as
usual; the saved model is a plain SB3 PPO zip. ``fbg train-agent --bc-episodes N`` does all of
this before training.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from agents.rollout import base_env, make_env, run_episode
from agents.scripted import ControllerConfig, ForceAwareController
from fbg_env.envs.observation import ObservationScales, make_observation


@dataclass(frozen=True)
class Demonstrations:
    """Scripted transitions: ``observations`` (N, D) float32, ``actions`` (N, 3) in [-1, 1],
    ``returns`` (N,) discounted return-to-go, plus per-episode ``successes`` and
    ``cost_rates`` (fraction of the episode's steps over the force limit)."""

    observations: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    successes: np.ndarray
    cost_rates: np.ndarray

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def __add__(self, other: Demonstrations) -> Demonstrations:
        return Demonstrations(
            *(
                np.concatenate([getattr(self, name), getattr(other, name)])
                for name in ("observations", "actions", "returns", "successes", "cost_rates")
            )
        )


def collect_scripted_demos(
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    gamma: float = 0.99,
    actor: Callable[[np.ndarray], np.ndarray] | None = None,
    teacher: str | None = None,
) -> Demonstrations:
    """Record ``episodes`` episodes (reset seeds ``seed + i``) labelled with scripted actions.

    Args:
        env_kwargs: keyword arguments of ``gym.make`` (estimator, target_group, ...).
        episodes: number of episodes (>= 1).
        seed: reset seed of the first episode.
        gamma: discount of the returns-to-go (the PPO agent's gamma).
        actor: who acts. None: the scripted controller (plain demonstrations). A policy
            ``obs -> action``: it drives, and the scripted controller only labels the states it
            visits (DAgger), which teaches recovery from the policy's own mistakes.
        teacher: estimator whose view the scripted controller acts on
            (``env.privileged_observation``), while the recorded observations stay the env's
            own: how a ``"raw"`` (strain) student learns from an oracle-informed demonstrator.
            None: the controller sees the env's observations (which must then be estimates).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    env = make_env(**env_kwargs)
    observations, actions, returns, successes, cost_rates = [], [], [], [], []
    try:
        base = base_env(env)
        if teacher is None:
            controller = ForceAwareController.for_env(env)

            def view(obs: np.ndarray) -> np.ndarray:
                return obs
        else:
            builder = make_observation(
                "estimate", base.sensor.num_samples, base.scope_config, ObservationScales()
            )
            limit = base.task.config.force_limit_n
            controller = ForceAwareController(builder, ControllerConfig(force_limit_n=limit))

            def view(obs: np.ndarray) -> np.ndarray:
                return base.privileged_observation(teacher)

        def label(obs: np.ndarray) -> np.ndarray:
            return controller(view(obs))

        act = None if actor is None else lambda obs: np.asarray(actor(obs), dtype=np.float32)
        for i in range(episodes):
            episode = run_episode(
                env, act, seed=seed + i, on_reset=controller.reset, label=label, record=True
            )
            observations.extend(episode.observations)
            actions.extend(episode.labels)
            rewards = episode.rewards
            to_go, running = np.empty(len(rewards)), 0.0
            for k in range(len(rewards) - 1, -1, -1):
                running = rewards[k] + gamma * running
                to_go[k] = running
            returns.append(to_go)
            successes.append(float(episode.success))
            cost_rates.append(float(np.mean(episode.costs)))
    finally:
        env.close()
    return Demonstrations(
        observations=np.stack(observations).astype(np.float32),
        actions=np.stack(actions).astype(np.float32),
        returns=np.concatenate(returns).astype(np.float32),
        successes=np.asarray(successes),
        cost_rates=np.asarray(cost_rates),
    )


def pretrain_ppo(
    model,
    demos: Demonstrations,
    epochs: int = 50,
    learning_rate: float = 1e-3,
    batch_size: int = 256,
    log_std: float = -1.0,
    seed: int = 0,
) -> dict[str, float]:
    """Behaviour-clone ``demos`` into an SB3 PPO ``model`` in place.

    Minimises ``mse(policy mean, scripted action) + mse(value, return-to-go)`` with Adam
    over shuffled minibatches (order from ``torch.Generator().manual_seed(seed)``), then fills
    the policy's ``log_std`` (state-independent Gaussian noise) with ``log_std``.

    Returns:
        ``{"action_mse": ..., "value_mse": ..., "samples": ...}`` of the last epoch.
    """
    if len(demos) == 0:
        raise ValueError("demos hold no transitions")
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs}, {batch_size}")
    if not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
    if not math.isfinite(log_std):
        raise ValueError(f"log_std must be finite, got {log_std}")
    policy = model.policy
    if not hasattr(policy, "log_std"):
        raise ValueError("pretrain_ppo needs a PPO Gaussian policy (a log_std parameter)")
    obs = torch.as_tensor(demos.observations)
    act = torch.as_tensor(demos.actions)
    ret = torch.as_tensor(demos.returns)
    optimiser = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    generator = torch.Generator().manual_seed(int(seed))
    policy.set_training_mode(True)
    action_mse = value_mse = math.nan
    for _ in range(epochs):
        order = torch.randperm(len(demos), generator=generator)
        sums = np.zeros(2)
        for start in range(0, len(demos), batch_size):
            idx = order[start : start + batch_size]
            mean = policy.get_distribution(obs[idx]).distribution.mean
            value = policy.predict_values(obs[idx]).squeeze(-1)
            loss_action = torch.mean((mean - act[idx]) ** 2)
            loss_value = torch.mean((value - ret[idx]) ** 2)
            optimiser.zero_grad()
            (loss_action + loss_value).backward()
            optimiser.step()
            sums += len(idx) * np.array([loss_action.item(), loss_value.item()])
        action_mse, value_mse = sums / len(demos)
    policy.set_training_mode(False)
    with torch.no_grad():
        policy.log_std.fill_(float(log_std))
    return {"action_mse": float(action_mse), "value_mse": float(value_mse), "samples": len(demos)}


def behaviour_clone(
    model,
    env_kwargs: dict[str, Any],
    episodes: int,
    dagger_iterations: int = 3,
    dagger_episodes: int = 8,
    epochs: int = 100,
    log_std: float = -1.0,
    seed: int = 0,
    gamma: float = 0.99,
    teacher: str | None = None,
) -> dict[str, Any]:
    """Scripted demonstrations, then DAgger rounds, cloned into the PPO ``model`` in place.

    ``episodes`` scripted episodes (seeds ``seed``, ``seed + 1``, ...) are cloned; then, for each
    of ``dagger_iterations`` rounds, the cloned policy drives ``dagger_episodes`` episodes (seeds
    ``seed + 1000 (k + 1) + i``), the scripted controller labels them, and the policy is cloned
    again on everything so far. Plain behaviour cloning drifts into states the demonstrator never
    visited (into the walls, where the force back-off matters most); the DAgger rounds are what
    make the clone reach targets (measured in the README). ``teacher``: see
    :func:`collect_scripted_demos` (needed when the env's observations are raw strains).

    Returns:
        Per-round statistics: ``rounds`` (list of dicts with the acting policy's success and cost
        rates and the cloning losses) and the number of ``samples``.
    """
    if dagger_iterations < 0 or dagger_episodes < 1:
        raise ValueError(
            f"dagger_iterations must be >= 0 and dagger_episodes >= 1, got "
            f"{dagger_iterations}, {dagger_episodes}"
        )
    demos = collect_scripted_demos(env_kwargs, episodes, seed, gamma, teacher=teacher)
    rounds = [
        {
            "actor": "scripted",
            "success_rate": float(np.mean(demos.successes)),
            "cost_rate": float(np.mean(demos.cost_rates)),
            **pretrain_ppo(model, demos, epochs=epochs, log_std=log_std, seed=seed),
        }
    ]
    for k in range(dagger_iterations):

        def actor(obs: np.ndarray) -> np.ndarray:
            return model.predict(obs, deterministic=True)[0]

        visited = collect_scripted_demos(
            env_kwargs, dagger_episodes, seed + 1000 * (k + 1), gamma, actor=actor, teacher=teacher
        )
        demos = demos + visited
        rounds.append(
            {
                "actor": f"clone (DAgger round {k + 1})",
                "success_rate": float(np.mean(visited.successes)),
                "cost_rate": float(np.mean(visited.cost_rates)),
                **pretrain_ppo(model, demos, epochs=epochs, log_std=log_std, seed=seed + k + 1),
            }
        )
    return {"rounds": rounds, "samples": len(demos)}
