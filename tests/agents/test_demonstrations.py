"""Behaviour cloning of the scripted controller into PPO (agents.demonstrations)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.demonstrations import behaviour_clone, collect_scripted_demos, pretrain_ppo
from agents.sb3.training import AgentTrainConfig, _new_model, make_train_env, train_agent

ENV_KWARGS = {"estimator": "oracle", "max_episode_steps": 30}


@pytest.fixture(scope="module")
def demos():
    return collect_scripted_demos(ENV_KWARGS, episodes=2, seed=7, gamma=0.9)


@pytest.fixture()
def model():
    config = AgentTrainConfig(estimator="oracle", n_envs=1, net_arch=[32], max_episode_steps=30)
    env = make_train_env(config)
    yield _new_model(config, env, None)
    env.close()


def test_demos_are_scripted_actions_with_discounted_returns(demos) -> None:
    assert len(demos) == demos.observations.shape[0] == demos.returns.shape[0] == 60
    assert demos.actions.shape == (60, 3) and np.all(np.abs(demos.actions) <= 1.0)
    assert demos.successes.shape == demos.cost_rates.shape == (2,)
    assert np.all(np.isfinite(demos.returns))
    again = collect_scripted_demos(ENV_KWARGS, episodes=2, seed=7, gamma=0.9)
    np.testing.assert_array_equal(again.actions, demos.actions)  # seeded: same episodes
    np.testing.assert_allclose(again.returns, demos.returns)


def test_raw_student_is_labelled_by_an_oracle_teacher(demos) -> None:
    """A strain-observing student gets the labels the scripted controller gives on oracle
    estimates of the very same episodes (same seeds: same anatomy, target and sensor draws)."""
    raw = collect_scripted_demos(
        {**ENV_KWARGS, "estimator": "raw"}, episodes=2, seed=7, gamma=0.9, teacher="oracle"
    )
    assert raw.observations.shape == (60, 46) and demos.observations.shape == (60, 31)
    np.testing.assert_allclose(raw.actions, demos.actions, atol=1e-6)
    with pytest.raises(ValueError, match="'estimate' observation"):
        collect_scripted_demos({**ENV_KWARGS, "estimator": "raw"}, episodes=1, seed=0)


def test_pretraining_fits_the_scripted_actions_and_sets_the_noise(demos, model) -> None:
    import torch

    obs = torch.as_tensor(demos.observations)
    with torch.no_grad():
        before = float(
            (
                (
                    model.policy.get_distribution(obs).distribution.mean
                    - torch.as_tensor(demos.actions)
                )
                ** 2
            ).mean()
        )
    stats = pretrain_ppo(model, demos, epochs=60, learning_rate=3e-3, log_std=-1.5, seed=0)
    assert stats["samples"] == len(demos)
    assert stats["action_mse"] < 0.5 * before
    assert np.allclose(model.policy.log_std.detach().numpy(), -1.5)


def test_dagger_rounds_are_labelled_by_the_controller(model) -> None:
    stats = behaviour_clone(
        model, ENV_KWARGS, episodes=1, dagger_iterations=1, dagger_episodes=1, epochs=2, seed=3
    )
    assert [r["actor"] for r in stats["rounds"]] == ["scripted", "clone (DAgger round 1)"]
    assert stats["samples"] == 60


def test_warm_started_training_writes_bc_stats(tmp_path: Path) -> None:
    config = AgentTrainConfig(
        estimator="oracle",
        total_timesteps=64,
        n_envs=1,
        net_arch=[16],
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        eval_every=0,
        checkpoint_every=0,
        max_episode_steps=20,
        bc_episodes=1,
        bc_dagger_iterations=0,
        bc_epochs=2,
    )
    assert train_agent(config, tmp_path, progress=False).exists()
    record = json.loads((tmp_path / "bc.json").read_text())
    assert record["samples"] == 20 and record["rounds"][0]["actor"] == "scripted"


def test_bad_arguments_fail_clearly(demos, model) -> None:
    with pytest.raises(ValueError, match="episodes"):
        collect_scripted_demos(ENV_KWARGS, episodes=0, seed=0)
    with pytest.raises(ValueError, match="epochs"):
        pretrain_ppo(model, demos, epochs=0)
    with pytest.raises(ValueError, match="algo='ppo'"):
        AgentTrainConfig(algo="sac", bc_episodes=2).validate()
    with pytest.raises(ValueError, match="dagger"):
        behaviour_clone(model, ENV_KWARGS, episodes=1, dagger_iterations=-1)
