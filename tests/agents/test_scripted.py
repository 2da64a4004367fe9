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


# ---------------------------------------------------------------- the law, term by term
from agents.scripted import _PEAK_BEND_RAD  # noqa: E402


def _reach(t: float) -> float:
    return SCOPE.bending_length_mm * (1.0 - math.cos(t)) / t


def test_arc_model_is_the_constant_curvature_closed_form() -> None:
    c = ForceAwareController(_observer())
    length = SCOPE.bending_length_mm
    for t in (0.3, 1.0, 2.0, 3.5):
        lateral, axial = c._arc_tip(t, 80.0)
        assert lateral == pytest.approx(_reach(t), rel=1e-12)
        assert axial == pytest.approx(80.0 + length * math.sin(t) / t, rel=1e-12)
    assert c._arc_tip(0.0, 80.0) == (0.0, 80.0 + length)
    # the reach peaks at _PEAK_BEND_RAD (t sin t = 1 - cos t)
    peak = _PEAK_BEND_RAD
    assert peak * math.sin(peak) == pytest.approx(1.0 - math.cos(peak), abs=1e-12)
    assert _reach(peak) > max(_reach(peak - 1e-3), _reach(peak + 1e-3))


def test_reach_is_solved_on_both_branches_and_clamped_beyond_them() -> None:
    c = ForceAwareController(_observer())
    top = SCOPE.max_bend_rad
    for lateral in (12.0, 20.0, 28.0):
        forward = c._solve_reach(lateral, 1e-6, _PEAK_BEND_RAD)
        back = c._solve_reach(lateral, _PEAK_BEND_RAD, top)
        assert forward < _PEAK_BEND_RAD < back
        assert _reach(forward) == pytest.approx(lateral, abs=1e-9)
        assert _reach(back) == pytest.approx(lateral, abs=1e-9)
    # 5 mm is below the retroflexed branch's least reach (at the bend limit): its nearer end
    assert _reach(top) > 5.0
    assert c._solve_reach(5.0, _PEAK_BEND_RAD, top) == top
    assert c._solve_reach(100.0, 1e-6, _PEAK_BEND_RAD) == _PEAK_BEND_RAD


def test_inverse_prefers_the_branch_that_inserts_more_when_it_fits() -> None:
    c = ForceAwareController(_observer())
    length = SCOPE.bending_length_mm
    forward = c._solve_reach(20.0, 1e-6, _PEAK_BEND_RAD)
    back = c._solve_reach(20.0, _PEAK_BEND_RAD, SCOPE.max_bend_rad)
    need = {t: 50.0 - length * math.sin(t) / t for t in (forward, back)}
    assert need[back] > need[forward] > 0.0
    for remaining, expected in ((100.0, back), (need[back] - 0.1, forward), (0.0, forward)):
        bend, insert = c._inverse(20.0, 50.0, remaining)
        assert bend == pytest.approx(expected, abs=1e-12) and insert == pytest.approx(
            need[expected]
        )
    bend, insert = c._inverse(35.0, 30.0, 100.0)  # beyond the arc's reach: its peak
    assert bend == _PEAK_BEND_RAD
    assert insert == pytest.approx(30.0 - length * math.sin(_PEAK_BEND_RAD) / _PEAK_BEND_RAD)


