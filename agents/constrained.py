"""Training with the cost signal: a simple primal-dual (Lagrangian) reward wrapper.

The env reports ``info["cost"] = 1.0`` on every step whose largest contact force exceeds the force
limit (Safety-Gymnasium convention). Constrained RL asks for

    max_pi  E[sum_t r_t]   subject to   E[c_t] <= d                              (per-step budget d)

whose Lagrangian is ``L(pi, lambda) = E[sum_t (r_t - lambda * c_t)] + lambda * d * T``. A
primal-dual method alternates

* **primal step** (the RL algorithm, unchanged): maximise the *penalised* reward
  ``r'_t = r_t - lambda * c_t`` (this wrapper returns ``r'_t``);
* **dual step** (this wrapper, at each episode end): gradient ascent on ``lambda``,

      lambda <- clip(lambda + lambda_lr * (cbar - d), 0, lambda_max),

  where ``cbar`` is the episode's cost rate (costs per step, in [0, 1]) and ``d`` the per-step
  budget ``cost_limit``.

So ``lambda`` grows while the policy spends more than its budget and shrinks (never below 0) once it
spends less; with ``cost_limit = 0`` it can only grow or stay. ``lambda_lr = 0`` gives a fixed
penalty. This is the plain Lagrangian relaxation (as in PPO-Lagrangian, without PID or
cost-critic refinements): deterministic, no random numbers, no global state. In a vectorised env
every worker holds its own ``lambda``; they see the same policy and so move together in
expectation. :mod:`agents.sb3.training` adds the wrapper when ``cost_penalty`` or ``lagrangian``
is set.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym


class DualAscent:
    """The multiplier of one env and its dual-ascent update (module docstring).

    Args:
        cost_limit: per-step cost budget ``d`` (fraction of steps allowed over the limit), >= 0.
        lambda_init: initial multiplier, reward units per unit cost, >= 0.
        lambda_lr: dual step size ``eta`` per episode, >= 0 (0: fixed penalty).
        lambda_max: upper clip of the multiplier, > 0.
        running_decay: weight of the old value in the monitoring moving average, in [0, 1).
    """

    def __init__(
        self,
        cost_limit: float = 0.0,
        lambda_init: float = 1.0,
        lambda_lr: float = 0.05,
        lambda_max: float = 100.0,
        running_decay: float = 0.9,
    ) -> None:
        for name, value in (
            ("cost_limit", cost_limit),
            ("lambda_init", lambda_init),
            ("lambda_lr", lambda_lr),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(lambda_max) and lambda_max > 0):
            raise ValueError(f"lambda_max must be finite and > 0, got {lambda_max}")
        if not 0 <= running_decay < 1:
            raise ValueError(f"running_decay must be in [0, 1), got {running_decay}")
        self.cost_limit = float(cost_limit)
        self.lambda_lr = float(lambda_lr)
        self.lambda_max = float(lambda_max)
        self.running_decay = float(running_decay)
        self.lagrange_lambda = min(float(lambda_init), self.lambda_max)
        self.cost_rate_running: float | None = None

    def update(self, cost_rate: SupportsFloat) -> float:
        """One dual-ascent step from an observed cost rate (costs per step); returns new lambda."""
        rate = float(cost_rate)
        if not math.isfinite(rate):
            raise ValueError(f"cost_rate must be finite, got {rate}")
        step = self.lambda_lr * (rate - self.cost_limit)
        self.lagrange_lambda = min(max(self.lagrange_lambda + step, 0.0), self.lambda_max)
        if self.cost_rate_running is None:
            self.cost_rate_running = rate
        else:
            d = self.running_decay
            self.cost_rate_running = d * self.cost_rate_running + (1 - d) * rate
        return self.lagrange_lambda


class LagrangianCostWrapper(gym.Wrapper):
    """Subtract ``lambda * info["cost"]`` from the reward; update ``lambda`` by dual ascent.

    ``info`` gains ``"reward_unpenalised"`` (the env's reward), ``"lagrange_lambda"`` (the
    multiplier used on this step) and ``"cost_rate_running"`` (an exponential moving average of the
    per-episode cost rate, for monitoring only: the dual step uses the finished episode's rate).
    """

    def __init__(
        self,
        env: gym.Env,
        cost_limit: float = 0.0,
        lambda_init: float = 1.0,
        lambda_lr: float = 0.05,
        lambda_max: float = 100.0,
        cost_key: str = "cost",
        running_decay: float = 0.9,
    ) -> None:
        """Wrap ``env``.

        Args:
            env: an env that puts a per-step cost (>= 0; 1.0 = violation) in ``info[cost_key]``.
            cost_key: the ``info`` key holding the cost.
            cost_limit, lambda_init, lambda_lr, lambda_max, running_decay: as
                :class:`DualAscent`'s.
        """
        super().__init__(env)
        self.dual = DualAscent(cost_limit, lambda_init, lambda_lr, lambda_max, running_decay)
        self.cost_key = cost_key
        self._episode_cost = 0.0
        self._episode_steps = 0

    @property
    def lagrange_lambda(self) -> float:
        """The multiplier the next step uses."""
        return self.dual.lagrange_lambda

    @property
    def cost_rate_running(self) -> float | None:
        """Moving average of the finished episodes' cost rates (None before the first)."""
        return self.dual.cost_rate_running

    def reset(self, **kwargs: Any):
        self._episode_cost = 0.0
        self._episode_steps = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.cost_key not in info:
            raise KeyError(f"LagrangianCostWrapper needs info[{self.cost_key!r}] from the env")
        cost = float(info[self.cost_key])
        used_lambda = self.lagrange_lambda
        penalised = float(reward) - used_lambda * cost
        self._episode_cost += cost
        self._episode_steps += 1
        if terminated or truncated:
            self.update_lambda(self._episode_cost / self._episode_steps)
        info = dict(info)
        info["reward_unpenalised"] = float(reward)
        info["lagrange_lambda"] = used_lambda
        info["cost_rate_running"] = self.cost_rate_running
        return obs, penalised, terminated, truncated, info

    def update_lambda(self, cost_rate: SupportsFloat) -> float:
        """One dual-ascent step from an observed cost rate (costs per step); returns new lambda."""
        return self.dual.update(cost_rate)
