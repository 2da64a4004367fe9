"""The shipped policies: they load, act in their own estimator's env, and join the ablation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.ablation import build_cells, main_ablate, run_ablation
from agents.pretrained import pretrained_policies, resolve_policy
from agents.rollout import deterministic, env_estimator_choices, load_policy
from fbg_env.estimation.registry import RAW


def test_the_learned_and_the_raw_policy_ship() -> None:
    shipped = pretrained_policies()
    estimators = {p.estimator for p in shipped.values()}
    assert RAW in estimators and len(estimators - {RAW}) >= 1
    for policy in shipped.values():
        assert policy.estimator in env_estimator_choices()
        assert policy.algo in ("ppo", "sac") and policy.timesteps > 0
        assert policy.command.startswith("fbg train-agent")


@pytest.mark.parametrize("name", sorted(pretrained_policies()))
def test_each_shipped_policy_acts_in_its_estimators_env(name: str) -> None:
    policy = pretrained_policies()[name]
    model = load_policy(policy.path)
    env = gym.make("fbg_env:FBGUreteroscope-v0", estimator=policy.estimator)
    try:
        assert model.observation_space.shape == env.observation_space.shape
        obs, _ = env.reset(seed=0)
        act = deterministic(model)
        for _ in range(3):
            action = act(obs)
            assert env.action_space.contains(action.astype(np.float32))
            obs, *_ = env.step(action)
    finally:
        env.close()


def test_resolve_policy_takes_names_and_paths(tmp_path: Path) -> None:
    for name, policy in pretrained_policies().items():
        assert resolve_policy(name) == policy.path
    file = tmp_path / "mine.zip"
    file.write_bytes(b"")
    assert resolve_policy(str(file)) == file
    with pytest.raises(ValueError, match="neither a file nor a shipped policy"):
        resolve_policy("no_such_policy")


def test_pinned_policies_run_only_under_their_estimator() -> None:
    cells = build_cells(
        ["oracle", "model"], ["scripted"], [0, 1], pinned=[("p.zip", "conv1d"), ("q.zip", RAW)]
    )
    pairs = [(c.controller, c.estimator) for c in cells]
    assert pairs.count(("p.zip", "conv1d")) == 2 and pairs.count(("q.zip", RAW)) == 2
    assert not any(c == "p.zip" and e != "conv1d" for c, e in pairs)
    assert len(cells) == 2 * 2 + 2 * 2


def test_the_default_sweep_includes_the_shipped_policies(tmp_path: Path, capsys) -> None:
    args = ["--quick", "--estimators", "oracle", "--episodes", "1", "--max-steps", "3"]
    assert main_ablate([*args, "--no-progress", "--out", str(tmp_path / "a")]) == 0
    table = capsys.readouterr().out
    for name, policy in pretrained_policies().items():
        assert f"| policy:{name} | {policy.estimator} |" in table
    assert main_ablate([*args, "--no-shipped-policies", "--out", str(tmp_path / "b")]) == 0
    assert "policy:" not in capsys.readouterr().out
    with pytest.raises(ValueError, match="does not exist"):
        run_ablation(["oracle"], pinned=[("missing.zip", "oracle")], out_dir=tmp_path / "c")
