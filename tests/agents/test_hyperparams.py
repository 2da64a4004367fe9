"""The tuned rl_zoo3 recipes, ``fbg train-agent --tuned`` and observation normalisation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

from agents.rollout import OBS_NORMALIZATION_ATTR, deterministic, load_policy
from agents.sb3 import AgentTrainConfig, train_agent
from agents.sb3.cli import build_parser, config_from_arguments
from agents.sb3.config import env_kwargs
from agents.sb3.hyperparams import (
    LAGRANGIAN_WRAPPER,
    ZOO_ENV_ID,
    config_from_hyperparams,
    read_hyperparams,
    tuned_hyperparams_path,
)


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_each_shipped_recipe_reads_into_the_config_it_states(algo: str) -> None:
    raw = yaml.safe_load(tuned_hyperparams_path(algo).read_text())[ZOO_ENV_ID]
    config = config_from_hyperparams(read_hyperparams(tuned_hyperparams_path(algo)))
    assert config.n_envs == raw["n_envs"]
    assert config.total_timesteps == int(raw["n_timesteps"])
    assert config.learning_rate == pytest.approx(float(raw["learning_rate"]))
    assert config.gamma == raw["gamma"] and config.batch_size == raw["batch_size"]
    assert config.net_arch == raw["policy_kwargs"]["net_arch"]
    assert config.normalize_obs is raw["normalize"]["norm_obs"]
    assert config.normalize_reward is raw["normalize"]["norm_reward"]
    (wrapper,) = raw["env_wrapper"]
    kwargs = wrapper[LAGRANGIAN_WRAPPER]
    assert config.lagrangian and config.cost_limit == kwargs["cost_limit"]
    assert config.cost_penalty == kwargs["lambda_init"]
    assert config.estimator == raw["env_kwargs"]["estimator"]
    assert config.force_penalty_per_n == raw["env_kwargs"]["task_config"]["force_penalty_per_n"]


def _write(tmp_path: Path, entry: dict) -> Path:
    path = tmp_path / "h.yml"
    path.write_text(yaml.safe_dump({ZOO_ENV_ID: entry}))
    return path


def test_recipe_errors_name_the_bad_key(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unsupported rl_zoo3 key 'use_sde'"):
        config_from_hyperparams(read_hyperparams(_write(tmp_path, {"use_sde": True})))
    with pytest.raises(ValueError, match="policy must be 'MlpPolicy'"):
        config_from_hyperparams({"policy": "CnnPolicy"})
    with pytest.raises(ValueError, match="env_wrapper must be"):
        config_from_hyperparams({"env_wrapper": ["some.OtherWrapper"]})
    with pytest.raises(ValueError, match="unsupported env_kwargs"):
        config_from_hyperparams({"env_kwargs": {"render_mode": "human"}})
    with pytest.raises(ValueError, match="gamma must be in"):
        config_from_hyperparams({"gamma": 1.5})
    with pytest.raises(ValueError, match="dynamics must be one of"):
        config_from_hyperparams({"env_kwargs": {"dynamics": "mujoco"}})
    other = tmp_path / "other.yml"
    other.write_text("CartPole-v1:\n  n_envs: 8\n")
    with pytest.raises(ValueError, match="no mapping for 'FBGUreteroscope-v0'"):
        read_hyperparams(other)


def test_env_kwargs_dynamics_reaches_the_envs() -> None:
    config = config_from_hyperparams({"env_kwargs": {"dynamics": "pybullet"}})
    assert config.dynamics == "pybullet"
    assert env_kwargs(config)["dynamics"] == "pybullet"
    assert "dynamics" not in env_kwargs(AgentTrainConfig())  # the env's own default


def test_a_fixed_penalty_wrapper_is_not_lagrangian() -> None:
    config = config_from_hyperparams(
        {"env_wrapper": [{LAGRANGIAN_WRAPPER: {"lambda_init": 0.5, "lambda_lr": 0.0}}]}
    )
    assert config.cost_penalty == 0.5 and not config.lagrangian and config.uses_cost


def test_tuned_cli_flags_override_the_recipe() -> None:
    parser = build_parser()
    tuned = config_from_arguments(parser.parse_args(["--tuned"]))
    recipe = config_from_hyperparams(read_hyperparams(tuned_hyperparams_path("ppo")))
    assert tuned.n_steps == recipe.n_steps and tuned.normalize_obs == recipe.normalize_obs
    changed = config_from_arguments(
        parser.parse_args(["--tuned", "--n-steps", "8", "--no-normalize-obs", "--anatomies", "1"])
    )
    assert changed.n_steps == 8 and not changed.normalize_obs and changed.num_anatomies == 1
    assert changed.batch_size == recipe.batch_size  # untouched fields keep the recipe's value
    plain = config_from_arguments(parser.parse_args([]))
    assert plain.n_steps == AgentTrainConfig().n_steps and not plain.normalize_obs
    with pytest.raises(ValueError, match="bc_episodes with normalize_obs"):
        config_from_arguments(parser.parse_args(["--tuned", "--bc-episodes", "2"]))
    with pytest.raises(ValueError, match="not both"):
        config_from_arguments(parser.parse_args(["--tuned", "--hyperparams", "x.yml"]))


def test_force_penalty_reaches_the_env_task() -> None:
    parser = build_parser()
    config = config_from_arguments(parser.parse_args(["--force-penalty", "0"]))
    from agents.sb3.config import env_kwargs

    env = gym.make("fbg_env:FBGUreteroscope-v0", **{**env_kwargs(config), "estimator": "oracle"})
    try:
        assert env.unwrapped.task.config.force_penalty_per_n == 0.0
        assert env.unwrapped.task.config.success_bonus == 10.0  # the other weights unchanged
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown field"):
        gym.make("fbg_env:FBGUreteroscope-v0", task_config={"force_penalty": 0.0})


def test_normalised_observations_travel_inside_the_model(tmp_path: Path) -> None:
    config = AgentTrainConfig(
        estimator="oracle",
        total_timesteps=64,
        n_envs=2,
        net_arch=[16],
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        eval_every=32,
        eval_episodes=2,
        checkpoint_every=32,
        max_episode_steps=16,
        normalize_obs=True,
        normalize_reward=True,
    )
    train_agent(config, tmp_path, progress=False)
    model = load_policy(tmp_path / "model.zip")
    stats = getattr(model, OBS_NORMALIZATION_ATTR)
    assert stats["count"] > 64  # the running statistics of every training observation
    checkpoint = load_policy(tmp_path / "checkpoints" / "agent_32_steps.zip")
    assert getattr(checkpoint, OBS_NORMALIZATION_ATTR)["count"] < stats["count"]
    env = gym.make("fbg_env:FBGUreteroscope-v0", estimator="oracle")
    try:
        obs, _ = env.reset(seed=3)
    finally:
        env.close()
    scaled = (obs - np.asarray(stats["mean"])) / np.sqrt(np.asarray(stats["var"]) + 1e-8)
    scaled = np.clip(scaled, -stats["clip_obs"], stats["clip_obs"]).astype(np.float32)
    expected = model.predict(scaled, deterministic=True)[0]
    np.testing.assert_allclose(deterministic(model)(obs), expected, rtol=0, atol=1e-6)
    raw = model.predict(obs, deterministic=True)[0]
    assert not np.allclose(raw, expected)  # the normalisation is really applied


def test_force_profile_bins_reach_the_envs_from_the_cli_and_the_recipe() -> None:
    parser = build_parser()
    config = config_from_arguments(
        parser.parse_args(["--estimator", "oracle_contacts", "--force-profile-bins", "8"])
    )
    assert config.force_profile_bins == 8
    assert env_kwargs(config)["force_profile_bins"] == 8
    assert "force_profile_bins" not in env_kwargs(AgentTrainConfig())  # the default layout
    recipe = config_from_hyperparams({"env_kwargs": {"force_profile_bins": 4}})
    assert recipe.force_profile_bins == 4
    with pytest.raises(SystemExit):
        parser.parse_args(["--force-profile-bins", "-1"])
    for bad, message in (
        ({"force_profile_bins": -1}, "force_profile_bins must be an int >= 0"),
        ({"force_profile_bins": 2, "estimator": "raw"}, "'raw' carries no force"),
    ):
        with pytest.raises(ValueError, match=message):
            AgentTrainConfig(**bad).validate()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_each_recipe_trains_on_the_recommended_estimator(algo: str) -> None:
    """The recipes and ``fbg train-agent``'s default name the same estimator, with and without
    ``--tuned``; a flag given wins."""
    from estimators.registry import RECOMMENDED_ESTIMATOR

    parser = build_parser()
    for argv in (["--algo", algo, "--tuned"], ["--algo", algo]):
        config = config_from_arguments(parser.parse_args([*argv, "--out", "x"]))
        assert config.estimator == RECOMMENDED_ESTIMATOR, argv
    flagged = parser.parse_args(["--algo", algo, "--tuned", "--estimator", "oracle", "--out", "x"])
    assert config_from_arguments(flagged).estimator == "oracle"