def test_back_off_blends_linearly_into_a_full_retreat() -> None:
    """Below ``backoff_start`` the steering command, at or above ``backoff_full`` exactly the
    retreat (insertion ``-retreat_speed``, the bend relaxed toward straight), in between the
    linear blend; a flagged contact without force counts as ``contact_force_fraction``."""
    builder = _observer()
    config = ControllerConfig(force_limit_n=0.5, retreat_speed=0.5)
    kwargs = {"target_rel_mm": (25.0, 0.0, 10.0), "bend_rad": 0.3, "insertion_mm": 30.0}

    def act(force: float, contact: float = 1.0, c: ControllerConfig = config) -> np.ndarray:
        return ForceAwareController(builder, c)(
            _obs(builder, force_n=force, contact=contact, **kwargs)
        )

    steer = act(0.0, contact=0.0)
    assert np.array_equal(act(0.29), steer)  # 0.58 of the limit: below the start
    np.testing.assert_array_equal(act(0.46), np.float32([-0.5, 0.0, -1.0]))
    half = 0.5 * steer.astype(np.float64) + 0.5 * np.array([-0.5, 0.0, -1.0])
    np.testing.assert_allclose(act(0.375), half, atol=1e-4)  # 0.75: halfway (force quantised)
    straight = {**kwargs, "bend_rad": 0.0}
    c = ForceAwareController(builder, config)
    np.testing.assert_array_equal(c(_obs(builder, force_n=0.5, **straight))[[0, 2]], [-0.5, 0.0])
    flagged = ControllerConfig(force_limit_n=0.5, contact_force_fraction=0.95, retreat_speed=0.5)
    np.testing.assert_array_equal(act(0.0, 1.0, flagged), np.float32([-0.5, 0.0, -1.0]))
    assert np.array_equal(act(0.0, 0.0, flagged), steer)  # no flag: nothing assumed


def test_roll_puts_the_target_on_the_nearer_bending_side_and_keeps_it_once_bent() -> None:
    builder = _observer()
    gain = ControllerConfig().roll_gain_per_rad

    def target(azimuth: float, lateral: float = 15.0) -> tuple[float, float, float]:
        return (lateral * math.cos(azimuth), lateral * math.sin(azimuth), 30.0)

    def roll(c: ForceAwareController, azimuth: float, bend: float, **kw) -> float:
        return float(c(_obs(builder, target_rel_mm=target(azimuth, **kw), bend_rad=bend))[1])

    fresh = ForceAwareController(builder)
    assert roll(fresh, 0.2, 0.0) == pytest.approx(gain * 0.2, abs=2e-3)  # +x side
    fresh.reset()
    assert roll(fresh, math.pi - 0.2, 0.0) == pytest.approx(-gain * 0.2, abs=2e-3)  # -x side
    fresh.reset()
    assert roll(fresh, 1.0, 0.0, lateral=0.5) == 0.0  # on the axis: no roll
    held = ForceAwareController(builder)
    roll(held, 0.2, 1.0)  # bent past side_lock_bend_rad toward +x
    assert roll(held, math.pi - 0.2, 1.0) == 1.0  # keeps +x: rolls the long way, saturated
    held.reset()
    assert roll(held, math.pi - 0.2, 1.0) == pytest.approx(-gain * 0.2, abs=2e-3)
    # at the end of the roll range the short way is blocked: it rolls the other way round
    blocked = ForceAwareController(builder)
    obs = _obs(builder, target_rel_mm=target(0.3), bend_rad=0.0, roll_rad=SCOPE.roll_range_rad[1])
    assert blocked(obs)[1] == -1.0


def test_a_large_roll_error_holds_the_bend_and_the_insertion() -> None:
    builder = _observer()
    c = ForceAwareController(builder)
    act = c(_obs(builder, target_rel_mm=(5.0, 15.0, 30.0), bend_rad=0.2, insertion_mm=10.0))
    assert act[0] <= 0.0 and act[2] == 0.0  # roll error 1.25 rad > roll_hold_rad
    aligned = ForceAwareController(builder)(
        _obs(builder, target_rel_mm=(15.8, 0.0, 30.0), bend_rad=0.2, insertion_mm=10.0)
    )
    assert aligned[0] > 0.0 and aligned[2] > 0.0


