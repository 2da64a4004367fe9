"""agents.rollout: the one episode loop, the env id, policy loading and argument checks."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.rollout import (
    ENV_ID,
    base_env,
    env_estimator_choices,
    load_policy,
    make_env,
    run_episode,
)
from fbg_env.envs.ureteroscope_v0 import FBGUreteroscopeEnv


def test_env_choices_start_with_raw() -> None:
    choices = env_estimator_choices()
    assert choices[0] == "raw" and "oracle" in choices


def test_run_episode_records_and_labels() -> None:
    env = make_env(estimator="oracle", max_episode_steps=4)
    try:
        assert isinstance(base_env(env), FBGUreteroscopeEnv)
        calls: list[str] = []

        def label(obs: np.ndarray) -> np.ndarray:
            calls.append("label")
            return np.zeros(3, dtype=np.float32)

        episode = run_episode(
            env,
            None,
            seed=3,
            label=label,
            record=True,
            track_estimates=True,
            on_reset=lambda: calls.append("reset"),
        )
        assert calls[0] == "reset" and calls.count("label") == episode.steps == 4
        assert len(episode.observations) == len(episode.labels) == len(episode.costs) == 4
        assert len(episode.tip_errors_mm) == 4 and episode.total_reward == sum(episode.rewards)
        again = run_episode(env, lambda obs: np.zeros(3, dtype=np.float32), seed=3, max_steps=2)
        assert again.steps == 2 and again.rewards == episode.rewards[:2]
    finally:
        env.close()


def test_bad_arguments_fail_clearly(tmp_path: Path) -> None:
    env = make_env(estimator="oracle")
    try:
        with pytest.raises(ValueError, match="needs act or label"):
            run_episode(env, None, seed=0)
        with pytest.raises(TypeError, match="seed must be an int"):
            run_episode(env, lambda obs: np.zeros(3), seed=1.5)
    finally:
        env.close()
    with pytest.raises(TypeError, match="expected an FBGUreteroscope env"):
        base_env(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match=r"str or os\.PathLike"):
        load_policy(3)
    with pytest.raises(ValueError, match="as PPO or SAC"):
        load_policy(tmp_path / "none.zip")
    assert ENV_ID == "fbg_env:FBGUreteroscope-v0"
