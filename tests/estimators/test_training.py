"""Training: the loss falls, seeds reproduce weights, resuming continues bit-for-bit, CLI errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import make_dataset

from estimators.checkpoints import load_checkpoint
from estimators.data import StrainDataset
from estimators.learned import LearnedEstimator
from estimators.normalization import Normalization
from estimators.training import (
    TrainConfig,
    latest_path,
    main_train,
    make_targets,
    train_estimator,
)
from estimators.training.targets import location_divergence, loss_terms

# One thread: on a loaded machine two spinning OpenMP threads make tiny steps ~5x slower.
TINY = TrainConfig(
    kind="fc",
    hyperparameters={"hidden_sizes": [16, 16]},
    batch_size=32,
    max_epochs=3,
    seed=1,
    num_threads=1,
)


@pytest.fixture(scope="module")
def data():
    return make_dataset(200, seed=2)


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model_state"]


def assert_same_weights(a: Path, b: Path) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for key in wa:
        torch.testing.assert_close(wa[key], wb[key], rtol=0, atol=0)


def test_loss_falls_and_the_checkpoint_is_usable(data, tmp_path: Path) -> None:
    config = dataclasses.replace(
        TINY, kind="conv1d", hyperparameters={"channels": [8, 16, 16]}, max_epochs=12, lr=5e-3
    )
    result = train_estimator(data, config, tmp_path / "c.pt", progress=False)
    assert result.best_val_loss < 0.5 * result.initial_val_loss
    assert result.epochs_run == 12 and len(result.history) == 12 and result.start_epoch == 0
    assert result.num_train + result.num_val == len(data) and result.num_val == 40
    assert not latest_path(tmp_path / "c.pt").exists()
    estimator = LearnedEstimator(tmp_path / "c.pt")
    assert estimator.metrics["tip_position_error_mm"]["mean"] == pytest.approx(
        result.metrics["tip_position_error_mm"]["mean"]
    )
    assert np.isfinite(estimator.estimate(data.strains_ue[:5]).tip_mm).all()


def test_same_seed_same_weights_other_seed_other_weights(data, tmp_path: Path) -> None:
    train_estimator(data, TINY, tmp_path / "a.pt", progress=False)
    train_estimator(data, TINY, tmp_path / "b.pt", progress=False)
    assert_same_weights(tmp_path / "a.pt", tmp_path / "b.pt")
    train_estimator(data, dataclasses.replace(TINY, seed=2), tmp_path / "c.pt", progress=False)
    wa, wc = weights(tmp_path / "a.pt"), weights(tmp_path / "c.pt")
    assert any(not torch.equal(wa[k], wc[k]) for k in wa)


def test_resume_continues_from_the_saved_epoch(data, tmp_path: Path) -> None:
    four = dataclasses.replace(
        TINY, max_epochs=4, kind="lstm", hyperparameters={"hidden_size": 4, "num_layers": 1}
    )
    train_estimator(data, four, tmp_path / "full.pt", progress=False)
    two = dataclasses.replace(four, max_epochs=2)
    first = train_estimator(data, two, tmp_path / "part.pt", progress=False, keep_latest=True)
    assert first.epochs_run == 2 and latest_path(tmp_path / "part.pt").is_file()
    assert load_checkpoint(latest_path(tmp_path / "part.pt"))["epoch"] == 2
    second = train_estimator(data, four, tmp_path / "part.pt", progress=False)
    assert second.start_epoch == 2 and second.epochs_run == 4
    assert [h["epoch"] for h in second.history] == [1, 2, 3, 4]
    assert_same_weights(tmp_path / "full.pt", tmp_path / "part.pt")


def test_resume_refuses_another_config(data, tmp_path: Path) -> None:
    train_estimator(data, TINY, tmp_path / "x.pt", progress=False, keep_latest=True)
    with pytest.raises(ValueError, match=r"lr: 0\.002 -> 0\.01"):
        train_estimator(data, dataclasses.replace(TINY, lr=0.01), tmp_path / "x.pt", progress=False)
    result = train_estimator(
        data, dataclasses.replace(TINY, lr=0.01), tmp_path / "x.pt", resume=False, progress=False
    )
    assert result.start_epoch == 0


def test_targets_follow_the_paper(data) -> None:
    norm = Normalization.fit(data)
    t = make_targets(data, norm, "paper")
    row = int(np.flatnonzero(data.contact)[0])
    peak = int(torch.argmax(t["force_distribution"][row]))
    arcs = data.node_arc_mm
    assert abs(arcs[peak] - data.force_location_mm[row]) <= 0.5 * np.diff(arcs).mean() + 1e-9
    assert float(t["force_distribution"].max()) <= 1.0 and float(t["curvature"].min()) >= 0.0
    no_contact = ~data.contact
    assert torch.all(t["force_distribution"][torch.from_numpy(no_contact)] == 0)
    components = make_targets(data, norm, "components")["components"]
    assert components.shape == (len(data), data.num_nodes, 2) and components.abs().max() <= 1


def _gaussians(peaks: list[int], scales: list[float], nodes: int = 40) -> torch.Tensor:
    arcs = torch.arange(nodes, dtype=torch.float32)
    return torch.stack(
        [s * torch.exp(-((arcs - p) ** 2) / 18.0) for p, s in zip(peaks, scales, strict=True)]
    )


def test_location_divergence_scores_where_not_how_much() -> None:
    target = _gaussians([10, 25, 5], [0.02, 0.4, 0.0])  # the last row has no contact
    # The right places at other magnitudes: zero, however small the target force.
    same_places = _gaussians([10, 25, 5], [0.5, 0.01, 0.3])
    assert float(location_divergence(same_places, target)) == pytest.approx(0.0, abs=1e-6)
    # A 30 mN contact put 6 nodes off costs as much as a 0.4 N one put 6 nodes off.
    small_off = location_divergence(_gaussians([16], [0.02]), target[:1])
    large_off = location_divergence(_gaussians([31], [0.4]), target[1:2])
    assert float(small_off) == pytest.approx(float(large_off), rel=1e-2)  # edges differ a little
    assert float(small_off) > 0.5
    # Farther off costs more; the row without contact is ignored.
    farther = location_divergence(_gaussians([22, 25, 30], [0.02, 0.4, 0.9]), target)
    nearer = location_divergence(_gaussians([13, 25, 30], [0.02, 0.4, 0.9]), target)
    assert float(farther) > float(nearer) > 0.0
    # No row with contact: zero, and still part of the graph.
    predicted = _gaussians([3], [0.2]).requires_grad_()
    empty = location_divergence(predicted, torch.zeros(1, 40))
    empty.backward()
    assert float(empty.detach()) == 0.0 and predicted.grad is not None


def test_location_weight_adds_its_term_only_when_set(data) -> None:
    norm = Normalization.fit(data)
    targets = make_targets(data, norm, "paper")
    torch.manual_seed(0)
    outputs = {
        key: torch.rand_like(targets[key])
        for key in ("curvature", "direction", "force_distribution", "force_magnitude")
    }
    base, terms = loss_terms(outputs, targets, TINY)
    assert "force_location" not in terms
    weighted, weighted_terms = loss_terms(
        outputs, targets, dataclasses.replace(TINY, location_weight=0.25)
    )
    expected = location_divergence(outputs["force_distribution"], targets["force_distribution"])
    assert float(weighted_terms["force_location"]) == pytest.approx(float(expected))
    assert float(weighted - base) == pytest.approx(0.25 * float(expected), rel=1e-5)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="kind"):
        TrainConfig(kind="transformer")
    with pytest.raises(ValueError, match="hidden"):
        TrainConfig(kind="fc", hyperparameters={"hidden": [3]})
    with pytest.raises(ValueError, match="val_fraction"):
        TrainConfig(val_fraction=1.0)
    with pytest.raises(ValueError, match="location_weight must be >= 0"):
        TrainConfig(location_weight=-0.1)
    # Checkpoints saved before the field existed load with its default (off).
    old = {k: v for k, v in TINY.to_dict().items() if k != "location_weight"}
    assert TrainConfig.from_dict(old).location_weight == 0.0
    with pytest.raises(ValueError, match="unknown keys"):
        TrainConfig.from_dict({"kind": "fc", "epochs": 3})
    assert TrainConfig.from_dict(TINY.to_dict()) == TINY


def test_cli_trains_and_reports_clear_errors(data, tmp_path: Path, capsys) -> None:
    path = data.save(tmp_path / "d.npz")
    out = tmp_path / "cli.pt"
    assert (
        main_train(
            [
                "--kind",
                "fc",
                "--data",
                str(path),
                "--out",
                str(out),
                "--epochs",
                "1",
                "--seed",
                "3",
                "--no-progress",
                "--threads",
                "1",
                "--shape-weight",
                "4",
                "--location-weight",
                "0.5",
            ]
        )
        == 0
    )
    assert '"epochs_run": 1' in capsys.readouterr().out and out.is_file()
    config = load_checkpoint(out)["config"]
    assert config["shape_weight"] == 4.0 and config["location_weight"] == 0.5  # flags reach it
    with pytest.raises(SystemExit):
        main_train(["--kind", "fc", "--data", str(path), "--out", str(out), "--shape-weight", "-1"])
    assert "shape_weight must be >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main_train(["--kind", "fc", "--data", str(tmp_path / "none.npz"), "--out", str(out)])
    assert exit_info.value.code == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(SystemExit):
        main_train(["--kind", "fc", "--data", str(tmp_path / "junk.npz"), "--out", str(out)])
    assert "corrupt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train(["--kind", "gru", "--data", str(path), "--out", str(out)])
    with pytest.raises(SystemExit):
        main_train(["--kind", "fc", "--data", str(path), "--out", str(out), "--kernel-size", "5"])
    assert "--kernel-size is for --kind conv1d" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main_train(
            ["--kind", "conv1d", "--data", str(path), "--out", str(out), "--kernel-size", "2"]
        )
    assert "must be odd" in capsys.readouterr().err


def test_cli_kernel_size_reaches_the_network(data, tmp_path: Path) -> None:
    """``--kernel-size 5`` trains a Conv1D whose convolutions are 5 wide, recorded in the
    checkpoint's config (the shipped ``*_k5`` networks)."""
    path = data.save(tmp_path / "d.npz")
    out = tmp_path / "k5.pt"
    args = ["--kind", "conv1d", "--data", str(path), "--out", str(out), "--epochs", "1"]
    assert main_train([*args, "--kernel-size", "5", "--no-progress", "--threads", "1"]) == 0
    saved = load_checkpoint(out)
    assert saved["config"]["hyperparameters"]["kernel_size"] == 5
    weights = [v for k, v in saved["model_state"].items() if k.endswith("weight") and v.ndim == 3]
    assert weights and all(w.shape[-1] == 5 for w in weights)


