"""Tuned hyperparameters in rl-baselines3-zoo (rl_zoo3) format, read into an
:class:`~agents.sb3.config.AgentTrainConfig`.

``agents/hyperparams/<algo>.yml`` holds the recipe that learns the default task from scratch
(the README's learning curves come from it); each file's header has the rl_zoo3 command line
that trains with it. ``fbg train-agent --tuned`` reads the file of ``--algo``, and
``--hyperparams FILE`` another file of the same format; flags given on the command line win.

Only what rl_zoo3 itself understands is used, written as YAML mappings rather than Python
strings so no ``eval`` is needed: the algorithm's constructor arguments, ``n_envs``,
``n_timesteps``, ``policy`` (``MlpPolicy``), ``policy_kwargs`` (``net_arch``, PPO's
``log_std_init``), ``normalize`` (``norm_obs``, ``norm_reward``; SB3's ``VecNormalize``, whose
observation statistics this package stores inside the saved model),
``env_wrapper`` (the Lagrangian cost wrapper of :mod:`agents.constrained` with its
``cost_limit``, ``lambda_init`` and ``lambda_lr``), ``env_kwargs`` (``estimator``,
``num_anatomies``, ``target_group``, ``max_episode_steps``, ``dynamics`` and ``task_config``'s
``force_penalty_per_n``: rl_zoo3 replaces them all when ``--env-kwargs`` is given) and
``monitor_kwargs`` (rl_zoo3 only).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from agents.sb3.config import AgentTrainConfig
from fbg_env.utils.paths import PathArg, as_path

#: The env id rl_zoo3 files are keyed by (``--env`` of ``rl_zoo3.train``).
ZOO_ENV_ID = "FBGUreteroscope-v0"
#: The folder of the shipped rl_zoo3 files (``<algo>.yml``).
HYPERPARAMS_DIR = Path(__file__).resolve().parents[1] / "hyperparams"
#: The env wrapper rl_zoo3 applies for the cost constraint (by its import path).
LAGRANGIAN_WRAPPER = "agents.constrained.LagrangianCostWrapper"

#: rl_zoo3 keys copied straight onto AgentTrainConfig fields.
_DIRECT = {
    "n_envs": "n_envs",
    "n_timesteps": "total_timesteps",
    "learning_rate": "learning_rate",
    "n_steps": "n_steps",
    "batch_size": "batch_size",
    "n_epochs": "n_epochs",
    "gamma": "gamma",
    "gae_lambda": "gae_lambda",
    "clip_range": "clip_range",
    "ent_coef": "ent_coef",
    "buffer_size": "buffer_size",
    "learning_starts": "learning_starts",
    "train_freq": "train_freq",
    "gradient_steps": "gradient_steps",
    "tau": "tau",
}
_INTEGERS = {"n_envs", "total_timesteps", "n_steps", "batch_size", "n_epochs", "buffer_size"}
_INTEGERS |= {"learning_starts", "train_freq", "gradient_steps"}
_OTHER_KEYS = ("policy", "policy_kwargs", "normalize", "env_wrapper", "env_kwargs")
#: ``env_kwargs`` keys (the env's constructor arguments) and their AgentTrainConfig fields.
_ENV_KWARGS = {
    "estimator": "estimator",
    "num_anatomies": "num_anatomies",
    "target_group": "target_group",
    "max_episode_steps": "max_episode_steps",
    "dynamics": "dynamics",
    "force_profile_bins": "force_profile_bins",
}


def tuned_hyperparams_path(algo: str) -> Path:
    """The shipped rl_zoo3 file of ``algo`` (``agents/hyperparams/<algo>.yml``)."""
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        shipped = sorted(p.stem for p in HYPERPARAMS_DIR.glob("*.yml"))
        raise ValueError(f"no tuned hyperparameters for algo {algo!r} (shipped: {shipped})")
    return path


def read_hyperparams(path: PathArg, env_id: str = ZOO_ENV_ID) -> dict[str, Any]:
    """The ``env_id`` entry of an rl_zoo3 YAML file (``ValueError`` naming what is missing)."""
    file = as_path(path, "path")
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"cannot read hyperparameters from {file}: {error}") from error
    if not isinstance(data, dict) or not isinstance(data.get(env_id), dict):
        raise ValueError(f"{file} has no mapping for {env_id!r} (rl_zoo3 format: env id -> keys)")
    return dict(data[env_id])


def config_from_hyperparams(
    hyperparams: dict[str, Any], base: AgentTrainConfig | None = None
) -> AgentTrainConfig:
    """``base`` (default ``AgentTrainConfig()``) with the fields an rl_zoo3 entry sets.

    Raises ``ValueError`` for a key this package does not map (naming it), a policy other than
    ``MlpPolicy`` or an env wrapper other than :data:`LAGRANGIAN_WRAPPER`.
    """
    config = base if base is not None else AgentTrainConfig()
    fields: dict[str, Any] = {}
    for key, value in hyperparams.items():
        if key in _DIRECT:
            name = _DIRECT[key]
            fields[name] = int(value) if name in _INTEGERS else value
        elif key == "policy":
            if value != "MlpPolicy":
                raise ValueError(f"policy must be 'MlpPolicy', got {value!r}")
        elif key == "policy_kwargs":
            fields.update(_policy_kwargs(value))
        elif key == "normalize":
            fields.update(_normalize(value))
        elif key == "env_wrapper":
            fields.update(_lagrangian(value))
        elif key == "env_kwargs":
            fields.update(_env_kwargs(value))
        elif key != "monitor_kwargs":
            raise ValueError(
                f"unsupported rl_zoo3 key {key!r}; supported: {sorted([*_DIRECT, *_OTHER_KEYS])}"
            )
    return replace(config, **fields).validate()


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs must be a YAML mapping, got {value!r}")
    unknown = set(value) - {"net_arch", "log_std_init"}
    if unknown:
        raise ValueError(f"unsupported policy_kwargs {sorted(unknown)} (net_arch, log_std_init)")
    fields: dict[str, Any] = {}
    if "net_arch" in value:
        fields["net_arch"] = [int(n) for n in value["net_arch"]]
    if "log_std_init" in value:
        fields["log_std_init"] = float(value["log_std_init"])
    return fields


def _normalize(value: Any) -> dict[str, bool]:
    if isinstance(value, bool):
        return {"normalize_obs": value, "normalize_reward": value}
    if not isinstance(value, dict) or set(value) - {"norm_obs", "norm_reward"}:
        raise ValueError(f"normalize must be a bool or {{norm_obs, norm_reward}}, got {value!r}")
    return {
        "normalize_obs": bool(value.get("norm_obs", True)),
        "normalize_reward": bool(value.get("norm_reward", True)),
    }


def _env_kwargs(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"env_kwargs must be a YAML mapping, got {value!r}")
    unknown = set(value) - {*_ENV_KWARGS, "task_config"}
    if unknown:
        raise ValueError(
            f"unsupported env_kwargs {sorted(unknown)}; supported: "
            f"{sorted([*_ENV_KWARGS, 'task_config'])}"
        )
    fields = {_ENV_KWARGS[k]: v for k, v in value.items() if k in _ENV_KWARGS}
    task = value.get("task_config", {})
    if not isinstance(task, dict) or set(task) - {"force_penalty_per_n"}:
        raise ValueError(f"env_kwargs.task_config supports force_penalty_per_n only, got {task!r}")
    if "force_penalty_per_n" in task:
        fields["force_penalty_per_n"] = float(task["force_penalty_per_n"])
    return fields


def _lagrangian(value: Any) -> dict[str, Any]:
    wrappers = value if isinstance(value, list) else [value]
    if len(wrappers) != 1:
        raise ValueError(f"env_wrapper: expected one {LAGRANGIAN_WRAPPER}, got {value!r}")
    wrapper = wrappers[0]
    name, kwargs = (wrapper, {}) if isinstance(wrapper, str) else next(iter(wrapper.items()))
    if name != LAGRANGIAN_WRAPPER or not isinstance(kwargs, dict):
        raise ValueError(f"env_wrapper must be {LAGRANGIAN_WRAPPER} with its kwargs, got {value!r}")
    unknown = set(kwargs) - {"cost_limit", "lambda_init", "lambda_lr"}
    if unknown:
        raise ValueError(f"unsupported {LAGRANGIAN_WRAPPER} kwargs {sorted(unknown)}")
    lambda_lr = float(kwargs.get("lambda_lr", 0.05))
    return {
        "cost_penalty": float(kwargs.get("lambda_init", 1.0)),
        "lagrangian": lambda_lr > 0,
        "lambda_lr": lambda_lr,
        "cost_limit": float(kwargs.get("cost_limit", 0.0)),
    }


__all__ = [
    "HYPERPARAMS_DIR",
    "LAGRANGIAN_WRAPPER",
    "ZOO_ENV_ID",
    "config_from_hyperparams",
    "read_hyperparams",
    "tuned_hyperparams_path",
]
