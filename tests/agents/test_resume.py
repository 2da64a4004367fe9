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

import agents.sb3.training as training
from agents.sb3.training import AgentTrainConfig, LearningCurve, latest_checkpoint, train_agent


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


LAMBDAS: list[float | None] = []  # lambda_init of every training env built


@pytest.fixture(autouse=True)
def stand_in(monkeypatch):
    seeds: list[int] = []

    def train_env(config, lambda_init=None, seed_offset=0):
        seeds.append(seed_offset)
        LAMBDAS.append(lambda_init)
        return _stand_in_env(config, lambda_init, seed_offset)

    LAMBDAS.clear()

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
    assert (tmp_path / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_a_finished_run_returns_without_training(tmp_path: Path, stand_in) -> None:
    import torch

    torch.set_num_threads(2)
    path = train_agent(config(32), tmp_path, progress=False)
    assert torch.get_num_threads() == 1  # a run is single-threaded (README)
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
    with pytest.raises(
        ValueError, match=r"cannot load .*: corrupt or not a ppo model \(ValueError: "
    ):
        train_agent(config(64), tmp_path, progress=False)


def test_resuming_another_algorithm_or_network_is_refused(tmp_path: Path) -> None:
    train_agent(config(32), tmp_path, progress=False)
    (tmp_path / "model.zip").unlink()
    with pytest.raises(ValueError, match=r"net_arch=\[8\], not \[4\]: pass resume=False"):
        train_agent(config(64, net_arch=[4]), tmp_path, progress=False)


def test_resuming_another_observation_layout_is_refused(tmp_path: Path) -> None:
    """A force profile changes the observation's size: its checkpoint cannot go on without it."""
    train_agent(config(32, force_profile_bins=4), tmp_path, progress=False)
    (tmp_path / "model.zip").unlink()
    with pytest.raises(ValueError, match=r"force_profile_bins=4, not 0: pass resume=False"):
        train_agent(config(64), tmp_path, progress=False)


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
    assert reread.rows[1]["lagrange_lambda"] == "" and reread.rows[0]["episodes"] == ""
    reread.drop_after(32)
    assert [r["timesteps"] for r in reread.rows] == ["32", "32"]
    assert reread.last_lambda() == 0.5
    reread.drop_after(-1)
    assert len(reread.rows) == 2
    reread.drop_after(0)
    assert reread.rows == [] and reread.last_lambda() is None
    assert LearningCurve(path, resume=False).rows == []
    assert LearningCurve(tmp_path / "missing.csv", resume=True).rows == []


def test_resuming_another_algorithm_or_estimator_is_refused(tmp_path: Path) -> None:
    train_agent(config(32), tmp_path, progress=False)
    (tmp_path / "model.zip").unlink()
    with pytest.raises(ValueError, match=r"algo='ppo', not 'sac': pass resume=False"):
        train_agent(config(64, algo="sac"), tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"estimator='oracle', not 'model': pass resume=False"):
        train_agent(config(64, estimator="model"), tmp_path, progress=False)


def test_a_finished_shorter_run_continues_from_its_final_model(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    nested = tmp_path / "runs" / "a"  # folders are created
    train_agent(config(32, checkpoint_every=0, eval_every=0), nested, progress=False)
    first = weights(nested / "model.zip")
    train_agent(config(33, checkpoint_every=0, eval_every=0), nested, progress=False)
    # one more step asked: a whole 16-step rollout is trained on top of the final model
    assert PPO.load(nested / "model.zip", device="cpu").num_timesteps == 48
    assert LAMBDAS == [None, None]
    resumed = weights(nested / "model.zip")
    assert any(not torch.equal(first[k], resumed[k]) for k in first)


def test_the_lagrange_multiplier_resumes_from_the_curve(tmp_path: Path) -> None:
    train_agent(config(64), tmp_path, progress=False)
    (tmp_path / "checkpoints" / "agent_64_steps.zip").unlink()
    (tmp_path / "model.zip").unlink()
    curve = LearningCurve(tmp_path / "learning_curve.csv", resume=True)
    for row in curve.rows:
        row["lagrange_lambda"] = "0.7" if row["source"] == "train" else ""
    curve.append({"source": "eval", "timesteps": 40})
    train_agent(config(64), tmp_path, progress=False)
    assert LAMBDAS == [None, 0.7]  # the newest training row at or before the checkpoint


def test_resume_reports_itself_and_shows_progress(tmp_path: Path, capsys) -> None:
    train_agent(config(32), tmp_path, progress=False)
    (tmp_path / "model.zip").unlink()
    train_agent(config(48), tmp_path)  # progress on by default
    captured = capsys.readouterr()
    checkpoint = tmp_path / "checkpoints" / "agent_32_steps.zip"
    assert f"resuming from {checkpoint} at 32 timesteps" in captured.out
    assert "48/48" in captured.err  # the progress bar reached the total


def test_warm_start_gets_the_new_model_and_run_settings(tmp_path: Path, monkeypatch) -> None:
    calls = []
    monkeypatch.setattr(training, "_warm_start", lambda *args: calls.append(args))
    cfg = config(16, bc_episodes=1, checkpoint_every=0, eval_every=0)
    train_agent(cfg, tmp_path, progress=False)
    ((model, passed, out, progress),) = calls
    assert model.num_timesteps == 16 and passed is cfg and out == tmp_path and progress is False
    train_agent(config(32, checkpoint_every=0, eval_every=0), tmp_path / "b", progress=False)
    assert len(calls) == 1  # no warm start without bc_episodes


def test_sac_resume_loads_its_replay_buffer_and_ppo_never_does(tmp_path: Path, monkeypatch) -> None:
    from stable_baselines3 import SAC

    loaded = []
    original = SAC.load_replay_buffer
    monkeypatch.setattr(
        SAC,
        "load_replay_buffer",
        lambda self, path, **kw: (loaded.append(path), original(self, path, **kw)),
    )
    sac = config(32, algo="sac", learning_starts=8, buffer_size=200, eval_every=0)
    train_agent(sac, tmp_path / "sac", progress=False)
    (tmp_path / "sac" / "model.zip").unlink()
    train_agent(config(40, algo="sac", learning_starts=8, buffer_size=200, eval_every=0),
                tmp_path / "sac", progress=False)  # fmt: skip
    assert loaded == [tmp_path / "sac" / "checkpoints" / "agent_replay_buffer_32_steps.pkl"]
    # a stray buffer file in a PPO run is ignored
    train_agent(config(32), tmp_path / "ppo", progress=False)
    (tmp_path / "ppo" / "model.zip").unlink()
    (tmp_path / "ppo" / "checkpoints" / "agent_replay_buffer_32_steps.pkl").write_bytes(b"x")
    train_agent(config(48), tmp_path / "ppo", progress=False)
    assert len(loaded) == 1


def test_steps_of_a_checkpoint_name() -> None:
    assert training._steps(Path("agent_96_steps.zip")) == 96
    assert training._steps(Path("model.zip")) == 0


def test_output_folders_must_be_paths_named_in_the_error(tmp_path: Path) -> None:
    assert latest_checkpoint(tmp_path) is None  # no checkpoints folder yet
    assert latest_checkpoint(str(tmp_path)) is None
    for call in (lambda: latest_checkpoint(3), lambda: train_agent(AgentTrainConfig(), 3)):
        with pytest.raises(TypeError, match=r"out_dir must be a str or os\.PathLike, got int"):
            call()
    with pytest.raises(ValueError, match="out_dir must not be empty"):
        train_agent(AgentTrainConfig(), "")


def test_resume_restores_the_observation_statistics(tmp_path: Path, monkeypatch) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.rollout import OBS_NORMALIZATION_ATTR

    # The training env wrapped as make_train_env wraps it with --normalize-obs.
    def normalized(config, lambda_init=None, seed_offset=0):
        env = _stand_in_env(config, lambda_init, seed_offset)
        return VecNormalize(env, norm_obs=True, norm_reward=False, gamma=config.gamma)

    def frozen(config):
        env = _stand_in_env(config, None, 99)
        return VecNormalize(env, training=False, norm_obs=True, norm_reward=False)

    monkeypatch.setattr(training, "make_train_env", normalized)
    monkeypatch.setattr(training, "make_eval_env", frozen)
    train_agent(config(64, normalize_obs=True), tmp_path, progress=False)
    checkpoints = tmp_path / "checkpoints"
    (checkpoints / "agent_64_steps.zip").unlink()
    (tmp_path / "model.zip").unlink()
    train_agent(config(48, normalize_obs=True), tmp_path, progress=False)

    def statistics(path: Path) -> dict:
        return getattr(PPO.load(path, device="cpu"), OBS_NORMALIZATION_ATTR)

    at_checkpoint, final = (
        statistics(checkpoints / "agent_32_steps.zip"),
        statistics(tmp_path / "model.zip"),
    )
    # The resumed env went on from the checkpoint's statistics: 16 more steps (and its reset)
    # on top of them; statistics started afresh would have counted those alone.
    assert at_checkpoint["count"] > 17
    assert final["count"] == pytest.approx(at_checkpoint["count"] + 17, abs=1.0)
