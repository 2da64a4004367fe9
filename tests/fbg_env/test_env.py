"""FBGUreteroscope-v0 through the Gymnasium API."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fbg_env
from estimators.registry import available_estimators
from fbg_env.envs.task import TaskConfig
from fbg_env.envs.ureteroscope_v0 import FBGUreteroscopeEnv
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sim.scope_config import ScopeConfig

ESTIMATOR_CHOICES = [*available_estimators(), "raw"]


@pytest.fixture(scope="module")
def env():
    environment = gym.make("FBGUreteroscope-v0", estimator="oracle")
    yield environment
    environment.close()


def test_import_registers_ids_idempotently() -> None:
    assert "FBGUreteroscope-v0" in fbg_env.ENV_IDS
    fbg_env.register_envs()  # a second registration is a no-op, not a warning or error
    assert "FBGUreteroscope-v0" in gym.registry


@pytest.mark.parametrize("env_id", fbg_env.ENV_IDS)
@pytest.mark.parametrize("estimator", ESTIMATOR_CHOICES)
def test_gymnasium_check_env_passes_without_warnings(env_id: str, estimator: str) -> None:
    environment = gym.make(env_id, estimator=estimator)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The "human" mode needs a display (pybullet GUI): its render check is skipped here and
        # rgb_array rendering is checked below.
        check_env(environment.unwrapped, skip_render_check=True)
    environment.close()


def test_stable_baselines3_check_env_passes() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    environment = gym.make("FBGUreteroscope-v0", estimator="oracle")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(environment.unwrapped, warn=True)
    environment.close()


def test_rgb_array_render_is_an_image() -> None:
    environment = gym.make("FBGUreteroscope-v0", render_mode="rgb_array")
    environment.reset(seed=1)
    frame = environment.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 5.0
    environment.close()


def test_spaces_and_observation_bounds(env) -> None:
    obs, info = env.reset(seed=3)
    assert env.action_space.shape == (3,)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    assert env.observation_space.contains(obs)
    assert set(info) >= {"reward_terms", "cost", "tip_mm", "contacts", "target_mm"}


def _rollout(seed: int, steps: int, actions: np.ndarray):
    environment = gym.make("FBGUreteroscope-v0", estimator="oracle")
    record = []
    obs, info = environment.reset(seed=seed)
    record.append((obs, 0.0, info))
    for action in actions[:steps]:
        obs, reward, terminated, truncated, info = environment.step(action)
        record.append((obs, reward, info))
        if terminated or truncated:
            obs, info = environment.reset()
            record.append((obs, 0.0, info))
    environment.close()
    environment.close()  # closing twice is fine
    return record


def _assert_equal_info(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):
            _assert_equal_info(a[key], b[key])
        elif isinstance(a[key], list):
            assert len(a[key]) == len(b[key])
            for x, y in zip(a[key], b[key], strict=True):
                _assert_equal_info(x, y)
        else:
            np.testing.assert_array_equal(a[key], b[key])


def test_same_seed_and_actions_give_identical_trajectories() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(200, 3))
    first, second = _rollout(7, 200, actions), _rollout(7, 200, actions)
    assert len(first) == len(second)
    for (o1, r1, i1), (o2, r2, i2) in zip(first, second, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
        _assert_equal_info(i1, i2)


def _random_rollout_stays_finite(env, steps: int) -> None:
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=1)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 3))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert np.isfinite(info["contact_force_n"])
        if terminated or truncated:
            obs, _ = env.reset()


def test_random_rollout_of_300_steps_stays_finite(env) -> None:
    _random_rollout_stays_finite(env, 300)


@pytest.mark.expensive
def test_random_rollout_of_2000_steps_stays_finite(env) -> None:
    _random_rollout_stays_finite(env, 2000)


def test_scripted_advance_and_bend_touches_a_wall_and_costs(env) -> None:
    env.reset(seed=0, options={"anatomy": 0, "target": 0})
    costs, forces = [], []
    for step in range(160):
        action = np.array([1.0, 0.0, 1.0 if step > 40 else 0.0])
        _, _, terminated, truncated, info = env.step(action)
        costs.append(info["cost"])
        forces.append(info["contact_force_n"])
        assert not info["physics_fault"]
        if terminated or truncated:
            break
    forces = np.array(forces)
    assert forces.max() > 0.0  # it touched the wall
    limit = env.unwrapped.task.config.force_limit_n
    np.testing.assert_array_equal(np.array(costs) == 1.0, forces > limit)
    assert max(costs) == 1.0


def test_bad_actions_and_arguments_raise_clear_errors(env) -> None:
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    # Out-of-range actions are clipped and counted (the raw env: the passive checker would warn).
    _, _, _, _, info = env.unwrapped.step(np.array([3.0, -2.0, 0.5]))
    assert info["action_clipped"] == 2
    with pytest.raises(ValueError, match="valid names"):
        gym.make("FBGUreteroscope-v0", estimator="nope")
    with pytest.raises(ValueError, match="render_mode"):
        FBGUreteroscopeEnv(render_mode="vr")
    with pytest.raises(ValueError, match="target_group"):
        FBGUreteroscopeEnv(target_group="renal")
    with pytest.raises(ValueError, match="reachable_tolerance_mm"):
        FBGUreteroscopeEnv(target_group="reachable", reachable_tolerance_mm=-1.0)


def test_privileged_observation_is_the_teachers_view() -> None:
    raw = FBGUreteroscopeEnv(estimator="raw")
    oracle = FBGUreteroscopeEnv(estimator="oracle")
    try:
        with pytest.raises(RuntimeError, match="reset"):
            raw.privileged_observation()
        obs_raw, _ = raw.reset(seed=4)
        obs_oracle, _ = oracle.reset(seed=4)
        for _ in range(3):
            np.testing.assert_allclose(raw.privileged_observation("oracle"), obs_oracle)
            np.testing.assert_allclose(oracle.privileged_observation("oracle"), obs_oracle)
            action = np.array([1.0, 0.2, 0.5], dtype=np.float32)
            obs_raw, *_ = raw.step(action)
            obs_oracle, *_ = oracle.step(action)
        assert obs_raw.shape == (46,) and obs_oracle.shape == (31,)
        with pytest.raises(ValueError, match="not 'raw'"):
            raw.privileged_observation("raw")
    finally:
        raw.close()
        oracle.close()


def test_reachable_target_group_draws_only_reachable_targets() -> None:
    from fbg_env.anatomy.reachability import reachable_targets

    environment = FBGUreteroscopeEnv(target_group="reachable", num_anatomies=2)
    try:
        allowed = {
            a: set(reachable_targets(anatomy).tolist())
            for a, anatomy in enumerate(environment.scene.anatomies)
        }
        assert all(allowed.values()), "each default anatomy has reachable (upper) calyces"
        drawn = set()
        for seed in range(8):
            _, info = environment.reset(seed=seed)
            assert info["target"] in allowed[info["anatomy"]]
            drawn.add((info["anatomy"], info["target"]))
        assert len(drawn) > 1
    finally:
        environment.close()


def test_reachability_is_stored_beside_the_anatomys_meshes(monkeypatch) -> None:
    """The env keeps the reachability records where it keeps the anatomy's meshes and distance
    grids (``mesh_dir``), so that other processes (a sharded env's workers) read them."""
    import fbg_env.envs.ureteroscope_v0 as module

    seen: list[dict] = []

    def recording(*args, **kwargs):
        seen.append(kwargs)
        return np.arange(1, dtype=np.int64)

    monkeypatch.setattr(module, "reachable_targets", recording)
    environment = FBGUreteroscopeEnv(target_group="reachable")
    try:
        environment.reset(seed=0)
        assert seen and seen[0]["cache_dir"] == environment.scene.mesh_dir
    finally:
        environment.close()


def test_no_reachable_target_is_a_clear_error(monkeypatch) -> None:
    """Anatomies where nothing meets the tolerance leave no target to draw: a clear error, not a
    silent fallback (the clinical anatomies always have some, so the check is replaced)."""
    import fbg_env.envs.ureteroscope_v0 as module

    monkeypatch.setattr(module, "reachable_targets", lambda *a, **k: np.zeros(0, dtype=np.int64))
    strict = FBGUreteroscopeEnv(target_group="reachable")
    try:
        with pytest.raises(ValueError, match="no anatomy has a reachable target"):
            strict.reset(seed=0)
    finally:
        strict.close()


def test_subprocess_vector_env_from_string_id() -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = make_vec_env("fbg_env:FBGUreteroscope-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    obs = vec.reset()
    assert obs.shape == (2, *vec.observation_space.shape)
    for _ in range(5):
        obs, rewards, _, infos = vec.step(np.zeros((2, 3), dtype=np.float32))
    assert np.all(np.isfinite(obs)) and rewards.shape == (2,)
    assert all("cost" in info for info in infos)
    vec.close()


def test_a_shorter_scope_carries_its_fiber_on_its_own_tube() -> None:
    """The fiber layout follows the ScopeConfig: a 96 mm tube holds fewer gratings, all on it."""
    scope = ScopeConfig(tube_length_mm=96.0)
    env = gym.make("FBGUreteroscope-v0", scope_config=scope, estimator="oracle")
    try:
        obs, _ = env.reset(seed=0)
        base = env.unwrapped
        layout = base.sensor.layout
        assert layout.tube_length_mm == 96.0 and layout.tube_radius_mm == scope.tube_radius_mm
        assert 3 <= base.sensor.num_samples < 40
        assert 0.0 <= layout.axial_positions_mm.min() <= layout.axial_positions_mm.max() <= 96.0
        for _ in range(5):
            obs, _, _, _, info = env.step(np.array([1.0, 0.0, 0.5], dtype=np.float32))
        assert env.observation_space.contains(obs) and not info["physics_fault"]
    finally:
        env.close()


def test_defaults_come_from_their_owners_and_arguments_are_type_checked() -> None:
    env = FBGUreteroscopeEnv(task_config=TaskConfig(force_limit_n=0.8, success_radius_mm=2.0))
    try:
        assert env.task.config.force_limit_n == 0.8 and env.task.config.success_radius_mm == 2.0
        assert env.sensor.layout == FiberLayout()  # the default scope's tube
    finally:
        env.close()
    with pytest.raises(TypeError, match="scope_config must be a ScopeConfig"):
        FBGUreteroscopeEnv(scope_config={"tube_length_mm": 100.0})
    with pytest.raises(TypeError, match="estimator must be a registry name or an Estimator"):
        FBGUreteroscopeEnv(estimator=3)


def test_a_force_profile_appends_its_block_and_changes_nothing_before_it() -> None:
    """``force_profile_bins``: the same episode gives the plain observation's bits followed by
    the profile of the estimate's force distribution (``oracle_contacts``: every contact)."""
    kwargs = {"estimator": "oracle_contacts", "max_episode_steps": 40}
    plain = gym.make("FBGUreteroscope-v0", **kwargs)
    profiled = gym.make("FBGUreteroscope-v0", force_profile_bins=5, **kwargs)
    assert profiled.observation_space.shape == (plain.observation_space.shape[0] + 5,)
    first, _ = plain.reset(seed=4)
    second, _ = profiled.reset(seed=4)
    assert second[:-5].tobytes() == first.tobytes()
    observer = profiled.unwrapped.observer
    loaded = 0
    for _ in range(30):
        first, *_ = plain.step(np.array([1.0, 0.0, 0.8]))
        second, _, _, _, info = profiled.step(np.array([1.0, 0.0, 0.8]))
        assert second[:-5].tobytes() == first.tobytes()
        distribution = profiled.unwrapped.last_estimate.force_distribution_n[0]
        peaks = [distribution[nodes].max() / 2.0 for nodes in np.array_split(np.arange(40), 5)]
        np.testing.assert_allclose(second[-5:], np.clip(peaks, 0.0, 1.0), atol=1e-7)
        decoded = observer.decode(second).force_profile_n
        loaded += info["contact_force_n"] > 0.05
        assert decoded.shape == (5,) and np.all(decoded >= 0.0)
    assert loaded > 0
    plain.close()
    profiled.close()


def test_force_profile_bins_are_checked_by_the_env() -> None:
    with pytest.raises(ValueError, match="needs an estimator"):
        gym.make("FBGUreteroscope-v0", estimator="raw", force_profile_bins=4)
    with pytest.raises(ValueError, match="force_profile_bins must be an int >= 0"):
        gym.make("FBGUreteroscope-v0", force_profile_bins=-2)


def test_in_situ_calibration_follows_the_estimator_unless_told() -> None:
    """An estimator that expects in-situ-corrected strains gets them (the sensor runs the
    routine at every reset, and the observed strains are the corrected ones); ``False`` turns
    it off, ``True`` turns it on for any estimator; the trajectory is otherwise the same."""
    from estimators.registry import make_estimator

    def fit_of(environment):
        return environment.sensor.in_situ_calibration

    class Corrected(type(make_estimator("oracle"))):
        in_situ_strains = True

    wanted = FBGUreteroscopeEnv(estimator=Corrected(40))
    refused = FBGUreteroscopeEnv(estimator=Corrected(40), in_situ_calibration=False)
    forced = FBGUreteroscopeEnv(estimator="raw", in_situ_calibration=True)
    plain = FBGUreteroscopeEnv(estimator="raw")
    assert wanted.sensor.in_situ is not None and forced.sensor.in_situ is not None
    assert refused.sensor.in_situ is None and plain.sensor.in_situ is None
    _, first = forced.reset(seed=3)
    _, second = plain.reset(seed=3)
    fit = fit_of(forced)
    np.testing.assert_allclose(
        first["strains_ue"], fit.correct(second["strains_ue"]), rtol=0, atol=1e-9
    )
    assert fit is not None and plain.sensor.in_situ_calibration is None
    for _ in range(10):
        action = np.array([1.0, 0.0, 0.6])
        _, _, _, _, info_forced = forced.step(action)
        _, _, _, _, info_plain = plain.step(action)
        assert info_forced["contact_force_n"] == info_plain["contact_force_n"]
        np.testing.assert_allclose(
            info_forced["strains_ue"], fit.correct(info_plain["strains_ue"]), rtol=0, atol=1e-9
        )
        assert np.abs(info_forced["strains_ue"] - info_plain["strains_ue"]).max() > 1.0
    with pytest.raises(TypeError, match="in_situ_calibration must be a bool or None"):
        FBGUreteroscopeEnv(in_situ_calibration="yes")
    for environment in (wanted, refused, forced, plain):
        environment.close()
