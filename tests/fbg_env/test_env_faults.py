"""The env's physics-fault contract and the simulator's refined-substep retry, at the env level.

Faults and unsettled chains are forced by monkeypatching (no contact physics is involved), so
these tests hold whatever the contact model computes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fbg_env.envs.ureteroscope_v0 import FBGUreteroscopeEnv
from fbg_env.sim.simulator import ScopeSimulator

ZERO_TERMS = {"progress": 0.0, "force_penalty": 0.0, "success": 0.0, "time": 0.0}
FORWARD = np.array([1.0, 0.0, 0.0], dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    environment = FBGUreteroscopeEnv(estimator="oracle")
    yield environment
    environment.close()


def faulting_step(sim: ScopeSimulator):
    original = sim.step

    def step(target, duration_s):
        state = original(target, duration_s)
        sim.physics_fault = True
        return state

    return step


def assert_fault_contract(env, last_obs: np.ndarray) -> None:
    obs, reward, terminated, truncated, info = env.step(FORWARD)
    np.testing.assert_array_equal(obs, last_obs)  # the last good observation, never NaN
    assert (reward, terminated, truncated) == (0.0, False, True)
    assert info["physics_fault"] is True and info["is_success"] is False
    assert info["reward_terms"] == ZERO_TERMS and info["cost"] == 0.0
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(FORWARD)


def test_a_physics_fault_truncates_with_the_last_good_observation(env, monkeypatch) -> None:
    env.reset(seed=0)
    for _ in range(3):
        last_obs, *_ = env.step(FORWARD)
    monkeypatch.setattr(env.sim, "step", faulting_step(env.sim))
    assert_fault_contract(env, last_obs.copy())
    monkeypatch.undo()
    # reset recovers: stepping works again and reports no fault
    obs, info = env.reset(seed=1)
    assert info["physics_fault"] is False and np.all(np.isfinite(obs))
    _, _, _, truncated, info = env.step(FORWARD)
    assert not truncated and info["physics_fault"] is False


def test_a_fault_on_the_first_step_returns_the_reset_observation(env, monkeypatch) -> None:
    first, _ = env.reset(seed=2)
    monkeypatch.setattr(env.sim, "step", faulting_step(env.sim))
    assert_fault_contract(env, first.copy())


def test_a_non_finite_ground_truth_is_a_fault_too(env, monkeypatch) -> None:
    env.reset(seed=3)
    last_obs, *_ = env.step(FORWARD)
    original = env.sim.ground_truth

    def broken():
        truth = original()
        return dataclasses.replace(truth, tip_position_world_mm=np.full(3, np.nan))

    monkeypatch.setattr(env.sim, "ground_truth", broken)
    assert_fault_contract(env, last_obs.copy())


def test_step_before_the_first_reset_is_refused() -> None:
    environment = FBGUreteroscopeEnv(estimator="raw")
    try:
        with pytest.raises(RuntimeError, match="reset"):
            environment.step(FORWARD)
    finally:
        environment.close()


def test_an_unsettled_step_is_redone_with_refined_substeps(env, monkeypatch) -> None:
    """Unsettled at the default substep, settled at the refined one: every control step is redone
    once, still covers the whole control period and reaches the rate-limited actuation."""
    sim = env.sim
    default_h = sim.config.physics_timestep_s
    monkeypatch.setattr(
        ScopeSimulator, "_unsettled", lambda self: self.client.timestep_s >= default_h
    )
    env.reset(seed=4)
    refined, start_time = sim.refined_steps, sim.time_s
    start = sim.actuators.insertion_mm
    steps = 3
    for _ in range(steps):
        obs, _, _, truncated, info = env.step(FORWARD)
        assert np.all(np.isfinite(obs)) and not truncated and not info["physics_fault"]
    assert sim.refined_steps - refined == steps
    assert sim.time_s - start_time == pytest.approx(steps * env.control_period_s, rel=1e-9)
    speed = sim.config.max_insertion_speed_mm_s
    assert sim.actuators.insertion_mm - start == pytest.approx(
        steps * speed * env.control_period_s, rel=1e-9
    )
    assert sim.client.timestep_s == default_h  # the default substep is restored


def test_settled_steps_are_not_redone(env) -> None:
    env.reset(seed=5)
    refined = env.sim.refined_steps
    for _ in range(3):
        env.step(np.zeros(3, dtype=np.float32))
    assert env.sim.refined_steps == refined


def test_a_step_that_never_settles_covers_the_period_or_reports_a_fault(env, monkeypatch) -> None:
    monkeypatch.setattr(ScopeSimulator, "_unsettled", lambda self: True)
    env.reset(seed=6)
    start = env.sim.time_s
    _, _, _, truncated, info = env.step(FORWARD)
    covered = env.sim.time_s - start == pytest.approx(env.control_period_s, rel=1e-9)
    assert covered or (truncated and info["physics_fault"])
