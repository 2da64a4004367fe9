"""Agent training: a tiny PPO run, resume, the Lagrangian wrapper and argument errors."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.constrained import LagrangianCostWrapper
from agents.sb3 import (
    AgentTrainConfig,
    evaluate_policy_stats,
    latest_checkpoint,
    main_train_agent,
    train_agent,
)


def _tiny(total: int, **overrides) -> AgentTrainConfig:
    settings = {
        "algo": "ppo",
        "estimator": "oracle",
        "total_timesteps": total,
        "n_envs": 1,
        "seed": 0,
        "net_arch": [16],
        "n_steps": 64,
        "batch_size": 32,
        "n_epochs": 1,
        "eval_every": 64,
        "eval_episodes": 1,
        "checkpoint_every": 64,
        "max_episode_steps": 32,
    }
    settings.update(overrides)
    return AgentTrainConfig(**settings)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo")
    train_agent(_tiny(128), out, progress=False)
    return out


def test_tiny_ppo_run_writes_a_loadable_model(tiny_run: Path) -> None:
    from stable_baselines3 import PPO

    model_path = tiny_run / "model.zip"
    assert model_path.exists()
    assert (tiny_run / "learning_curve.png").exists()
    model = PPO.load(model_path, device="cpu")
    assert model.num_timesteps == 128
    env = gym.make("fbg_env:FBGUreteroscope-v0", estimator="oracle")
    try:
        obs, _ = env.reset(seed=0)
        action, _ = model.predict(obs, deterministic=True)
        assert env.action_space.contains(np.asarray(action, dtype=np.float32))
    finally:
        env.close()
    with (tiny_run / "learning_curve.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert {r["source"] for r in rows} == {"train", "eval"}
    train_steps = [r["timesteps"] for r in rows if r["source"] == "train"]
    assert len(set(train_steps)) == len(train_steps)
    for r in rows:
        assert 0.0 <= float(r["cost_rate"]) <= 1.0
        assert 0.0 <= float(r["success_rate"]) <= 1.0


def test_training_leaves_no_logger_folder_in_the_temp_dir(tmp_path: Path, monkeypatch) -> None:
    import tempfile

    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    train_agent(_tiny(64), tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "model.zip").exists()
    assert list(temp.glob("SB3-*")) == []


def test_resume_continues_the_timestep_count(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    train_agent(_tiny(64), tmp_path, progress=False)
    assert latest_checkpoint(tmp_path).name == "agent_64_steps.zip"
    train_agent(_tiny(192), tmp_path, progress=False)
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps == 192
    assert latest_checkpoint(tmp_path).name == "agent_192_steps.zip"


def test_evaluate_policy_stats(tiny_run: Path) -> None:
    stats = evaluate_policy_stats(tiny_run / "model.zip", "oracle", 1, seed=0, max_episode_steps=8)
    assert stats["mean_episode_steps"] <= 8
    assert 0.0 <= stats["cost_rate"] <= 1.0
    assert stats["max_contact_force_n"] >= stats["mean_contact_force_n"] >= 0.0


class _CostlyEnv(gym.Env):
    """Reward 1 and cost ``cost`` every step; episodes of 5 steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, cost: float) -> None:
        self.cost, self.t = cost, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, np.float32), 1.0, self.t >= 5, False, {"cost": self.cost}


def test_lagrangian_wrapper_penalises_and_lambda_grows_over_budget() -> None:
    env = LagrangianCostWrapper(_CostlyEnv(1.0), cost_limit=0.2, lambda_init=0.5, lambda_lr=0.1)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, terminated, _, info = env.step(np.zeros(1))
        assert info["lagrange_lambda"] == pytest.approx(0.5)
        assert reward == pytest.approx(1.0 - 0.5 * 1.0)
        assert info["reward_unpenalised"] == 1.0
    assert terminated
    # lambda <- 0.5 + 0.1 * (1.0 - 0.2)
    assert env.lagrange_lambda == pytest.approx(0.58)
    env.reset()
    _, reward, *_ = env.step(np.zeros(1))
    assert reward == pytest.approx(1.0 - 0.58)


