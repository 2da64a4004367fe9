"""train_agent's resume logic on a stand-in env (fast): weights, timesteps, learning curve, errors.

The kidney env is replaced by a small seeded env with the same spaces (the resume logic does not
depend on the physics), so a run takes well under a second.
"""

from __future__ import annotations

import csv
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents.training as training
from agents.training import AgentTrainConfig, LearningCurve, latest_checkpoint, train_agent


class StandIn(gym.Env):
    """31 observations from the seeded generator, cost on every third step, 8-step episodes."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (31,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 31).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        obs = self.np_random.uniform(-1, 1, 31).astype(np.float32)
        reward = float(-np.sum(np.square(action)))
        info = {"cost": float(self.t % 3 == 0), "is_success": False}
        return obs, reward, self.t >= 8, False, info


def _stand_in_env(config, lambda_init=None, seed_offset=0):
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(StandIn, n_envs=config.n_envs, seed=config.seed + seed_offset)


@pytest.fixture(autouse=True)
def stand_in(monkeypatch):
    seeds: list[int] = []

    def train_env(config, lambda_init=None, seed_offset=0):
        seeds.append(seed_offset)
        return _stand_in_env(config, lambda_init, seed_offset)

    monkeypatch.setattr(training, "make_train_env", train_env)
    monkeypatch.setattr(training, "make_eval_env", lambda config: _stand_in_env(config, None, 99))
    return seeds


def config(total: int, **overrides) -> AgentTrainConfig:
    settings = {
        "algo": "ppo",
        "estimator": "oracle",
        "total_timesteps": total,
        "n_envs": 1,
        "seed": 0,
        "net_arch": [8],
        "n_steps": 16,
        "batch_size": 16,
        "n_epochs": 1,
        "eval_every": 32,
        "eval_episodes": 1,
        "checkpoint_every": 32,
    }
    settings.update(overrides)
    return AgentTrainConfig(**settings)


def weights(path: Path) -> dict[str, torch.Tensor]:
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu").policy.state_dict()


def rows(out: Path) -> list[dict[str, str]]:
    with (out / "learning_curve.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_resumed_weights_are_the_checkpoints(tmp_path: Path, stand_in) -> None:
    train_agent(config(64), tmp_path, progress=False)
    checkpoints = tmp_path / "checkpoints"
    assert latest_checkpoint(tmp_path) == checkpoints / "agent_64_steps.zip"
    # Lose the newest checkpoint and the final model: the run resumes from 32 steps (two PPO
    # updates of 16 steps in); with nothing left to train the saved model is the checkpoint.
    (checkpoints / "agent_64_steps.zip").unlink()
    (tmp_path / "model.zip").unlink()
    train_agent(config(32), tmp_path, progress=False)
    resumed = weights(tmp_path / "model.zip")
    assert_same_weights(resumed, weights(checkpoints / "agent_32_steps.zip"))
    from stable_baselines3 import PPO

    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps == 32
    # ... and not a fresh network (a silent restart would differ)
    fresh = training._new_model(config(32), _stand_in_env(config(32)), None).policy.state_dict()
    assert any(not torch.equal(resumed[k], fresh[k]) for k in fresh)
    assert stand_in == [0, 32]  # the resumed env is seeded past the first run's episodes


def test_resume_continues_training_and_keeps_one_curve(tmp_path: Path, stand_in) -> None:
    from stable_baselines3 import PPO

    train_agent(config(64), tmp_path, progress=False)
    first = rows(tmp_path)
    assert sorted({int(r["timesteps"]) for r in first if r["source"] == "train"}) == [32, 64]
    # Interrupted after the 32-step checkpoint: drop what came later, then rerun to 96.
    (tmp_path / "checkpoints" / "agent_64_steps.zip").unlink()
    (tmp_path / "model.zip").unlink()
    train_agent(config(96), tmp_path, progress=False)
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps == 96
    assert latest_checkpoint(tmp_path).name == "agent_96_steps.zip"
    second = rows(tmp_path)
    kept = [r for r in first if int(r["timesteps"]) <= 32]
    assert second[: len(kept)] == kept  # the rows up to the checkpoint, unchanged
    for source in ("train", "eval"):
        steps = [int(r["timesteps"]) for r in second if r["source"] == source]
        assert steps == sorted(set(steps)) == [32, 64, 96], source  # no duplicates
    assert stand_in == [0, 32]
    # The stand-in costs on steps 3 and 6 of its 8 and never succeeds: every row's cost rate is
    # exactly 2/8 and its success rate 0, for training episodes and evaluations alike.
    for r in second:
        assert float(r["cost_rate"]) == 0.25 and float(r["success_rate"]) == 0.0, r
        assert float(r["mean_return"]) < 0.0
    assert [int(r["episodes"]) for r in second if r["source"] == "eval"] == [1, 1, 1]


def test_a_finished_run_returns_without_training(tmp_path: Path, stand_in) -> None:
    path = train_agent(config(32), tmp_path, progress=False)
    before = (path.stat().st_mtime_ns, path.read_bytes())
    assert train_agent(config(32), tmp_path, progress=False) == path
    assert (path.stat().st_mtime_ns, path.read_bytes()) == before
    assert stand_in == [0]  # no env was even built


def test_no_resume_starts_over(tmp_path: Path, stand_in) -> None:
    from stable_baselines3 import PPO

    train_agent(config(64), tmp_path, progress=False)
    train_agent(config(32), tmp_path, resume=False, progress=False)
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps == 32
    assert [int(r["timesteps"]) for r in rows(tmp_path) if r["source"] == "train"] == [32]
    assert stand_in == [0, 0]


@pytest.mark.parametrize("name", ["checkpoints/agent_32_steps.zip", "model.zip"])
def test_a_corrupt_agent_checkpoint_is_a_clear_error(tmp_path: Path, name: str) -> None:
    train_agent(config(32), tmp_path, progress=False)
    if name == "model.zip":
        (tmp_path / "checkpoints" / "agent_32_steps.zip").unlink()
    target = tmp_path / name
    target.write_bytes(target.read_bytes()[:100])  # truncated
    with pytest.raises(ValueError, match=r"cannot load .*: corrupt or not a ppo model"):
        train_agent(config(64), tmp_path, progress=False)


def test_resuming_another_algorithm_or_network_is_refused(tmp_path: Path) -> None:
    train_agent(config(32), tmp_path, progress=False)
    (tmp_path / "model.zip").unlink()
    with pytest.raises(ValueError, match=r"net_arch=\[8\], not \[4\]: pass resume=False"):
        train_agent(config(64, net_arch=[4]), tmp_path, progress=False)


def test_latest_checkpoint_picks_the_most_steps(tmp_path: Path) -> None:
    assert latest_checkpoint(tmp_path) is None
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for name in ("agent_64_steps.zip", "agent_512_steps.zip", "agent_96_steps.zip",
                 "agent_replay_buffer_900_steps.pkl", "other_1000_steps.zip"):  # fmt: skip
        (folder / name).write_bytes(b"")
    assert latest_checkpoint(tmp_path) == folder / "agent_512_steps.zip"


def test_learning_curve_drop_after_and_last_lambda(tmp_path: Path) -> None:
    path = tmp_path / "curve.csv"
    curve = LearningCurve(path, resume=False)
    for steps, source, lam in ((32, "train", 0.5), (32, "eval", ""), (64, "train", 0.7)):
        curve.append({"source": source, "timesteps": steps, "lagrange_lambda": lam})
    curve.append({"source": "train", "timesteps": 96, "lagrange_lambda": "nan"})
    reread = LearningCurve(path, resume=True)
    assert [r["timesteps"] for r in reread.rows] == ["32", "32", "64", "96"]
    assert reread.last_lambda() == 0.7  # the newest finite training value
    reread.drop_after(32)
    assert [r["timesteps"] for r in reread.rows] == ["32", "32"]
    assert reread.last_lambda() == 0.5
    reread.drop_after(-1)
    assert len(reread.rows) == 2
    assert LearningCurve(path, resume=False).rows == []
    assert LearningCurve(tmp_path / "missing.csv", resume=True).rows == []
