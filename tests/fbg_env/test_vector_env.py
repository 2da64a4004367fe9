"""The native vector env (``gym.make_vec(..., vectorization_mode="vector_entry_point")``) and the
batched physics under it: sub-env i is the single env seeded the same, step for step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import fbg_env  # noqa: F401  (registers the id)
import fbg_env.sim.simulator as simulator_module
from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.envs.ureteroscope_vector import FBGUreteroscopeVectorEnv
from fbg_env.sim.batched import BatchedPhysics, batchable
from fbg_env.sim.scenes import KidneyScene, ProbeScene, Scene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

ID = "FBGUreteroscope-v0"
STEPS_PER_EPISODE = 10


def _actions(rng: np.random.Generator, count: int, num_envs: int) -> np.ndarray:
    """Random actions that keep inserting (so the scopes reach the walls and touch them)."""
    actions = rng.uniform(-1.0, 1.0, (count, num_envs, 3))
    actions[..., 0] = np.abs(actions[..., 0])
    return actions


def _make_vec(num_envs: int, **kwargs) -> FBGUreteroscopeVectorEnv:
    env = gym.make_vec(ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(env, FBGUreteroscopeVectorEnv)
    return env


def _single_next_step(singles, actions):
    """One step of each single env with Gymnasium's NEXT_STEP autoreset done by hand."""
    out = []
    for env, action in zip(singles, actions, strict=True):
        if getattr(env, "_ended", False):
            obs, info = env.reset()
            env._ended = False
            out.append((obs, 0.0, False, False, info))
            continue
        obs, reward, terminated, truncated, info = env.step(action)
        env._ended = terminated or truncated
        out.append((obs, reward, terminated, truncated, info))
    return out


def test_make_vec_uses_the_vector_entry_point_and_declares_its_autoreset_mode() -> None:
    env = _make_vec(2, estimator="oracle")
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.max_episode_steps == 400  # the registered time limit
    assert env.observation_space.shape == (2, 31)
    assert env.action_space.shape == (2, 3)
    assert env.shared_estimator is not None  # oracle: one estimator for the batch
    env.close()


@pytest.mark.parametrize(
    "estimator", ["conv1d", "conv1d_kidney_actuators", "conv1d_kidney_motion", "raw"]
)
def test_sub_env_i_reproduces_the_single_env_across_autoresets(estimator: str) -> None:
    """NEXT_STEP mode: the same observations, rewards, flags and costs as N single envs seeded
    seed + i driven by the same actions, through several time-limit autoresets, in contact."""
    n, seed = 2, 11
    venv = _make_vec(n, estimator=estimator, max_episode_steps=STEPS_PER_EPISODE)
    singles = [
        gym.make(ID, estimator=estimator, max_episode_steps=STEPS_PER_EPISODE) for _ in range(n)
    ]
    obs, _ = venv.reset(seed=seed)
    np.testing.assert_array_equal(obs, [s.reset(seed=seed + i)[0] for i, s in enumerate(singles)])
    touched = resets = 0
    for action in _actions(np.random.default_rng(0), 3 * STEPS_PER_EPISODE, n):
        obs, rewards, terminated, truncated, info = venv.step(action)
        expected = _single_next_step(singles, action)
        for i, (s_obs, s_reward, s_term, s_trunc, s_info) in enumerate(expected):
            np.testing.assert_allclose(obs[i], s_obs, rtol=0, atol=1e-6)
            assert rewards[i] == pytest.approx(s_reward, abs=1e-9)
            assert (terminated[i], truncated[i]) == (s_term, s_trunc)
            assert info["_cost"][i] and info["cost"][i] == s_info["cost"]
            assert info["contact_force_n"][i] == pytest.approx(s_info["contact_force_n"])
            if "is_success" in s_info:  # a step (a reset's info has no success flag)
                assert info["_is_success"][i]
                touched += s_info["contact_force_n"] > 0
            else:
                resets += 1
                assert not info.get("_is_success", np.zeros(n, dtype=bool))[i]
    assert resets == 2 * n  # every sub-env went through two autoresets
    assert touched > 0  # the equality covered steps in contact
    if estimator != "raw":  # each sub-env's estimate is its row of the batch
        for sub, single in zip(venv.envs, singles, strict=True):
            expected = single.unwrapped.last_estimate
            np.testing.assert_allclose(sub.last_estimate.tip_mm, expected.tip_mm, atol=1e-9)
    venv.close()


