"""A Conv1D that reads the actuator state beside the strains: features, network, compiled path,
training, checkpoint, Kalman wrapper, metrics and the env's calls."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators import registry
from estimators.actuator_inputs import NUM_ACTUATOR_FEATURES, actuator_features
from estimators.evaluation.metrics import estimate_rows, evaluate
from estimators.interface import Estimate, Estimator
from estimators.kalman import KalmanSmoothedEstimator
from estimators.learned import LearnedEstimator
from estimators.networks import build_network, resolve_hyperparameters
from estimators.normalization import Normalization
from estimators.oracle import OracleEstimator
from estimators.residual_stats import ResidualStats, residual_variances
from estimators.training import TrainConfig, main_train, train_estimator
from fbg_env.sim.scope_config import ScopeConfig

M = LAYOUT.num_samples
SIZES = {"channels": [4, 8, 16], "kernel_size": 3, "actuator_inputs": 1}
FIELDS = ("curvature_per_m", "bend_direction_rad", "force_distribution_n", "force_n", "tip_mm")


@pytest.fixture(scope="module")
def data():
    """Synthetic strains with actuator states spread over their ranges (seeded)."""
    dataset = make_dataset(60, seed=5)
    rng = np.random.default_rng(6)
    low, high = ScopeConfig().insertion_range_mm
    actuators = np.column_stack(
        [rng.uniform(low, high, 60), rng.uniform(-np.pi, np.pi, 60), rng.uniform(-4.0, 4.0, 60)]
    )
    return dataclasses.replace(dataset, actuators=actuators)


@pytest.fixture(scope="module")
def norm(data) -> Normalization:
    return Normalization.fit(data)


def random_net(seed: int = 3):
    torch.manual_seed(seed)
    net = build_network("conv1d", M, "components", **SIZES)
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


def test_the_option_is_off_by_default_and_checked() -> None:
    plain = resolve_hyperparameters("conv1d", {})
    assert resolve_hyperparameters("conv1d", {"actuator_inputs": 0}) == plain  # off reads as before
    assert resolve_hyperparameters("conv1d", {"actuator_inputs": 1})["actuator_inputs"] == 1
    with pytest.raises(ValueError, match="0 or 1"):
        resolve_hyperparameters("conv1d", {"actuator_inputs": 2})
    with pytest.raises(ValueError, match="actuator_inputs"):
        resolve_hyperparameters("fc", {"actuator_inputs": 1})
    assert not build_network("conv1d", M, "components").uses_actuators
    net = build_network("conv1d", M, "components", **SIZES)
    assert net.uses_actuators
    with pytest.raises(ValueError, match="actuators"):
        net(torch.zeros(2, M))


def test_the_estimate_depends_on_the_actuators(data, norm) -> None:
    """Moving only the insertion moves the estimate: the state reaches the outputs."""
    estimator = LearnedEstimator.from_parts(random_net(), norm, LAYOUT, "conv1d").freeze()
    states = data.actuators[:4].copy()
    a = estimator.estimate(data.strains_ue[:4], actuators=states)
    states[:, 0] += 20.0
    b = estimator.estimate(data.strains_ue[:4], actuators=states)
    assert np.abs(a.force_distribution_n - b.force_distribution_n).max() > 1e-4
    assert np.abs(a.tip_mm - b.tip_mm).max() > 1e-3


def test_compiled_path_matches_torch_and_rows_keep_their_bits(data, norm) -> None:
    net = random_net(seed=4)
    torch_path = LearnedEstimator.from_parts(net, norm, LAYOUT, "conv1d")
    compiled = LearnedEstimator.from_parts(net, norm, LAYOUT, "conv1d").freeze()
    strains = data.strains_ue[:16].copy()
    strains[2, 5] = np.nan
    states = data.actuators[:16]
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
        with pytest.raises(ValueError, match=r"actuators \(B, 3\)"):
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


def test_cli_flag_reaches_the_checkpoint_and_is_conv1d_only(data, tmp_path: Path, capsys) -> None:
    path = tmp_path / "d.npz"
    data.save(path)
    out = tmp_path / "cli.pt"
    argv = ["--kind", "conv1d", "--data", str(path), "--out", str(out), "--epochs", "1"]
    assert main_train([*argv, "--actuator-inputs", "--no-progress", "--threads", "1"]) == 0
    assert LearnedEstimator(out).uses_actuators
    fc = [*argv[2:], "--kind", "fc", "--actuator-inputs"]  # the later --kind wins
    with pytest.raises(SystemExit) as error:
        main_train(fc)
    assert error.value.code == 2
    assert "--actuator-inputs is for --kind conv1d" in capsys.readouterr().err


class Recording(Estimator):
    """Reads the actuators; records what it was given (the oracle's estimate otherwise)."""

    name = "recording"
    uses_actuators = True

    def __init__(self, num_nodes: int) -> None:
        super().__init__(num_nodes)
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
    # an estimator without the argument is called as before
    assert isinstance(
        OldStyle(M).estimate_with_actuators(data.strains_ue[:2], data.actuators[:2]), Estimate
    )


def test_the_env_hands_over_the_scopes_actuator_state(monkeypatch) -> None:
    """The single env and the vector env's shared call pass each scope's state now."""
    import gymnasium as gym

    import fbg_env  # noqa: F401

    made: list[Recording] = []

    def factory(num_nodes: int, **_: object) -> Estimator:
        made.append(Recording(num_nodes))
        return made[-1]

    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))
    registry.register_estimator("recording_test", factory)
    env = gym.make("FBGUreteroscope-v0", estimator="recording_test")
    env.reset(seed=0)
    env.step(np.array([1.0, 0.5, -0.5]))
    a = env.unwrapped.sim.actuators
    np.testing.assert_array_equal(made[-1].seen[-1], [[a.insertion_mm, a.roll_rad, a.bend_rad]])
    env.close()
    vector = gym.make_vec(
        "FBGUreteroscope-v0", num_envs=3, vectorization_mode="vector_entry_point",
        estimator="recording_test",
    )  # fmt: skip
    vector.reset(seed=1)
    vector.step(np.array([[1.0, 0.0, 0.5], [0.5, -1.0, 0.0], [0.0, 1.0, -1.0]]))
    rows = vector.unwrapped.physics.actuator_rows([0, 1, 2])
    np.testing.assert_array_equal(vector.unwrapped.shared_estimator.seen[-1], rows)
    vector.close()
