"""SB3 on the native vector env: the ``VecEnv`` adapter (agents.sb3.vector) and training on it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecEnv

from agents.constrained import LagrangianCostWrapper
from agents.sb3.config import AgentTrainConfig
from agents.sb3.training import make_eval_env, make_train_env
from agents.sb3.vector import NativeVecEnv, make_native_vec_env, unbatch_info
from fbg_env.envs.ureteroscope_vector import FBGUreteroscopeVectorEnv

ID = "FBGUreteroscope-v0"
EPISODE = 5


@pytest.fixture()
def vec():
    env = make_native_vec_env(2, 3, {"estimator": "oracle", "max_episode_steps": EPISODE})
    yield env
    env.close()


def test_adapter_follows_sb3_vec_env_conventions(vec: NativeVecEnv) -> None:
    assert isinstance(vec, VecEnv) and vec.num_envs == 2
    obs = vec.reset()
    assert obs.shape == (2, 31) and obs.dtype == np.float32
    singles = [gym.make(ID, estimator="oracle", max_episode_steps=EPISODE) for _ in range(2)]
    np.testing.assert_array_equal(obs, [s.reset(seed=3 + i)[0] for i, s in enumerate(singles)])
    actions = np.tile([0.8, 0.1, -0.3], (2, 1))
    returns = np.zeros(2)
    for step in range(EPISODE):
        expected = [s.step(a) for s, a in zip(singles, actions, strict=True)]
        obs, rewards, dones, infos = vec.step(actions)
        assert rewards.dtype == np.float32 and dones.dtype == np.bool_ and len(infos) == 2
        returns += [e[1] for e in expected]
        np.testing.assert_allclose(rewards, [e[1] for e in expected], rtol=1e-6)
        if step < EPISODE - 1:
            assert not dones.any() and "terminal_observation" not in infos[0]
            assert infos[0]["cost"] == expected[0][4]["cost"]
    assert dones.all()
    for i, info in enumerate(infos):
        np.testing.assert_allclose(info["terminal_observation"], expected[i][0], atol=1e-6)
        assert info["TimeLimit.truncated"] is True
        assert info["episode"]["l"] == EPISODE
        assert info["episode"]["r"] == pytest.approx(returns[i], abs=1e-5)
        assert "is_success" in info  # the ended step's info, not the reset's
        np.testing.assert_allclose(obs[i], singles[i].reset()[0], atol=1e-6)  # the next episode
    assert "is_success" not in vec.reset_infos[0]  # the reset info of the new episode
    # VecEnv basics: attributes and methods of the sub-envs, wrappers, NaN checks.
    assert vec.get_attr("control_period_s") == [0.05, 0.05]
    vec.set_attr("control_period_s", 0.05, indices=[1])
    assert len(vec.env_method("anatomy_candidates", indices=0)) == 1
    assert vec.env_is_wrapped(Monitor) == [True, True]  # the adapter records the episodes
    assert vec.env_is_wrapped(LagrangianCostWrapper) == [False, False]
    checked = VecCheckNan(vec, raise_exception=True)
    checked.reset()
    checked.step(np.zeros((2, 3), dtype=np.float32))


def test_lagrangian_penalty_matches_the_single_env_wrapper() -> None:
    settings = {"cost_limit": 0.1, "lambda_init": 0.3, "lambda_lr": 0.5}
    # A low force limit, so that steps cost and the multiplier moves.
    kwargs = {"estimator": "oracle", "max_episode_steps": 15, "force_limit_n": 0.005}
    vec = make_native_vec_env(1, 9, kwargs, lagrangian=settings)
    single = LagrangianCostWrapper(gym.make(ID, **kwargs), **settings)
    costs = 0.0
    vec.reset()
    single.reset(seed=9)
    rng = np.random.default_rng(0)
    for _ in range(45):
        action = rng.uniform(-1.0, 1.0, 3)
        action[0], action[2] = 1.0, 1.0  # insert and bend: into the wall
        _, reward, terminated, truncated, info = single.step(action)
        costs += info["cost"]
        _, rewards, _, infos = vec.step(action[None, :])
        assert rewards[0] == pytest.approx(reward, rel=1e-6)
        for key in ("reward_unpenalised", "lagrange_lambda", "cost_rate_running"):
            assert infos[0][key] == pytest.approx(info[key])
        if terminated or truncated:
            single.reset()
    assert costs > 0 and single.lagrange_lambda != settings["lambda_init"]
    assert vec.lagrange_lambdas == [pytest.approx(single.lagrange_lambda)]
    vec.close()


def test_unbatch_info_reads_the_masks() -> None:
    info = {
        "a": np.array([1.0, 0.0]),
        "_a": np.array([True, False]),
        "terms": {"x": np.array([0, 2]), "_x": np.array([False, True])},
        "_terms": np.array([True, True]),
    }
    assert unbatch_info(info, 2) == [{"a": 1.0, "terms": {}}, {"terms": {"x": 2}}]


def _same_values(a, b) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, dict):
            _same_values(value, b[key])
        elif isinstance(value, list):  # the contacts
            assert len(value) == len(b[key])
            for x, y in zip(value, b[key], strict=True):
                _same_values(x, y)
        else:
            np.testing.assert_array_equal(value, b[key], err_msg=key)


@pytest.mark.parametrize("mode", ["SameStep", "NextStep"])
def test_sub_env_infos_are_the_vector_info_unbatched(mode: str) -> None:
    """The per-env dicts the adapter takes from the in-process env hold what unbatching the
    vector info gives, through episode ends (the ended episode's in ``final_info``)."""
    venv = gym.make_vec(
        ID, num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode=mode,
        estimator="oracle", max_episode_steps=3,
    )  # fmt: skip
    _, info = venv.reset(seed=1)
    for i, expected in enumerate(unbatch_info(info, 3)):
        _same_values(venv.sub_env_infos[i], expected)
    ended = 0
    for _ in range(7):
        *_, info = venv.step(np.tile([0.6, 0.2, 0.4], (3, 1)))
        for i, expected in enumerate(unbatch_info(info, 3)):
            _same_values(venv.sub_env_infos[i], expected)
        if "final_info" in info:
            finals = unbatch_info(info["final_info"], 3)
            for i in range(3):
                if info["_final_info"][i]:
                    ended += 1
                    _same_values(venv.final_sub_env_infos[i], finals[i])
                else:
                    assert venv.final_sub_env_infos[i] is None
    assert ended == (6 if mode == "SameStep" else 0)
    venv.close()


def test_adapter_needs_same_step_autoreset() -> None:
    with pytest.raises(ValueError, match="SAME_STEP"):
        NativeVecEnv(FBGUreteroscopeVectorEnv(num_envs=1))


def test_train_env_is_native_by_default_and_ppo_learns_on_it() -> None:
    torch.set_num_threads(1)
    config = AgentTrainConfig(estimator="oracle", n_envs=2, n_steps=64, batch_size=64,
                              max_episode_steps=40, cost_penalty=0.5)  # fmt: skip
    env = make_train_env(config)
    assert isinstance(env, NativeVecEnv) and env.duals is not None
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[]))  # no /tmp/SB3-<time> folder
    model.learn(256)
    assert model.num_timesteps >= 256
    env.close()
    evaluation = make_eval_env(config)  # of the training env's kind, so SB3 does not warn
    assert isinstance(evaluation, NativeVecEnv) and evaluation.duals is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rewards, lengths = evaluate_policy(model, evaluation, n_eval_episodes=1,
                                           return_episode_rewards=True)  # fmt: skip
    assert len(lengths) == 1 and 1 <= lengths[0] <= 40 and np.isfinite(rewards[0])
    evaluation.close()
    dummy = make_train_env(AgentTrainConfig(estimator="oracle", n_envs=1, vec_env="dummy"))
    assert isinstance(dummy, DummyVecEnv)
    dummy.close()
    with pytest.raises(ValueError, match="vec_env"):
        AgentTrainConfig(vec_env="threads").validate()
    with pytest.raises(ValueError, match=r"env_workers must be in \[1, n_envs=2\]"):
        AgentTrainConfig(n_envs=2, env_workers=3).validate()
    with pytest.raises(ValueError, match="needs vec_env='native'"):
        AgentTrainConfig(n_envs=2, env_workers=2, vec_env="subproc").validate()


def test_adapter_over_worker_processes_reads_and_sets_sub_env_attributes() -> None:
    """The SB3 adapter on the sharded env: get_attr / set_attr / env_method / env_is_wrapped
    reach the sub-envs in their workers, and a step's infos carry the episode records."""
    env = make_native_vec_env(2, 0, {"estimator": "oracle", "max_episode_steps": 3}, num_workers=2)
    obs = env.reset()
    assert obs.shape == (2, 31)
    assert env.get_attr("estimator_name", indices=[1]) == ["oracle"]
    env.set_attr("custom", 4, indices=[0])
    assert env.env_method("__getattribute__", "custom", indices=0) == [4]
    assert env.env_is_wrapped(Monitor) == [True, True]
    episodes = 0
    for _ in range(3):
        _, _, dones, infos = env.step(np.zeros((2, 3)))
        episodes += sum("episode" in info for info in infos)
    assert dones.all() and episodes == 2
    env.close()
