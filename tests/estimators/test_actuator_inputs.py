"""A Conv1D that reads the actuator state (and its change over the last control step) beside
the strains: features, data set column, network, compiled path, training, checkpoint, Kalman
wrapper, metrics and the env's calls."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators import registry
from estimators.actuator_inputs import (
    NUM_ACTUATOR_FEATURES,
    NUM_MOTION_FEATURES,
    actuator_features,
)
from estimators.data import StrainDataset
from estimators.data.container import actuator_changes
from estimators.evaluation.metrics import estimate_rows, evaluate
from estimators.interface import Estimate, Estimator
from estimators.kalman import KalmanSmoothedEstimator
from estimators.learned import LearnedEstimator
from estimators.networks import build_network, resolve_hyperparameters
from estimators.normalization import Normalization
from estimators.oracle import OracleEstimator
from estimators.residual_stats import ResidualStats, residual_variances
from estimators.training import TrainConfig, main_train, train_estimator
from estimators.training.targets import make_targets
from fbg_env.envs.task import DEFAULT_CONTROL_PERIOD_S
from fbg_env.sim.scope_config import ScopeConfig

M = LAYOUT.num_samples
SIZES = {"channels": [4, 8, 16], "kernel_size": 3, "actuator_inputs": 1}
MOTION = {**SIZES, "actuator_inputs": 2}
FIELDS = ("curvature_per_m", "bend_direction_rad", "force_distribution_n", "force_n", "tip_mm")


@pytest.fixture(scope="module")
def data():
    """Synthetic strains with actuator states spread over their ranges, as 6 sequences of 10
    control steps (seeded)."""
    dataset = make_dataset(60, seed=5)
    rng = np.random.default_rng(6)
    low, high = ScopeConfig().insertion_range_mm
    actuators = np.column_stack(
        [rng.uniform(low, high, 60), rng.uniform(-np.pi, np.pi, 60), rng.uniform(-4.0, 4.0, 60)]
    )
    return dataclasses.replace(
        dataset,
        actuators=actuators,
        sequence_id=np.arange(60) // 10,
        time_index=np.arange(60) % 10,
        actuator_change=None,
    )


@pytest.fixture(scope="module")
def norm(data) -> Normalization:
    return Normalization.fit(data)


def random_net(seed: int = 3, sizes: dict = SIZES):
    torch.manual_seed(seed)
    net = build_network("conv1d", M, "components", **sizes)
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.normal_(0.0, 0.3)
    return net.eval()


def test_features_scale_the_state_to_the_network_inputs() -> None:
    config = ScopeConfig()
    low, high = config.insertion_range_mm
    states = np.array(
        [
            [low, 0.0, 0.0],
            [high, np.pi / 2, config.max_bend_rad],
            [0.5 * (low + high), np.pi, -config.max_bend_rad],
        ]
    )
    features = actuator_features(states)
    assert features.shape == (3, NUM_ACTUATOR_FEATURES) and features.dtype == np.float32
    np.testing.assert_allclose(features[:, 0], [-1.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(features[:, 1], [1.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(features[:, 2], [0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(features[:, 3], [0.0, 1.0, -1.0], atol=1e-6)
    # a roll of +pi and -pi is one state
    np.testing.assert_allclose(
        actuator_features(np.array([[0.0, -np.pi, 0.0]]))[0],
        actuator_features(np.array([[0.0, np.pi, 0.0]]))[0],
        atol=1e-6,
    )
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        actuator_features(np.zeros((2, 2)))
    # (B, 6) rows: the state's features are the first three columns'
    rows = np.concatenate([states, np.full((3, 3), 0.1)], axis=1)
    np.testing.assert_array_equal(actuator_features(rows), features)


def test_motion_features_scale_the_change_by_one_steps_limit() -> None:
    config = ScopeConfig()
    step = config.max_rates * DEFAULT_CONTROL_PERIOD_S  # mm, rad, rad in one control step
    states = np.zeros((2, 3))
    changes = np.array([step, -0.5 * step])
    features = actuator_features(np.concatenate([states, changes], axis=1), motion=True)
    assert features.shape == (2, NUM_ACTUATOR_FEATURES + NUM_MOTION_FEATURES)
    np.testing.assert_array_equal(features[:, :NUM_ACTUATOR_FEATURES], actuator_features(states))
    np.testing.assert_allclose(features[:, NUM_ACTUATOR_FEATURES:], [[1, 1, 1], [-0.5] * 3])
    with pytest.raises(ValueError, match=r"\(B, 6\)"):
        actuator_features(states, motion=True)


def test_the_data_set_derives_the_change_from_whole_sequences(data, tmp_path: Path) -> None:
    change = data.actuator_change
    assert change is not None and change.shape == (60, 3)
    first = data.time_index == 0
    np.testing.assert_array_equal(change[first], 0.0)
    np.testing.assert_array_equal(change[12], data.actuators[12] - data.actuators[11])
    # the row order does not matter; a row's predecessor is found by (sequence, time)
    order = np.random.default_rng(1).permutation(60)
    shuffled = actuator_changes(data.sequence_id[order], data.time_index[order],
                                data.actuators[order])  # fmt: skip
    np.testing.assert_array_equal(shuffled, change[order])
    # a subset keeps the change of the step that reached each row
    every_fourth = data.subset(data.time_index % 4 == 0)
    np.testing.assert_array_equal(every_fourth.actuator_change, change[data.time_index % 4 == 0])
    assert every_fourth.actuator_rows().shape == (len(every_fourth), 6)
    # rows dropped before the change was known: unknown, not made up
    quarter = (every_fourth.sequence_id, every_fourth.time_index, every_fourth.actuators)
    assert actuator_changes(*quarter) is None
    assert dataclasses.replace(every_fourth, actuator_change=None).actuator_rows().shape[1] == 3
    # a repeated (sequence, time) pair is no trajectory either
    assert actuator_changes(np.zeros(2), np.zeros(2), np.zeros((2, 3))) is None
    # saved and loaded; a file without the column (older files) derives it again
    path = every_fourth.save(tmp_path / "quarter.npz")
    np.testing.assert_array_equal(StrainDataset.load(path).actuator_change,
                                  every_fourth.actuator_change)  # fmt: skip
    np.testing.assert_array_equal(StrainDataset.concatenate([data, data]).actuator_change,
                                  np.concatenate([change, change]))  # fmt: skip


def test_the_option_is_off_by_default_and_checked() -> None:
    plain = resolve_hyperparameters("conv1d", {})
    assert resolve_hyperparameters("conv1d", {"actuator_inputs": 0}) == plain  # off reads as before
    assert resolve_hyperparameters("conv1d", {"actuator_inputs": 1})["actuator_inputs"] == 1
    assert resolve_hyperparameters("conv1d", {"actuator_inputs": 2})["actuator_inputs"] == 2
    with pytest.raises(ValueError, match=r"one of \(0, 1, 2\)"):
        resolve_hyperparameters("conv1d", {"actuator_inputs": 3})
    with pytest.raises(ValueError, match="actuator_inputs"):
        resolve_hyperparameters("fc", {"actuator_inputs": 1})
    assert not build_network("conv1d", M, "components").uses_actuators
    net = build_network("conv1d", M, "components", **SIZES)
    assert net.uses_actuators
    with pytest.raises(ValueError, match="actuators"):
        net(torch.zeros(2, M))
    motion = build_network("conv1d", M, "components", **MOTION)
    assert motion.uses_actuator_motion and not net.uses_actuator_motion
    with pytest.raises(ValueError, match=r"\(2, 7\)"):
        motion(torch.zeros(2, M), torch.zeros(2, NUM_ACTUATOR_FEATURES))


def test_the_estimate_depends_on_the_actuators(data, norm) -> None:
    """Moving only the insertion moves the estimate: the state reaches the outputs."""
    estimator = LearnedEstimator.from_parts(random_net(), norm, LAYOUT, "conv1d").freeze()
    states = data.actuators[:4].copy()
    a = estimator.estimate(data.strains_ue[:4], actuators=states)
    states[:, 0] += 20.0
    b = estimator.estimate(data.strains_ue[:4], actuators=states)
    assert np.abs(a.force_distribution_n - b.force_distribution_n).max() > 1e-4
    assert np.abs(a.tip_mm - b.tip_mm).max() > 1e-3


def test_the_motion_estimate_depends_on_the_change(data, norm) -> None:
    """Only the change columns move: the estimate moves; (B, 3) rows are a clear error."""
    estimator = LearnedEstimator.from_parts(random_net(sizes=MOTION), norm, LAYOUT, "conv1d")
    assert estimator.uses_actuators and estimator.uses_actuator_motion
    rows = data.actuator_rows()[:4].copy()
    a = estimator.freeze().estimate(data.strains_ue[:4], actuators=rows)
    rows[:, 3] += 0.4  # mm more insertion in the last step
    b = estimator.estimate(data.strains_ue[:4], actuators=rows)
    assert np.abs(a.force_distribution_n - b.force_distribution_n).max() > 1e-4
    with pytest.raises(ValueError, match=r"\(4, 6\): insertion mm"):
        estimator.estimate(data.strains_ue[:4], actuators=data.actuators[:4])


@pytest.mark.parametrize("sizes", [SIZES, MOTION], ids=["state", "motion"])
def test_compiled_path_matches_torch_and_rows_keep_their_bits(data, norm, sizes) -> None:
    net = random_net(seed=4, sizes=sizes)
    torch_path = LearnedEstimator.from_parts(net, norm, LAYOUT, "conv1d")
    compiled = LearnedEstimator.from_parts(net, norm, LAYOUT, "conv1d").freeze()
    strains = data.strains_ue[:16].copy()
    strains[2, 5] = np.nan
    states = data.actuator_rows()[:16]
    a = compiled.estimate(strains, actuators=states)
    b = torch_path.estimate(strains, actuators=states)
    for field in FIELDS:  # float32 rounding; the tip (mm) accumulates it along the tube
        atol = 1e-4 if field == "tip_mm" else 1e-5
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=2e-5, atol=atol)
    for row in (0, 7, 15):
        single = compiled.estimate(strains[row], actuators=states[row])
        for field in FIELDS:
            assert getattr(single, field)[0].tobytes() == getattr(a, field)[row].tobytes()


def test_missing_or_malformed_actuators_are_clear_errors(data, norm) -> None:
    estimator = LearnedEstimator.from_parts(random_net(), norm, LAYOUT, "conv1d").freeze()
    for path in (estimator, LearnedEstimator.from_parts(random_net(), norm, LAYOUT, "conv1d")):
        with pytest.raises(ValueError, match=r"pass actuators \(3, 3\) or \(3, 6\)"):
            path.estimate(data.strains_ue[:3])
        with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
            path.estimate(data.strains_ue[:3], actuators=np.zeros((2, 3)))
        bad = data.actuators[:3].copy()
        bad[1, 0] = np.nan
        with pytest.raises(ValueError, match="finite"):
            path.estimate(data.strains_ue[:3], actuators=bad)


def test_training_writes_a_network_that_reads_the_actuators(data, tmp_path: Path) -> None:
    config = TrainConfig(
        kind="conv1d", head="components", hyperparameters=SIZES, batch_size=16, max_epochs=2,
        seed=1, num_threads=1,
    )  # fmt: skip
    assert config.actuator_inputs
    result = train_estimator(data, config, tmp_path / "a.pt", progress=False)
    assert result.best_val_loss < result.initial_val_loss
    estimator = LearnedEstimator(tmp_path / "a.pt")
    assert estimator.uses_actuators
    assert np.isfinite(result.metrics["force_location_error_mm"]["mean"])
    # the metrics and residuals hand each row's actuator state over
    scored = evaluate(estimator, data)
    assert np.isfinite(scored["tip_position_error_mm"]["mean"])
    stats = residual_variances(
        estimator, data.strains_ue, data.curvature_vector_per_m, data.force_n,
        data.force_location_mm, actuators=data.actuators,
    )  # fmt: skip
    assert np.all(np.isfinite(stats.curvature_vector_var))
    with pytest.raises(ValueError, match="needs actuators"):
        residual_variances(estimator, data.strains_ue, data.curvature_vector_per_m)


def test_training_with_motion_needs_the_change_and_uses_it(data, norm, tmp_path: Path) -> None:
    config = TrainConfig(
        kind="conv1d", head="components", hyperparameters=MOTION, batch_size=16, max_epochs=1,
        seed=1, num_threads=1,
    )  # fmt: skip
    assert config.actuator_inputs == 2
    targets = make_targets(data, norm, "components", actuator_inputs=2)
    assert tuple(targets["actuators"].shape) == (60, NUM_ACTUATOR_FEATURES + NUM_MOTION_FEATURES)
    unknown = dataclasses.replace(data, time_index=np.arange(60) % 10 * 4, actuator_change=None)
    assert unknown.actuator_change is None  # every fourth step only: not derivable
    with pytest.raises(ValueError, match="does not know"):
        make_targets(unknown, norm, "components", actuator_inputs=2)
    train_estimator(data, config, tmp_path / "m.pt", progress=False)
    estimator = LearnedEstimator(tmp_path / "m.pt")
    assert estimator.uses_actuator_motion
    assert np.isfinite(evaluate(estimator, data)["tip_position_error_mm"]["mean"])


def test_cli_flag_reaches_the_checkpoint_and_is_conv1d_only(data, tmp_path: Path, capsys) -> None:
    path = tmp_path / "d.npz"
    data.save(path)
    out = tmp_path / "cli.pt"
    argv = ["--kind", "conv1d", "--data", str(path), "--out", str(out), "--epochs", "1"]
    assert main_train([*argv, "--actuator-inputs", "--no-progress", "--threads", "1"]) == 0
    assert LearnedEstimator(out).uses_actuators
    assert not LearnedEstimator(out).uses_actuator_motion
    assert main_train([*argv, "--actuator-motion", "--no-progress", "--threads", "1"]) == 0
    assert LearnedEstimator(out).uses_actuator_motion
    fc = [*argv[2:], "--kind", "fc", "--actuator-inputs"]  # the later --kind wins
    with pytest.raises(SystemExit) as error:
        main_train(fc)
    assert error.value.code == 2
    assert "--actuator-inputs is for --kind conv1d" in capsys.readouterr().err


class Recording(Estimator):
    """Reads the actuators; records what it was given (the oracle's estimate otherwise)."""

    name = "recording"
    uses_actuators = True

    def __init__(self, num_nodes: int, motion: bool = False) -> None:
        super().__init__(num_nodes)
        self.uses_actuator_motion = motion
        self.oracle = OracleEstimator(num_nodes)
        self.seen: list[np.ndarray] = []

    def estimate(self, strains_ue, truth=None, actuators=None) -> Estimate:
        self.seen.append(self.checked_actuators(actuators, np.atleast_2d(strains_ue).shape[0]))
        if truth is None:  # outside an env: the model-based estimate
            return registry.make_estimator("model", self.num_nodes).estimate(strains_ue)
        return self.oracle.estimate(strains_ue, truth)


class OldStyle(Estimator):
    """An estimator written before the actuator state existed: no ``actuators`` argument."""

    name = "old_style"

    def estimate(self, strains_ue, truth=None) -> Estimate:
        return registry.make_estimator("model", self.num_nodes).estimate(strains_ue)


def test_kalman_and_the_metrics_pass_the_actuators_through(data) -> None:
    base = Recording(M)
    smoothed = KalmanSmoothedEstimator(
        base,
        ResidualStats(np.full((M, 2), 0.25), 1e-4, 4.0),
        node_arc_mm=np.asarray(LAYOUT.axial_positions_mm),
        tip_arc_mm=LAYOUT.tube_length_mm,
    )
    assert smoothed.uses_actuators
    with pytest.raises(ValueError, match="actuators"):
        smoothed.estimate(data.strains_ue[:1])
    smoothed.reset()
    smoothed.estimate_with_actuators(data.strains_ue[:1], data.actuators[:1])
    np.testing.assert_array_equal(base.seen[-1], data.actuators[:1])
    base.seen.clear()
    estimate_rows(base, data, slice(3, 9))
    np.testing.assert_array_equal(base.seen[-1], data.actuators[3:9])
    moving = Recording(M, motion=True)  # the metrics hand the change over too
    estimate_rows(moving, data, slice(3, 9))
    np.testing.assert_array_equal(moving.seen[-1], data.actuator_rows()[3:9])
    assert KalmanSmoothedEstimator(
        moving,
        ResidualStats(np.full((M, 2), 0.25), 1e-4, 4.0),
        node_arc_mm=np.asarray(LAYOUT.axial_positions_mm),
        tip_arc_mm=LAYOUT.tube_length_mm,
    ).uses_actuator_motion
    # an estimator without the argument is called as before
    assert isinstance(
        OldStyle(M).estimate_with_actuators(data.strains_ue[:2], data.actuators[:2]), Estimate
    )


@pytest.mark.parametrize("motion", [False, True], ids=["state", "motion"])
def test_the_env_hands_over_the_scopes_actuator_state(monkeypatch, motion: bool) -> None:
    """The single env and the vector env's shared call pass each scope's state now (and its
    change over the last control step: zero after a reset)."""
    import gymnasium as gym

    import fbg_env  # noqa: F401

    made: list[Recording] = []

    def factory(num_nodes: int, **_: object) -> Estimator:
        made.append(Recording(num_nodes, motion=motion))
        return made[-1]

    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))
    registry.register_estimator("recording_test", factory)
    env = gym.make("FBGUreteroscope-v0", estimator="recording_test")
    env.reset(seed=0)
    start = env.unwrapped.sim.actuators.as_array()
    env.step(np.array([1.0, 0.5, -0.5]))
    now = env.unwrapped.sim.actuators.as_array()
    assert np.abs(now - start).min() > 0  # every actuator moved
    seen = made[-1].seen
    expected = np.concatenate([now, now - start]) if motion else now
    np.testing.assert_array_equal(seen[-1], [expected])
    if motion:
        np.testing.assert_array_equal(seen[0], [np.concatenate([start, np.zeros(3)])])
        env.step(np.array([1.0, 0.5, -0.5]))  # the state before this step is not the start
        env.reset(seed=1)  # a reset after steps: no change carried over from the last episode
        np.testing.assert_array_equal(seen[-1][0, 3:], np.zeros(3))
    env.close()
    vector = gym.make_vec(
        "FBGUreteroscope-v0", num_envs=3, vectorization_mode="vector_entry_point",
        estimator="recording_test",
    )  # fmt: skip
    vector.reset(seed=1)
    before = vector.unwrapped.physics.actuator_rows([0, 1, 2])
    vector.step(np.array([[1.0, 0.0, 0.5], [0.5, -1.0, 0.0], [0.0, 1.0, -1.0]]))
    rows = vector.unwrapped.physics.actuator_rows([0, 1, 2])
    expected = np.hstack([rows, rows - before]) if motion else rows
    np.testing.assert_array_equal(vector.unwrapped.shared_estimator.seen[-1], expected)
    vector.close()