def test_cli_force_target_reaches_the_loss(data, tmp_path: Path, capsys) -> None:
    """``--force-target contacts`` trains on every recorded contact (the config says so and a
    second contact changes the weights); a data set without the columns is refused.
    ``--sigma-nodes`` reaches the config and is checked there."""
    forces = data.contact_forces_n.copy()
    places = data.contact_arcs_mm.copy()
    second = data.contact & (data.force_location_mm > 60.0)
    forces[second, 1] = 0.5 * data.force_n[second]
    places[second, 1] = data.force_location_mm[second] - 40.0
    recorded = StrainDataset(
        **data._rows(),
        node_arc_mm=data.node_arc_mm,
        metadata=data.metadata,
        contact_forces_n=forces,
        contact_arcs_mm=places,
    )
    path = recorded.save(tmp_path / "contacts.npz")
    base = ["--kind", "fc", "--data", str(path), "--epochs", "1", "--no-progress"]
    for target in ("dominant", "contacts"):
        out = tmp_path / f"{target}.pt"
        assert main_train([*base, "--out", str(out), "--force-target", target]) == 0
        assert load_checkpoint(out)["config"]["force_target"] == target
        assert load_checkpoint(out)["config"]["sigma_nodes"] == 3.0
    narrow = tmp_path / "narrow.pt"
    assert main_train([*base, "--out", str(narrow), "--sigma-nodes", "1.5"]) == 0
    assert load_checkpoint(narrow)["config"]["sigma_nodes"] == 1.5
    with pytest.raises(SystemExit):
        main_train([*base, "--out", str(narrow), "--sigma-nodes", "0", "--no-resume"])
    assert "sigma_nodes must be > 0" in capsys.readouterr().err
    a, b = weights(tmp_path / "dominant.pt"), weights(tmp_path / "contacts.pt")
    assert any(not torch.equal(a[k], b[k]) for k in a)
    old = data.save(tmp_path / "old.npz")
    with pytest.raises(SystemExit):
        main_train(
            [
                "--kind",
                "fc",
                "--data",
                str(old),
                "--out",
                str(tmp_path / "x.pt"),
                "--force-target",
                "contacts",
                "--no-progress",
            ]
        )
    assert "regenerate it" in capsys.readouterr().err