def test_lagrangian_lambda_shrinks_under_budget_and_stays_non_negative() -> None:
    env = LagrangianCostWrapper(_CostlyEnv(0.0), cost_limit=0.5, lambda_init=0.02, lambda_lr=0.1)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, *_ = env.step(np.zeros(1))
        assert reward == 1.0
    assert env.lagrange_lambda == 0.0
    fixed = LagrangianCostWrapper(_CostlyEnv(1.0), lambda_init=2.0, lambda_lr=0.0)
    fixed.reset()
    for _ in range(5):
        fixed.step(np.zeros(1))
    assert fixed.lagrange_lambda == 2.0
    with pytest.raises(ValueError, match="lambda_lr"):
        LagrangianCostWrapper(_CostlyEnv(0.0), lambda_lr=-1.0)


def test_dual_ascent_defaults_and_its_running_average() -> None:
    """The documented defaults (no budget, lambda 1, step 0.05, clipped at 100); the running
    cost rate starts at the first episode's and then moves by ``1 - running_decay`` of the
    difference, in the wrapper too."""
    from agents.constrained import DualAscent

    dual = DualAscent()
    assert (dual.cost_limit, dual.lagrange_lambda, dual.lambda_lr, dual.lambda_max) == (
        0.0, 1.0, 0.05, 100.0,
    )  # fmt: skip
    assert dual.update(0.5) == pytest.approx(1.0 + 0.05 * 0.5)
    assert dual.cost_rate_running == 0.5
    dual.update(0.1)
    assert dual.cost_rate_running == pytest.approx(0.9 * 0.5 + 0.1 * 0.1)
    assert DualAscent(lambda_init=500.0).lagrange_lambda == 100.0
    assert DualAscent(lambda_init=3.0, lambda_lr=100.0, lambda_max=4.0).update(1.0) == 4.0
    wrapper = LagrangianCostWrapper(_CostlyEnv(1.0), running_decay=0.5)
    settings = (wrapper.dual.cost_limit, wrapper.lagrange_lambda, wrapper.dual.lambda_lr)
    assert (*settings, wrapper.dual.lambda_max) == (0.0, 1.0, 0.05, 100.0)  # DualAscent's
    for cost in (1.0, 0.0):
        wrapper.env.cost = cost
        wrapper.reset()
        for _ in range(5):
            *_, info = wrapper.step(np.zeros(1))
    assert info["cost_rate_running"] == pytest.approx(0.5)  # 0.5 * 1.0 + 0.5 * 0.0
    assert wrapper.lagrange_lambda == pytest.approx(1.0 + 0.05 * 1.0)


def test_dual_ascent_names_each_bad_setting() -> None:
    from agents.constrained import DualAscent

    for name, value in (("cost_limit", -0.1), ("lambda_init", -1.0), ("lambda_lr", np.nan)):
        with pytest.raises(ValueError, match=rf"^{name} must be finite and >= 0, got"):
            DualAscent(**{name: value})
    for value in (0.0, math.inf, -1.0):
        with pytest.raises(ValueError, match=r"^lambda_max must be finite and > 0, got"):
            DualAscent(lambda_max=value)
    assert DualAscent(lambda_max=0.5).lambda_max == 0.5
    for value in (1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=r"^running_decay must be in \[0, 1\), got"):
            DualAscent(running_decay=value)
    assert DualAscent(running_decay=0.0).running_decay == 0.0
    with pytest.raises(ValueError, match=r"^cost_rate must be finite, got nan$"):
        DualAscent().update(math.nan)

    class NoCost(_CostlyEnv):
        def step(self, action):
            obs, reward, terminated, truncated, _ = super().step(action)
            return obs, reward, terminated, truncated, {}

    env = LagrangianCostWrapper(NoCost(0.0), cost_key="violation")
    env.reset()
    with pytest.raises(KeyError, match="needs info\\['violation'\\] from the env"):
        env.step(np.zeros(1))


