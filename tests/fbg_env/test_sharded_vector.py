"""The vector env over worker processes (``num_workers``): the same steps, info dicts and
sub-env access as the in-process vector env of the same N."""

from __future__ import annotations

import multiprocessing

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import VectorEnv

import fbg_env  # noqa: F401  (registers the id)
from fbg_env.envs.sharded_vector import ShardedVectorEnv, merge_infos, shard_bounds
from fbg_env.envs.ureteroscope_vector import FBGUreteroscopeVectorEnv

ID = "FBGUreteroscope-v0"


def _assert_infos_equal(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for key in a:
        if isinstance(a[key], dict):
            _assert_infos_equal(a[key], b[key])
            continue
        assert a[key].dtype == b[key].dtype, key
        if a[key].dtype == object:
            for x, y in zip(a[key], b[key], strict=True):
                assert _same(x, y), key
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _same(x, y) -> bool:
    """Equality of nested dicts, lists and arrays (the objects inside info arrays)."""
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    if isinstance(x, np.ndarray):
        return np.array_equal(x, y)
    return x == y


def test_shard_bounds_split_evenly_and_check_their_arguments() -> None:
    assert shard_bounds(5, 2) == [(0, 3), (3, 5)]
    assert shard_bounds(4, 4) == [(0, 1), (1, 2), (2, 3), (3, 4)]
    # Shard 0, stepped in this process, takes one from a last shard of >= 4 (it pickles nothing).
    assert shard_bounds(16, 2) == [(0, 9), (9, 16)]
    assert shard_bounds(7, 2) == [(0, 4), (4, 7)]
    assert shard_bounds(12, 3) == [(0, 5), (5, 9), (9, 12)]
    with pytest.raises(ValueError, match="num_workers must be in"):
        shard_bounds(2, 3)


def test_merge_infos_is_the_vector_envs_own_info_layout() -> None:
    """Two shards' infos joined equal one vector env's ``_add_info`` over all sub-envs."""
    per_env = [
        {"cost": 1.0, "flag": True, "final_info": {"x": 2}},
        {"cost": 0.0, "flag": False},
        {"cost": 3.0, "obs": np.arange(2.0), "n": np.int32(4), "final_obs": np.ones(2)},
    ]
    whole = FBGUreteroscopeVectorEnv.__new__(FBGUreteroscopeVectorEnv)
    whole.num_envs = 3
    expected: dict = {}
    ours: dict = {}
    for i, info in enumerate(per_env):
        expected = VectorEnv._add_info(whole, expected, info, i)  # Gymnasium's own
        ours = whole._add_info(ours, info, i)
    _assert_infos_equal(ours, expected)
    parts = []
    for offset, rows in ((0, per_env[:2]), (2, per_env[2:])):
        shard = FBGUreteroscopeVectorEnv.__new__(FBGUreteroscopeVectorEnv)
        shard.num_envs = len(rows)
        info: dict = {}
        for i, row in enumerate(rows):
            info = shard._add_info(info, row, i)
        parts.append((offset, info))
    _assert_infos_equal(merge_infos(parts, 3), expected)


def test_add_infos_of_many_entries_is_gymnasiums_add_info_one_by_one() -> None:
    """A step's infos for every sub-env (the one-assignment-per-key path), then a partial set
    with other keys, a nested dict, strings, lists, None and a float32 array, and one sub-env
    twice (the later value wins): the same arrays, dtypes, masks and key order as Gymnasium's
    ``_add_info`` called entry by entry."""
    rng = np.random.default_rng(0)

    def step_info(i: int) -> dict:
        return {
            "cost": float(i % 2), "clipped": i, "fault": i == 2, "name": "conv1d",
            "tip": rng.normal(size=3), "nodes": rng.normal(size=(4, 3)).astype(np.float32),
            "contacts": [{"force_n": 0.1 * i}] * (i % 3), "terms": {"a": 0.5 * i, "b": -1.0},
            "n": np.int32(i), "maybe": None if i else 1.0,
        }  # fmt: skip

    full = [(i, step_info(i)) for i in range(4)]
    partial = [(2, {"final_obs": np.ones(2), "final_info": step_info(7)}),
               (2, {"cost": 5.0, "extra": np.arange(3)}), (0, {"terms": {"c": 1.0}})]  # fmt: skip
    whole = FBGUreteroscopeVectorEnv.__new__(FBGUreteroscopeVectorEnv)
    whole.num_envs = 4
    for batch in (full, partial, full + partial):
        expected: dict = {}
        for i, info in batch:
            expected = VectorEnv._add_info(whole, expected, info, i)
        ours = whole._add_infos({}, batch)
        _assert_infos_equal(ours, expected)
        assert list(ours) == list(expected)  # the key order too


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_sharded_env_steps_as_the_in_process_env(mode: str) -> None:
    """Three scopes in two workers against the same three in this process: observations,
    rewards, flags and every info key (with its mask and dtype) through time-limit autoresets."""
    kwargs = {"estimator": "conv1d", "max_episode_steps": 6, "autoreset_mode": mode}
    local = FBGUreteroscopeVectorEnv(num_envs=3, **kwargs)
    sharded = gym.make_vec(
        ID, num_envs=3, vectorization_mode="vector_entry_point", num_workers=2, **kwargs
    )
    assert isinstance(sharded, ShardedVectorEnv)
    assert sharded.metadata["autoreset_mode"] == local.metadata["autoreset_mode"]
    assert sharded.observation_space == local.observation_space
    obs_a, info_a = local.reset(seed=7)
    obs_b, info_b = sharded.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    _assert_infos_equal(info_a, info_b)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(14):
        action = rng.uniform(-1, 1, (3, 3))
        action[:, 0] = 1.0
        a, b = local.step(action), sharded.step(action)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        _assert_infos_equal(a[4], b[4])
        ended += int(np.sum(a[2] | a[3]))
    assert ended >= 3  # the comparison went through autoresets
    # Partial resets, sub-env access, errors raised in a worker.
    mask = np.array([False, True, False])
    obs_a, info_a = local.reset(seed=[None, 3, None], options={"reset_mask": mask})
    obs_b, info_b = sharded.reset(seed=[None, 3, None], options={"reset_mask": mask})
    np.testing.assert_array_equal(obs_a, obs_b)
    _assert_infos_equal(info_a, info_b)
    assert sharded.get_attr("estimator_name") == ("conv1d",) * 3
    assert sharded.get_attr("refined_steps") == local.get_attr("refined_steps")
    # Attributes are read, not called (a class is callable: it came back as a new env before).
    assert sharded.get_attr("__class__") == local.get_attr("__class__")
    assert sharded.call_at([2, 0], "privileged_observation")[0].shape == (31,)
    sharded.set_attr_at([1, 2], "custom_flag", 5)  # one sub-env here, one in the worker
    assert sharded.call_at([2, 1], "__getattribute__", "custom_flag") == [5, 5]
    with pytest.raises(AttributeError, match="custom_flag"):  # shard 0's own error
        sharded.call_at([0], "__getattribute__", "custom_flag")
    # Shard 0's sub-envs live in this process: their attributes come back as they are.
    assert sharded.call_at([0], "__getattribute__", "sim")[0] is sharded._local.envs[0].sim
    # A worker's sub-env holds pybullet clients: asking for it whole is a clear error, not a copy.
    with pytest.raises(RuntimeError, match="cannot be pickled"):
        sharded.call_at([2], "__dict__")
    with pytest.raises(RuntimeError, match=r"(?s)worker 1 \(sub-envs 2-2\).*no_such_method"):
        sharded.call_at([2], "no_such_method")
    # Shard 0 raising while the worker serves the same call: the worker's reply is still read,
    # so the next request gets its own replies, not the stale one.
    with pytest.raises(RuntimeError, match="no_such_method"):
        sharded.call_at([0, 2], "no_such_method")
    assert sharded.get_attr("estimator_name") == ("conv1d",) * 3
    with pytest.raises(ValueError, match="actions must have shape"):
        sharded.step(np.zeros((2, 3)))
    local.close()
    sharded.close()
    sharded.close()  # twice is fine


def test_bad_sharded_arguments_raise_clearly() -> None:
    from estimators import make_estimator

    with pytest.raises(ValueError, match="registry name"):
        ShardedVectorEnv(num_envs=2, num_workers=2, estimator=make_estimator("oracle"))
    with pytest.raises(ValueError, match="num_workers must be in"):
        ShardedVectorEnv(num_envs=2, num_workers=3)
    with pytest.raises(TypeError, match="num_workers must be an int"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", num_workers=1.5)
    with pytest.raises(ValueError, match="start_method"):
        ShardedVectorEnv(num_envs=2, num_workers=2, start_method="teleport")
    with pytest.raises(ValueError, match="worker_cpus"):
        ShardedVectorEnv(num_envs=2, num_workers=2, worker_cpus=[10_000])
    # Shard 0 is built here while the worker builds its own: its error is the in-process env's,
    # and the worker is stopped.
    before = set(multiprocessing.active_children())
    with pytest.raises(ValueError, match="target_group"):
        ShardedVectorEnv(num_envs=2, num_workers=2, target_group="kidney-stone")
    assert set(multiprocessing.active_children()) <= before