def test_bend_command_is_the_arc_bend_ramped_by_insertion_progress() -> None:
    """Steps 2-3 of the law with small gains (no saturation), the target on the +x side (no
    roll): the bend rate is ``gain * (bend_goal * ramp - bend)`` and the insertion rate
    ``gain * insert_mm``, where (bend_goal, insert_mm) is the arc inverse of the target with the
    arc model's tip error fed back, and ``ramp = floor + (1 - floor) * progress ** exponent``
    with the progress of the insertion from ``low + ramp_start_mm`` to where the goal needs it."""
    builder = _observer()
    config = ControllerConfig(
        bend_gain_per_rad=0.01, insertion_gain_per_mm=0.001, ramp_floor=0.2, ramp_exponent=2.0,
        ramp_start_mm=5.0, insertion_margin_mm=2.0, model_feedback=0.5,
    )  # fmt: skip
    low, high = SCOPE.insertion_range_mm
    arc_start = SCOPE.tube_length_mm - SCOPE.bending_length_mm
    checked = 0
    for insertion, bend, tip in (
        (0.0, 0.1, (1.0, 0.0, 119.0)),  # before the ramp starts: the floor
        (12.0, 0.4, (6.0, 0.0, 117.0)),
        (30.0, 1.2, (20.0, 0.0, 110.0)),
        (50.0, -0.2, (-2.0, 0.0, 119.5)),  # bent away from the target's side
    ):
        c = ForceAwareController(builder, config)
        tip = np.asarray(tip)
        obs = _obs(builder, tip_mm=tip, target_rel_mm=(18.0, 0.0, 25.0) - tip + [0, 0, 120.0],
                   insertion_mm=insertion, bend_rad=bend)  # fmt: skip
        seen = builder.decode(obs.astype(np.float64))
        target, est = seen.target_base_mm, seen.tip_mm
        lateral = math.hypot(target[0], target[1])
        model_lat, model_ax = c._arc_tip(abs(seen.bend_rad), arc_start)
        model_lat = -model_lat if seen.bend_rad < 0 else model_lat
        goal_lat = max(0.0, lateral - 0.5 * (est[0] - model_lat))
        goal_ax = target[2] - 0.5 * (est[2] - model_ax)
        remaining = max(0.0, high - seen.insertion_mm - 2.0)
        bend_goal, insert_mm = c._inverse(goal_lat, goal_ax - arc_start, remaining)
        total = seen.insertion_mm + insert_mm - (low + 5.0)
        progress = 1.0 if total <= 1e-6 else (seen.insertion_mm - low - 5.0) / total
        ramp = 0.2 + 0.8 * min(1.0, max(0.0, progress)) ** 2.0
        action = c(obs)
        assert action[2] == pytest.approx(0.01 * (bend_goal * ramp - seen.bend_rad), abs=1e-6)
        assert action[0] == pytest.approx(0.001 * insert_mm, abs=1e-6)
        assert abs(action[1]) < 1e-6
        checked += 0.0 < progress < 1.0
    assert checked >= 2  # the ramp's middle, not only its ends


def test_for_env_takes_the_tasks_force_limit_and_errors_name_what_was_expected() -> None:
    import gymnasium as gym

    import fbg_env  # noqa: F401  (registers the id)
    from fbg_env.envs.task import TaskConfig

    env = gym.make(
        "FBGUreteroscope-v0", estimator="oracle", task_config=TaskConfig(force_limit_n=0.3)
    )
    try:
        c = ForceAwareController.for_env(env)
        assert c.config.force_limit_n == 0.3 and c.observer is env.unwrapped.observer
        mine = ControllerConfig(backoff_start=0.5)
        assert ForceAwareController.for_env(env, mine).config is mine
    finally:
        env.close()
    with pytest.raises(TypeError, match=r"^observer must be an ObservationType, got str$"):
        ForceAwareController("estimate")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"^config must be a ControllerConfig, got dict$"):
        ForceAwareController(_observer(), {})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^ControllerConfig\.force_limit_n must be > 0$"):
        ControllerConfig(force_limit_n=0.0)
    with pytest.raises(ValueError, match=r"^ControllerConfig: backoff_start must be below"):
        ControllerConfig(backoff_start=0.7, backoff_full=0.7)
    for bad in (-1.0, math.inf, "1"):
        with pytest.raises(ValueError, match=r"^ControllerConfig\.roll_gain_per_rad must be fin"):
            ControllerConfig(roll_gain_per_rad=bad)  # type: ignore[arg-type]