def test_cost_penalty_run_records_lambda(tmp_path: Path) -> None:
    config = _tiny(64, cost_penalty=0.3, lagrangian=True, eval_every=0, checkpoint_every=0)
    train_agent(config, tmp_path, progress=False)
    with (tmp_path / "learning_curve.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows and all(float(r["lagrange_lambda"]) >= 0 for r in rows)
    # no checkpoints: a longer rerun continues from the final model; a finished one returns
    from stable_baselines3 import PPO

    config.total_timesteps = 128
    path = train_agent(config, tmp_path, progress=False)
    assert PPO.load(path, device="cpu").num_timesteps == 128
    before = path.stat().st_mtime_ns
    train_agent(config, tmp_path, progress=False)
    assert path.stat().st_mtime_ns == before


def test_bad_arguments_fail_clearly(capsys, tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main_train_agent(["--estimator", "nope", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert "unknown estimator 'nope'" in err and "conv1d" in err and "raw" in err
    with pytest.raises(SystemExit):
        main_train_agent(["--timesteps", "0"])
    assert "positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train_agent(["--algo", "dqn"])
    with pytest.raises(ValueError, match="unknown estimator"):
        train_agent(_tiny(64, estimator="bogus"), tmp_path)
    with pytest.raises(ValueError, match="total_timesteps"):
        train_agent(_tiny(0), tmp_path)


def test_tiny_sac_run_saves_and_resumes_with_its_replay_buffer(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    config = _tiny(48, algo="sac", learning_starts=16, buffer_size=1000, checkpoint_every=48)
    config.eval_every = 0
    train_agent(config, tmp_path, progress=False)
    assert (tmp_path / "checkpoints" / "agent_replay_buffer_48_steps.pkl").exists()
    config.total_timesteps = 64
    train_agent(config, tmp_path, progress=False)
    model = SAC.load(tmp_path / "model.zip", device="cpu")
    assert model.num_timesteps == 64


def test_saved_model_runs_in_the_ablation(tiny_run: Path, tmp_path: Path) -> None:
    from agents.ablation import run_ablation

    result = run_ablation(
        ["oracle"], controllers=[str(tiny_run / "model.zip")], episodes=1, out_dir=tmp_path,
        max_steps=5,
    )  # fmt: skip
    assert [r["controller"] for r in result["rows"]] == ["policy:model"]
    assert result["records"][0]["steps"] == 5


def test_resuming_with_another_estimator_fails_clearly(tiny_run: Path) -> None:
    with pytest.raises(ValueError, match="estimator='oracle'"):
        train_agent(_tiny(512, estimator="model"), tiny_run, progress=False)


def test_a_force_profile_policy_carries_its_layout_to_the_ablation(tmp_path: Path) -> None:
    """The observation options travel inside the zip (and its checkpoints): the ablation builds
    the env the policy was trained on, and a layout mismatch is a clear error."""
    from agents.ablation import run_ablation
    from agents.rollout import check_policy_fits, load_policy, make_env, policy_env_options

    config = _tiny(64, estimator="oracle_contacts", force_profile_bins=4)
    path = train_agent(config, tmp_path / "run", progress=False)
    model = load_policy(path)
    assert policy_env_options(model) == {"force_profile_bins": 4}
    assert model.observation_space.shape == (35,)
    checkpoint = load_policy(latest_checkpoint(tmp_path / "run"))
    assert policy_env_options(checkpoint) == {"force_profile_bins": 4}
    result = run_ablation(
        ["oracle_contacts"], controllers=[str(path)], episodes=1, out_dir=tmp_path / "abl",
        max_steps=3,
    )  # fmt: skip
    assert result["records"][0]["steps"] == 3
    stats = evaluate_policy_stats(path, "oracle_contacts", episodes=1, max_episode_steps=3)
    assert stats["mean_episode_steps"] == 3
    with pytest.raises(ValueError, match="needs an estimator"):  # the stored layout, under raw
        evaluate_policy_stats(path, "raw", episodes=1, max_episode_steps=3)
    env = make_env(estimator="oracle")
    try:
        with pytest.raises(ValueError, match=r"observes shape \(35,\), the env gives \(31,\)"):
            check_policy_fits(model, env)
    finally:
        env.close()
    with pytest.raises(ValueError, match="force_profile_bins"):  # resume with another layout
        train_agent(
            _tiny(128, estimator="oracle_contacts", force_profile_bins=2),
            tmp_path / "run",
            progress=False,
        )


def test_evaluating_a_policy_on_another_observation_kind_is_a_clear_error(tiny_run: Path) -> None:
    with pytest.raises(ValueError, match=r"observes shape \(31,\), the env gives \(46,\)"):
        evaluate_policy_stats(tiny_run / "model.zip", "raw", episodes=1, max_episode_steps=3)