def _info_equal(vector_info: dict, i: int, single_info: dict) -> None:
    """Every key of a single env's step info holds the same value in sub-env ``i``'s entries."""
    for key, value in single_info.items():
        assert vector_info[f"_{key}"][i], key
        got = vector_info[key]
        if isinstance(value, dict):
            _info_equal(got, i, value)
        elif isinstance(value, np.ndarray):
            np.testing.assert_array_equal(got[i], value, err_msg=key)
        elif isinstance(value, list):  # the contacts: one dict each
            assert len(got[i]) == len(value), key
            for got_contact, contact in zip(got[i], value, strict=True):
                assert got_contact.keys() == contact.keys()
                for name, item in contact.items():
                    np.testing.assert_array_equal(got_contact[name], item, err_msg=name)
        else:
            assert got[i] == value, key


@pytest.mark.parametrize(
    ("estimator", "bins"),
    [("conv1d", 0), ("conv1d_kidney_motion", 0), ("raw", 0), ("oracle_contacts", 6)],
)
def test_sub_env_i_is_the_single_env_bit_for_bit_with_the_same_dynamics(
    estimator: str, bins: int
) -> None:
    """With compiled dynamics on both sides, every observation bit, reward and info value of
    sub-env i is the single env's: the batched actuator targets (actions past [-1, 1]
    included, and counted), physics, base poses, estimate and observation encoding (with a
    force profile too) change no bit of what each sub-env would compute alone."""
    n, seed, steps = 3, 21, 12
    kwargs = {"estimator": estimator, "max_episode_steps": steps + 1, "force_profile_bins": bins}
    venv = _make_vec(n, **kwargs)
    singles = [gym.make(ID, dynamics="compiled", **kwargs) for _ in range(n)]
    assert venv.single_observation_space == singles[0].observation_space
    assert not bins or singles[0].observation_space.shape == (31 + bins,)
    obs, _ = venv.reset(seed=seed)
    np.testing.assert_array_equal(obs, [s.reset(seed=seed + i)[0] for i, s in enumerate(singles)])
    actions = 1.3 * _actions(np.random.default_rng(7), steps, n)  # some clip
    touched = 0
    for action in actions:
        obs, rewards, terminated, truncated, info = venv.step(action)
        for i, single in enumerate(singles):
            s_obs, s_reward, s_term, s_trunc, s_info = single.step(action[i])
            np.testing.assert_array_equal(obs[i], s_obs)
            assert (rewards[i], terminated[i], truncated[i]) == (s_reward, s_term, s_trunc)
            _info_equal(info, i, s_info)
            touched += s_info["contact_force_n"] > 0
    assert touched > 0
    assert info["action_clipped_total"].min() > 0
    venv.close()


def test_a_physics_fault_truncates_that_sub_env_only(monkeypatch) -> None:
    venv = _make_vec(2, estimator="oracle")
    venv.reset(seed=0)
    last, *_ = venv.step(np.zeros((2, 3)))
    # A blow-up in sub-env 1.
    monkeypatch.setattr(venv.envs[1], "read_truth", lambda truth=None: None)
    obs, rewards, terminated, truncated, info = venv.step(np.zeros((2, 3)))
    assert truncated.tolist() == [False, True] and not terminated.any()
    assert info["physics_fault"].tolist() == [False, True] and rewards[1] == 0.0
    np.testing.assert_array_equal(obs[1], last[1])  # its last good observation
    monkeypatch.undo()
    _, _, _, truncated, info = venv.step(np.zeros((2, 3)))  # NEXT_STEP: sub-env 1 resets
    assert not truncated.any() and not info["physics_fault"].any()
    assert "is_success" in info and info["_is_success"].tolist() == [True, False]
    venv.close()


def test_same_step_mode_moves_the_last_observation_to_final_obs() -> None:
    n, seed = 2, 3
    venv = _make_vec(n, estimator="oracle", max_episode_steps=4, autoreset_mode="SameStep")
    singles = [gym.make(ID, estimator="oracle", max_episode_steps=4) for _ in range(n)]
    venv.reset(seed=seed)
    for i, s in enumerate(singles):
        s.reset(seed=seed + i)
    for action in _actions(np.random.default_rng(1), 4, n):
        obs, _, terminated, truncated, info = venv.step(action)
        last = [s.step(a) for s, a in zip(singles, action, strict=True)]
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all() and info["_final_info"].all()
    for i, s in enumerate(singles):
        np.testing.assert_allclose(info["final_obs"][i], last[i][0], atol=1e-6)
        assert info["final_info"]["cost"][i] == last[i][4]["cost"]
        np.testing.assert_allclose(obs[i], s.reset()[0], atol=1e-6)  # already the next episode
    assert "is_success" not in info  # the reset infos on top, the step's in final_info
    assert info["final_info"]["_is_success"].all()
    venv.close()


