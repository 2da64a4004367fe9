"""The scripted force-aware controller on synthetic observation vectors (no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.scripted import ControllerConfig, ForceAwareController
from fbg_env.envs.observation import ObservationType, make_observation
from fbg_env.sim.scope_config import ScopeConfig

SCOPE = ScopeConfig()


def _observer(kind: str = "estimate") -> ObservationType:
    return make_observation(kind, 40, SCOPE)


def _obs(
    builder: ObservationType,
    tip_mm=(0.0, 0.0, 120.0),
    direction=(0.0, 0.0, 1.0),
    force_n: float = 0.0,
    contact: float = 0.0,
    target_rel_mm=(20.0, 0.0, 10.0),
    insertion_mm: float = 20.0,
    roll_rad: float = 0.0,
    bend_rad: float = 0.5,
) -> np.ndarray:
    s = builder.slices()
    v = np.zeros(builder.size)
    v[s["tip_position"]] = np.asarray(tip_mm) / SCOPE.tube_length_mm
    v[s["tip_direction"]] = direction
    v[s["force"]] = force_n / builder.scales.force_scale_n
    v[s["contact"]] = contact
    v[s["target_relative"]] = np.asarray(target_rel_mm) / builder.scales.target_scale_mm
    v[s["actuators"]] = builder.actuator_block(insertion_mm, roll_rad, bend_rad)
    return v.astype(np.float32)


def test_actions_in_range_and_deterministic() -> None:
    builder = _observer()
    rng = np.random.default_rng(0)
    a, b = ForceAwareController(builder), ForceAwareController(builder)
    for _ in range(200):
        obs = rng.uniform(builder.space.low, builder.space.high).astype(np.float32)
        act = a(obs)
        assert act.shape == (3,) and act.dtype == np.float32
        assert np.all(act >= -1.0) and np.all(act <= 1.0)
        np.testing.assert_array_equal(act, b(obs))


def test_steers_toward_the_target() -> None:
    builder = _observer()
    c = ForceAwareController(builder)
    # target on +x, ahead: insert, no roll, bend toward +x
    act = c(_obs(builder, target_rel_mm=(15.0, 0.0, 30.0), bend_rad=0.0, insertion_mm=0.0))
    assert act[0] > 0 and abs(act[1]) < 0.05 and act[2] > 0
    # target on +y: roll positive (the target's azimuth decreases with roll)
    c.reset()
    act = c(_obs(builder, target_rel_mm=(5.0, 15.0, 30.0), bend_rad=0.0))
    assert act[1] > 0.5


def test_backs_off_near_the_force_limit() -> None:
    builder = _observer()
    config = ControllerConfig(force_limit_n=0.5)
    c = ForceAwareController(builder, config)
    kwargs = {"target_rel_mm": (25.0, 0.0, 10.0), "bend_rad": 0.3, "insertion_mm": 30.0}
    free = c(_obs(builder, force_n=0.0, **kwargs))
    c.reset()
    near = c(_obs(builder, force_n=0.6 * 0.5 + 0.1 * 0.5, contact=1.0, **kwargs))
    c.reset()
    full = c(_obs(builder, force_n=0.95 * 0.5, contact=1.0, **kwargs))
    assert free[0] > 0 and free[2] > 0  # advancing and bending in free space
    assert near[0] < free[0] and near[2] < free[2]  # partially backing off
    assert full[0] == pytest.approx(-config.retreat_speed) and full[2] < 0  # full retreat
    # a negative bend relaxes toward straight with a positive bend rate
    c.reset()
    neg = c(
        _obs(
            builder,
            force_n=0.5,
            contact=1.0,
            target_rel_mm=(-20.0, 0.0, 30.0),
            bend_rad=-1.0,
            roll_rad=0.0,
        )
    )
    assert neg[2] > 0 and neg[0] < 0


def test_contact_flag_without_force() -> None:
    builder = _observer()
    c = ForceAwareController(builder, ControllerConfig(contact_force_fraction=1.0))
    act = c(_obs(builder, force_n=0.0, contact=1.0, bend_rad=1.0))
    assert act[0] < 0 and act[2] < 0


def test_rejects_raw_and_bad_observations() -> None:
    with pytest.raises(ValueError, match="raw strains"):
        ForceAwareController(_observer("raw"))
    c = ForceAwareController(_observer())
    with pytest.raises(ValueError, match="shape"):
        c(np.zeros(5))
    bad = np.zeros(_observer().size)
    bad[0] = math.nan
    with pytest.raises(ValueError, match="finite"):
        c(bad)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="backoff_start"):
        ControllerConfig(backoff_start=0.9, backoff_full=0.6)
    with pytest.raises(ValueError, match="force_limit_n"):
        ControllerConfig(force_limit_n=0.0)
    with pytest.raises(ValueError, match="ramp_floor"):
        ControllerConfig(ramp_floor=2.0)