def test_a_network_trained_on_in_situ_strains_says_so(data, tmp_path: Path) -> None:
    """The checkpoint records whether its strains came through the in-situ calibration routine
    (the data set's generator setting); the loaded estimator and its Kalman wrapper expose it,
    so the env knows to run the routine."""
    from estimators.kalman import KalmanSmoothedEstimator
    from estimators.residual_stats import ResidualStats

    generator = {**data.metadata.get("generator", {}), "in_situ": True}
    metadata = {**data.metadata, "generator": generator}
    flagged = StrainDataset(**data._rows(), node_arc_mm=data.node_arc_mm, metadata=metadata)
    config = TrainConfig(kind="fc", max_epochs=1, num_threads=1)
    for dataset, expected in ((data, False), (flagged, True)):
        out = tmp_path / f"{expected}.pt"
        train_estimator(dataset, config, out, progress=False)
        assert load_checkpoint(out)["in_situ_strains"] is expected
        network = LearnedEstimator(out)
        assert network.in_situ_strains is expected
        residuals = ResidualStats(np.full((network.num_nodes, 2), 1.0), 0.01, 4.0, 10)
        assert KalmanSmoothedEstimator(network, residuals).in_situ_strains is expected
    mixed = StrainDataset.concatenate([flagged, data])
    with pytest.raises(ValueError, match="with and without the in-situ"):
        train_estimator(mixed, config, tmp_path / "mixed.pt", progress=False)


