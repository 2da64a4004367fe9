"""SB3 on the native vector env: :class:`NativeVecEnv` adapts a Gymnasium vector env of
``FBGUreteroscope-v0`` (:mod:`fbg_env.envs.ureteroscope_vector`) to SB3's ``VecEnv``.

SB3 resets a finished sub-env in the step that ends it and wants the ended episode's last
observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` for a
time-limit end and (from its ``Monitor``) ``infos[i]["episode"]`` with the return ``r``, length
``l`` and wall time ``t``: the adapter reads the vector env in ``SAME_STEP`` autoreset mode and
builds those per-env ``info`` dicts from the vector ``info`` (``final_obs`` / ``final_info`` at
an episode's end). The episode return is the env's reward; with ``lagrangian`` settings the
rewards SB3 sees are penalised per sub-env by a :class:`~agents.constrained.DualAscent`
multiplier, with the same ``info`` keys as :class:`~agents.constrained.LagrangianCostWrapper`
(which the subprocess path wraps around each env).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from agents.constrained import DualAscent
from agents.rollout import ENV_ID
from fbg_env.envs.ureteroscope_vector import FBGUreteroscopeVectorEnv

#: Keys of the vector info that are not per-env info entries.
_FINAL_KEYS = ("final_obs", "final_info")


def unbatch_info(info: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """The per-env info dicts of a Gymnasium vector ``info`` (arrays with ``_key`` masks,
    nested dicts recursively; ``final_obs`` / ``final_info`` left out)."""
    out: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key.startswith("_") or key in _FINAL_KEYS:
            continue
        mask = info.get(f"_{key}")
        if isinstance(value, dict):
            nested = unbatch_info(value, num_envs)
            for i in range(num_envs):
                if mask is None or mask[i]:
                    out[i][key] = nested[i]
            continue
        for i in range(num_envs):
            if mask is None or mask[i]:
                item = value[i]
                out[i][key] = item.item() if isinstance(item, np.generic) else item
    return out


class NativeVecEnv(VecEnv):
    """SB3 ``VecEnv`` over a native ``FBGUreteroscope-v0`` vector env (see the module docstring).

    Args:
        vector_env: the vector env, in ``SAME_STEP`` autoreset mode.
        lagrangian: ``DualAscent`` keyword arguments (``cost_limit``, ``lambda_init``,
            ``lambda_lr``) to penalise the reward by ``lambda * info["cost"]`` per sub-env, or
            None.
    """

    def __init__(
        self, vector_env: gym.vector.VectorEnv, lagrangian: dict[str, float] | None = None
    ):
        if vector_env.metadata.get("autoreset_mode") is not AutoresetMode.SAME_STEP:
            raise ValueError(
                "NativeVecEnv needs a vector env in SAME_STEP autoreset mode, got "
                f"{vector_env.metadata.get('autoreset_mode')!r}"
            )
        self.venv = vector_env  # before VecEnv.__init__, which reads the sub-envs' render_mode
        super().__init__(
            vector_env.num_envs,
            vector_env.single_observation_space,
            vector_env.single_action_space,
        )
        n = self.num_envs
        self.duals = (
            [DualAscent(**lagrangian) for _ in range(n)] if lagrangian is not None else None
        )
        self._returns = np.zeros(n)
        self._lengths = np.zeros(n, dtype=np.int64)
        self._costs = np.zeros(n)
        self._start = time.time()
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Reset every sub-env (with the seeds of :meth:`seed` and the options of
        ``set_options``, then forgotten, as SB3's own VecEnvs do)."""
        options = self._options
        if all(not o for o in options):
            obs, info = self.venv.reset(seed=list(self._seeds))
            self.reset_infos = unbatch_info(info, self.num_envs)
        else:
            for i in range(self.num_envs):
                mask = np.zeros(self.num_envs, dtype=np.bool_)
                mask[i] = True
                seeds = [self._seeds[i] if k == i else None for k in range(self.num_envs)]
                obs, info = self.venv.reset(seed=seeds, options={**options[i], "reset_mask": mask})
                self.reset_infos[i] = unbatch_info(info, self.num_envs)[i]
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._costs[:] = 0.0
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_async() must come before step_wait()")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        dones = terminated | truncated
        step_infos, final_infos = self._per_env_infos(info)
        out_rewards = np.asarray(rewards, dtype=np.float64).copy()
        infos: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            done = bool(dones[i])
            record = dict(final_infos[i]) if done and final_infos is not None else step_infos[i]
            reward = float(rewards[i])
            cost = float(record.get("cost", 0.0))
            self._returns[i] += reward
            self._lengths[i] += 1
            self._costs[i] += cost
            if self.duals is not None:
                used = self.duals[i].lagrange_lambda
                out_rewards[i] = reward - used * cost
                record["reward_unpenalised"] = reward
                record["lagrange_lambda"] = used
            if done:
                record["terminal_observation"] = info["final_obs"][i]
                record["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                record["episode"] = {
                    "r": round(float(self._returns[i]), 6),
                    "l": int(self._lengths[i]),
                    "t": round(time.time() - self._start, 6),
                }
                if self.duals is not None:
                    self.duals[i].update(self._costs[i] / self._lengths[i])
                self.reset_infos[i] = step_infos[i]
                self._returns[i] = 0.0
                self._lengths[i] = 0
                self._costs[i] = 0.0
            if self.duals is not None:
                record["cost_rate_running"] = self.duals[i].cost_rate_running
            infos.append(record)
        return obs, out_rewards.astype(np.float32), dones, infos

    def _per_env_infos(
        self, info: dict[str, Any]
    ) -> tuple[list[dict[str, Any]], list[dict[str, Any]] | None]:
        """Each sub-env's step info and its ended episode's (None without any): the in-process
        vector env's own per-env dicts (shallow copies), else the vector ``info`` unbatched."""
        if isinstance(self.venv, FBGUreteroscopeVectorEnv):
            held, finals = self.venv.sub_env_infos, self.venv.final_sub_env_infos
            return [dict(d) for d in held], (
                [dict(d) if d is not None else {} for d in finals] if "final_info" in info else None
            )
        final = unbatch_info(info["final_info"], self.num_envs) if "final_info" in info else None
        return unbatch_info(info, self.num_envs), final

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        values = self.venv.get_attr(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self.venv.set_attr_at(list(self._get_indices(indices)), attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        return self.venv.call_at(
            list(self._get_indices(indices)), method_name, *method_args, **method_kwargs
        )

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """The sub-envs are bare envs; the adapter itself does ``Monitor``'s work (the
        ``"episode"`` record), so it answers True for ``Monitor`` (what SB3's
        ``evaluate_policy`` asks before it reads that record)."""
        return [wrapper_class is Monitor for _ in self._get_indices(indices)]

    @property
    def lagrange_lambdas(self) -> list[float] | None:
        """Each sub-env's current multiplier (None without ``lagrangian``)."""
        return None if self.duals is None else [d.lagrange_lambda for d in self.duals]


def make_native_vec_env(
    num_envs: int,
    seed: int | None,
    env_kwargs: dict[str, Any],
    lagrangian: dict[str, float] | None = None,
    env_id: str | Sequence[str] = ENV_ID,
    num_workers: int = 1,
) -> NativeVecEnv:
    """``gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")`` in
    ``SAME_STEP`` mode, adapted to SB3 and seeded (sub-env ``i``: ``seed + i`` at the first
    reset; None: the sub-envs draw their own seeds); ``num_workers`` > 1 spreads the scopes over
    that many processes, this one and ``num_workers - 1`` workers
    (:mod:`fbg_env.envs.sharded_vector`)."""
    vector = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        num_workers=num_workers,
        **env_kwargs,
    )
    env = NativeVecEnv(vector, lagrangian=lagrangian)
    if seed is not None:
        env.seed(seed)
    return env