def test_reset_seeds_list_and_reset_mask() -> None:
    venv = _make_vec(3, estimator="oracle")
    single = gym.make(ID, estimator="oracle")
    obs, info = venv.reset(seed=[7, None, 2])
    np.testing.assert_array_equal(obs[0], single.reset(seed=7)[0])
    np.testing.assert_array_equal(obs[2], single.reset(seed=2)[0])
    assert info["_anatomy"].all()
    mask = np.array([False, True, False])
    obs2, info2 = venv.reset(seed=[None, 5, None], options={"reset_mask": mask})
    np.testing.assert_array_equal(obs2[1], single.reset(seed=5)[0])
    np.testing.assert_array_equal(obs2[[0, 2]], obs[[0, 2]])  # the others untouched
    assert info2["_anatomy"].tolist() == mask.tolist()
    with pytest.raises(ValueError, match="3 entries"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(ValueError, match="at least one"):
        venv.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    venv.close()


def test_disabled_autoreset_needs_an_explicit_reset() -> None:
    venv = _make_vec(2, estimator="oracle", max_episode_steps=1, autoreset_mode="Disabled")
    venv.reset(seed=0)
    _, _, _, truncated, _ = venv.step(np.zeros((2, 3)))
    assert truncated.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(np.zeros((2, 3)))
    venv.reset(options={"reset_mask": np.array([True, True])})
    venv.step(np.zeros((2, 3)))
    venv.close()


def test_bad_arguments_and_actions_raise_clearly() -> None:
    with pytest.raises(ValueError, match="num_envs must be an int >= 1"):
        FBGUreteroscopeVectorEnv(num_envs=0)
    with pytest.raises(TypeError, match="num_envs must be an int"):
        FBGUreteroscopeVectorEnv(num_envs=2.0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        FBGUreteroscopeVectorEnv(num_envs=1, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="max_episode_steps"):
        FBGUreteroscopeVectorEnv(num_envs=1, max_episode_steps=0)
    with pytest.raises(ValueError, match="does not render"):
        FBGUreteroscopeVectorEnv(num_envs=1, render_mode="rgb_array")
    venv = _make_vec(2, estimator="oracle")
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 3)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        venv.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"sub-envs \[1\]"):
        venv.step(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="2 values"):
        venv.set_attr("control_period_s", [0.05])
    assert venv.get_attr("control_period_s") == (0.05, 0.05)
    assert len(venv.call("anatomy_candidates")) == 2
    venv.close()


def test_stateful_estimators_get_one_instance_per_sub_env() -> None:
    n, seed = 2, 4
    venv = _make_vec(n, estimator="conv1d+kalman")
    assert venv.shared_estimator is None
    assert venv.envs[0].estimator is not venv.envs[1].estimator
    singles = [gym.make(ID, estimator="conv1d+kalman") for _ in range(n)]
    venv.reset(seed=seed)
    for i, s in enumerate(singles):
        s.reset(seed=seed + i)
    for action in _actions(np.random.default_rng(2), 5, n):
        obs, *_ = venv.step(action)
        for i, s in enumerate(singles):
            np.testing.assert_allclose(obs[i], s.step(action[i])[0], atol=1e-6)
    venv.close()


# ---------------------------------------------------------------------------- batched physics
def _kidney_sim(dynamics: str = "pybullet") -> ScopeSimulator:
    # An insertion drive that slips at 20 µN: the axial resistance decides it.
    config = ScopeConfig(max_insertion_force_n=2e-5)
    scene = KidneyScene([sample_kidney(np.random.default_rng(0), None, config)])
    return ScopeSimulator(config, scene, dynamics=dynamics)


def _drive(sims, physics: BatchedPhysics | None, steps: int, seed: int):
    """Joint states after ``steps`` seeded random control steps, and the largest axial
    resistance (N) the first scope's insertion drive met."""
    rng = np.random.default_rng(seed)
    resistance = 0.0
    for _ in range(steps):
        targets = []
        for sim in sims:
            rate = rng.uniform(-1.0, 1.0, 3) * sim.config.max_rates * 0.05
            rate[0] = abs(rate[0])
            targets.append(ActuatorState.from_array(sim.actuators.as_array() + rate))
        if physics is None:
            for sim, target in zip(sims, targets, strict=True):
                sim.step(target, 0.05)
        else:
            physics.step(range(len(sims)), targets, 0.05)
        resistance = max(resistance, sims[0]._resistance_n)
    return [np.concatenate(sim.joint_state_now) for sim in sims], resistance