def test_cosine_schedule_values_and_validation() -> None:
    cosine = TrainConfig(lr=0.01, lr_schedule="cosine", max_epochs=4)
    assert cosine.learning_rate(0, 10) == 0.01
    assert cosine.learning_rate(20, 10) == pytest.approx(0.005, rel=1e-12)  # half-way
    assert cosine.learning_rate(10, 10) == pytest.approx(0.01 * (1 + np.cos(np.pi / 4)) / 2)
    assert cosine.learning_rate(40, 10) == 0.0 and cosine.learning_rate(50, 10) == 0.0
    assert TrainConfig(lr=0.01).learning_rate(39, 10) == 0.01  # constant: the paper's
    with pytest.raises(ValueError, match="learning_rate: steps_per_epoch must be"):
        cosine.learning_rate(0, 0)
    with pytest.raises(ValueError, match="learning_rate: step must be"):
        cosine.learning_rate(-1, 10)
    with pytest.raises(ValueError, match=r"TrainConfig\.lr_schedule must be one of"):
        TrainConfig(lr_schedule="step")
    # Checkpoints saved before the field existed load with the paper's constant rate.
    old = {k: v for k, v in TINY.to_dict().items() if k != "lr_schedule"}
    assert TrainConfig.from_dict(old).lr_schedule == "constant"
    assert "max_epochs" in TINY.resumable_changes()
    assert "max_epochs" not in cosine.resumable_changes()


