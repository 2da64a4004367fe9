"""estimators.registry: the real factories behind make_estimator, the +kalman names, the errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from synthetic_strains import LAYOUT, make_dataset

import estimators.registry as registry
from estimators.checkpoints import save_checkpoint
from estimators.kalman import KalmanSmoothedEstimator, ResidualStats
from estimators.learned import LearnedEstimator
from estimators.model_based import ModelBasedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization
from estimators.oracle import OracleEstimator
from estimators.registry import available_estimators, make_estimator, register_estimator
from fbg_env.sensing.fiber_layout import FiberLayout


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    net = build_network("fc", LAYOUT.num_samples, hidden_sizes=[4])
    norm = Normalization.fit(make_dataset(40, seed=1))
    config = {"kind": "fc", "head": "paper", "hyperparameters": {"hidden_sizes": [4]}}
    path = tmp_path_factory.mktemp("ckpt") / "fc.pt"
    return save_checkpoint(path, net.state_dict(), config, norm.to_dict(), LAYOUT, {})


def test_oracle_and_model_factories() -> None:
    oracle = make_estimator("oracle")
    assert isinstance(oracle, OracleEstimator) and oracle.name == "oracle"
    assert oracle.num_nodes == 40
    model = make_estimator("model", num_nodes=30, layout=FiberLayout(num_samples=30))
    assert isinstance(model, ModelBasedEstimator) and model.name == "model"
    assert model.num_nodes == 30
    assert make_estimator("model", num_nodes=30).num_nodes == 30  # default layout of 30 samples
    with pytest.raises(ValueError, match=r"^model: layout has 40 samples, need 30$"):
        make_estimator("model", num_nodes=30, layout=FiberLayout())


def test_learned_factory_loads_the_given_or_the_shipped_checkpoint(tiny_checkpoint) -> None:
    learned = make_estimator("fc", checkpoint=tiny_checkpoint)
    assert isinstance(learned, LearnedEstimator) and learned.name == "fc"
    assert learned.estimate(np.zeros(40)).batch_size == 1
    with pytest.raises(ValueError, match=r"^fc: checkpoint has 40 nodes, need 30$"):
        make_estimator("fc", num_nodes=30, checkpoint=tiny_checkpoint)
    shipped = make_estimator("lstm")
    assert isinstance(shipped, LearnedEstimator) and shipped.name == "lstm"
    assert shipped.kind == "lstm"


def test_a_missing_checkpoint_says_how_to_train_one(tmp_path: Path) -> None:
    missing = tmp_path / "conv1d.pt"
    with pytest.raises(ValueError, match=r"^conv1d: no checkpoint at .*conv1d\.pt; train one with"):
        make_estimator("conv1d", checkpoint=missing)
    with pytest.raises(ValueError, match=r"`fbg train-estimator --kind conv1d --out .*conv1d\.pt`"):
        make_estimator("conv1d", checkpoint=missing)
    with pytest.raises(ValueError, match=r"--kind conv1d --head components --data data/kidney"):
        make_estimator("conv1d_kidney", checkpoint=missing)
    assert set(registry._TRAIN_FLAGS) == set(registry.LEARNED_KINDS)


def test_kalman_names_wrap_the_base_with_its_residuals() -> None:
    smoothed = make_estimator("model+kalman", dt_s=0.1)
    assert isinstance(smoothed, KalmanSmoothedEstimator)
    assert smoothed.name == "model+kalman" and smoothed.base.name == "model"
    assert isinstance(smoothed.base, ModelBasedEstimator) and smoothed.dt_s == 0.1
    shipped = ResidualStats.load(registry.residuals_path("model"))
    np.testing.assert_array_equal(
        smoothed.residuals.curvature_vector_var, shipped.curvature_vector_var
    )
    np.testing.assert_allclose(smoothed.node_arc_mm, FiberLayout().axial_positions_mm)
    assert smoothed.tip_arc_mm == FiberLayout().tube_length_mm
    oracle = make_estimator("oracle+kalman")
    assert isinstance(oracle.base, OracleEstimator) and oracle.dt_s == 0.05
    # the oracle is smoothed with a vanishing noise: the filter passes it through
    np.testing.assert_array_equal(oracle.residuals.curvature_vector_var, 1e-9)
    assert oracle.residuals.force_var == 1e-9 and oracle.residuals.location_var == 1e-9


def test_available_names_are_the_factories_with_their_files() -> None:
    names = available_estimators()
    assert names[:2] == ("oracle", "model")
    for kind in registry.LEARNED_KINDS:
        assert (kind in names) == registry.checkpoint_path(kind).exists()
    assert "oracle+kalman" in names
    for base in ("model", *registry.LEARNED_KINDS):
        expected = base in names and registry.residuals_path(base).exists()
        assert (f"{base}+kalman" in names) == expected
    for name in names:
        assert make_estimator(name).name == name


def test_unknown_names_and_bad_registrations_fail_clearly(monkeypatch) -> None:
    for name in ("nope", "nope+kalman", "oracle+smooth"):
        with pytest.raises(
            ValueError, match=rf"^unknown estimator '{re.escape(name)}'; valid names: oracle"
        ):
            make_estimator(name)
    for bad in ("", "a+b"):
        with pytest.raises(ValueError, match="non-empty and have no '\\+'"):
            register_estimator(bad, lambda num_nodes, **_: OracleEstimator(num_nodes))
    received = {}

    def factory(num_nodes, **kwargs):
        received.update(kwargs, num_nodes=num_nodes)
        return OracleEstimator(num_nodes)

    monkeypatch.setitem(registry._FACTORIES, "custom", factory)
    assert make_estimator("custom", num_nodes=12, option=3).name == "custom"
    assert received == {"num_nodes": 12, "option": 3}
    assert "custom" in available_estimators() and "custom+kalman" not in available_estimators()
    with pytest.raises(ValueError, match="unknown estimator 'custom\\+kalman'"):
        make_estimator("custom+kalman")


def test_register_estimator_adds_a_name(monkeypatch) -> None:
    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))
    register_estimator("mine", lambda num_nodes, **_: OracleEstimator(num_nodes))
    assert isinstance(make_estimator("mine"), OracleEstimator)


def test_sweeps_leave_out_the_one_device_reference_networks() -> None:
    from estimators.registry import CONTROL_EXPERIMENTS, IN_SITU, ONE_DEVICE, default_estimators

    defaults = default_estimators()
    assert set(defaults) <= set(available_estimators())
    for name in available_estimators():
        base = name.removesuffix("+kalman")
        left_out = (*ONE_DEVICE, *IN_SITU, *CONTROL_EXPERIMENTS)
        assert (name in defaults) == (base not in left_out), name
    assert "oracle" in defaults and "model" in defaults
    # the in-situ networks say so (the env runs the routine for them), and only they
    for name in available_estimators():
        base = name.removesuffix("+kalman")
        if base in registry.LEARNED_KINDS:
            assert make_estimator(name).in_situ_strains == (base in IN_SITU), name


def test_each_shipped_checkpoint_was_trained_with_its_registered_flags() -> None:
    """The registry's ``fbg train-estimator`` flags of every shipped network name the recipe its
    checkpoint records (encoder, head, loss weights), so the hint and the README's command make
    that network and not another."""
    from estimators.checkpoints import load_checkpoint
    from estimators.networks import DEFAULT_HYPERPARAMETERS
    from estimators.training.cli import build_parser

    shipped = [kind for kind in registry.LEARNED_KINDS if registry.checkpoint_path(kind).exists()]
    assert "conv1d_kidney_location" in shipped
    for kind in shipped:
        flags = registry._TRAIN_FLAGS[kind].split()
        if "--data" not in flags:
            flags += ["--data", "data/static.npz"]
        args = build_parser().parse_args([*flags, "--out", "x.pt"])
        config = load_checkpoint(registry.checkpoint_path(kind))["config"]
        assert (config["kind"], config["head"]) == (args.kind, args.head), kind
        assert config["shape_weight"] == args.shape_weight, kind
        assert config.get("location_weight", 0.0) == args.location_weight, kind
        assert config.get("force_target", "dominant") == args.force_target, kind
        assert config.get("sigma_nodes", 3.0) == args.sigma_nodes, kind
        assert config.get("lr_schedule", "constant") == args.lr_schedule, kind
        if args.lr_schedule == "cosine":  # the epochs are part of its schedule
            assert config["max_epochs"] == args.epochs, kind
        in_situ = load_checkpoint(registry.checkpoint_path(kind)).get("in_situ_strains", False)
        assert in_situ == ("in_situ" in args.data[0].name), kind
        default = DEFAULT_HYPERPARAMETERS["conv1d"]["kernel_size"]
        kernel = default if args.kernel_size is None else args.kernel_size
        if config["kind"] == "conv1d":
            assert config["hyperparameters"]["kernel_size"] == kernel, kind
        level = 2 if args.actuator_motion else int(args.actuator_inputs)
        assert config["hyperparameters"].get("actuator_inputs", 0) == level, kind
        estimator = make_estimator(kind)
        assert (estimator.uses_actuators, estimator.uses_actuator_motion) == (level > 0, level == 2)