def test_a_blow_up_in_the_compiled_control_step_faults_that_scope_alone() -> None:
    """A joint state that blows up in the first substep (one scope's rates set past the fault
    speed): the batched compiled step stops that scope there and flags the fault, as the single
    simulator does (its refined redo faults too), and the other scope steps on untouched."""
    alone, together = (
        [_kidney_sim("compiled") for _ in range(2)],
        [_kidney_sim("compiled") for _ in range(2)],
    )
    physics = BatchedPhysics(together)
    for sims in (alone, together):
        q, qd = sims[1].joint_state_now
        sims[1]._state = (q, np.full_like(qd, 5e3))  # 5,000 rad/s: a blow-up
    targets = [ActuatorState(s.actuators.insertion_mm + 1.0, 0.1, 0.2) for s in alone]
    for sim, target in zip(alone, targets, strict=True):
        sim.step(target, 0.05)
    physics.step(range(2), targets, 0.05)
    assert [s.physics_fault for s in alone] == [False, True]
    assert [s.physics_fault for s in together] == [False, True]
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(
            np.concatenate(a.joint_state_now), np.concatenate(b.joint_state_now)
        )
        assert (a.substeps, a.time_s, a.actuators) == (b.substeps, b.time_s, b.actuators)
        assert a.refined_steps == b.refined_steps
    with pytest.raises(ValueError, match="only with compiled dynamics"):
        _kidney_sim("pybullet").end_control_substeps(
            ActuatorState(), (np.zeros(1), np.zeros(1)), (0.0, 0.0), 0.0, np.zeros(1), 1, 0.025,
            0.0, False,
        )  # fmt: skip


@pytest.mark.parametrize("dynamics", ["pybullet", "compiled"])
def test_batched_physics_is_the_single_simulator_bit_for_bit(monkeypatch, dynamics: str) -> None:
    """Kidney scopes (batched), one in free space (batched, no fields) and one on the probe bench
    (stepped on its own): the same joint states as stepping each alone, also through refined
    redos (forced here by a low refine threshold), with either dynamics."""
    monkeypatch.setattr(simulator_module, "_REFINE_JOINT_SPEED", 0.05)

    def sims():
        config = ScopeConfig(max_insertion_force_n=2e-5)
        return [_kidney_sim(dynamics), _kidney_sim(dynamics),
                ScopeSimulator(config, Scene(), dynamics=dynamics),
                ScopeSimulator(config, ProbeScene(), dynamics=dynamics)]  # fmt: skip

    alone, together = sims(), sims()
    physics = BatchedPhysics(together)
    assert [batchable(s) for s in together] == [True, True, True, False]
    expected, resistance = _drive(alone, None, 25, seed=5)
    got, _ = _drive(together, physics, 25, seed=5)
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a, b)
    assert alone[0].refined_steps > 0
    assert [s.refined_steps for s in alone] == [s.refined_steps for s in together]
    assert alone[0].contact_state().in_contact  # the kidney scopes touch the wall
    assert resistance > 2e-5  # and the insertion drive slipped
    assert physics.compiled == (dynamics == "compiled")
    # The base poses as arrays: those the ground-truth pass read, else each simulator's own
    # (after a step that moved them, and for the probe-bench scope, which reads its own).
    for read_truths in (True, False):
        if read_truths:
            physics.ground_truths(range(4))
        else:
            _drive(together, physics, 1, seed=6)
        positions, rotations = physics.base_pose_rows(range(4))
        for sim, position, rotation in zip(together, positions, rotations, strict=True):
            expected = sim.base_pose(sim.actuators)
            np.testing.assert_array_equal(position, expected[0])
            np.testing.assert_array_equal(rotation, expected[1])
    with pytest.raises(ValueError, match="same ScopeConfig"):
        BatchedPhysics([alone[0], ScopeSimulator(ScopeConfig(tube_length_mm=128.0))])
    other = "pybullet" if dynamics == "compiled" else "compiled"
    with pytest.raises(ValueError, match="same dynamics"):
        BatchedPhysics([alone[0], ScopeSimulator(alone[0].config, dynamics=other)])