def test_cosine_schedule_sets_every_batchs_rate(data, tmp_path: Path, monkeypatch) -> None:
    """The optimizer steps at the schedule's rate of each batch, over the whole run; the
    constant schedule leaves Adam's rate alone."""
    seen: list[float] = []
    step = torch.optim.Adam.step

    def recording(self, *args, **kwargs):
        seen.append(self.param_groups[0]["lr"])
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", recording)
    cosine = dataclasses.replace(TINY, lr_schedule="cosine", lr=0.004, max_epochs=3)
    train_estimator(data, cosine, tmp_path / "cos.pt", progress=False)
    per_epoch = -(-160 // TINY.batch_size)  # 160 training rows, batches of 32
    assert len(seen) == 3 * per_epoch
    assert seen == [cosine.learning_rate(k, per_epoch) for k in range(3 * per_epoch)]
    assert seen[0] == 0.004 and 0.0 < seen[-1] < 0.004 * 0.02  # the last of 15 batches
    seen.clear()
    train_estimator(data, TINY, tmp_path / "const.pt", progress=False)
    assert set(seen) == {TINY.lr}
    cos_weights, const_weights = weights(tmp_path / "cos.pt"), weights(tmp_path / "const.pt")
    assert any(not torch.equal(cos_weights[k], const_weights[k]) for k in cos_weights)


def test_cosine_resume_continues_the_schedule(data, tmp_path: Path, monkeypatch) -> None:
    """A cosine run interrupted after its second epoch resumes bit for bit; changing its epochs
    (its schedule) on resume is refused, as any other setting is."""
    import estimators.training.loop as loop

    four = dataclasses.replace(TINY, lr_schedule="cosine", max_epochs=4)
    train_estimator(data, four, tmp_path / "full.pt", progress=False)
    save = loop.save_checkpoint
    calls = []

    def interrupted(*args, **kwargs):
        save(*args, **kwargs)
        calls.append(args[0])
        if len(calls) == 2:  # the latest state after epoch 2
            raise KeyboardInterrupt

    monkeypatch.setattr(loop, "save_checkpoint", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_estimator(data, four, tmp_path / "part.pt", progress=False)
    monkeypatch.setattr(loop, "save_checkpoint", save)
    assert load_checkpoint(latest_path(tmp_path / "part.pt"))["epoch"] == 2
    with pytest.raises(ValueError, match=r"max_epochs: 4 -> 6"):
        train_estimator(data, dataclasses.replace(four, max_epochs=6), tmp_path / "part.pt")
    resumed = train_estimator(data, four, tmp_path / "part.pt", progress=False)
    assert resumed.start_epoch == 2 and resumed.epochs_run == 4
    assert_same_weights(tmp_path / "full.pt", tmp_path / "part.pt")


def test_cli_lr_schedule_reaches_the_config(data, tmp_path: Path, capsys) -> None:
    path = data.save(tmp_path / "d.npz")
    out = tmp_path / "cos.pt"
    args = ["--kind", "fc", "--data", str(path), "--out", str(out), "--epochs", "1"]
    assert main_train([*args, "--lr-schedule", "cosine", "--no-progress", "--threads", "1"]) == 0
    assert load_checkpoint(out)["config"]["lr_schedule"] == "cosine"
    with pytest.raises(SystemExit):
        main_train([*args, "--lr-schedule", "linear"])
    assert "invalid choice: 'linear'" in capsys.readouterr().err
