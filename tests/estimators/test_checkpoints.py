"""Checkpoints: atomic round trip, weights_only loading, clear errors for every kind of bad file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators.checkpoints import FORMAT_VERSION, load_checkpoint, save_checkpoint
from estimators.learned import LearnedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization
from fbg_env.sensing.fiber_layout import FiberLayout

CONFIG = {"kind": "fc", "head": "paper", "hyperparameters": {"hidden_sizes": [8, 8]}}


@pytest.fixture(scope="module")
def data():
    return make_dataset(60, seed=3)


@pytest.fixture
def saved(tmp_path: Path, data):
    torch.manual_seed(0)
    net = build_network("fc", LAYOUT.num_samples, "paper", hidden_sizes=[8, 8])
    norm = Normalization.fit(data)
    path = save_checkpoint(
        tmp_path / "net.pt", net.state_dict(), CONFIG, norm.to_dict(), LAYOUT, {"x": 1.0}
    )
    return path, net, norm


def test_round_trip_gives_identical_outputs(saved, data) -> None:
    path, net, norm = saved
    loaded = LearnedEstimator(path, expected_layout=LAYOUT)
    reference = LearnedEstimator.from_parts(net, norm, LAYOUT, "fc").freeze()
    a, b = loaded.estimate(data.strains_ue), reference.estimate(data.strains_ue)
    for field in ("curvature_per_m", "bend_direction_rad", "tip_mm", "force_n"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert loaded.metrics == {"x": 1.0}


def test_content_is_weights_only_loadable_and_complete(saved) -> None:
    path, _, _ = saved
    content = torch.load(path, weights_only=True)
    assert content["format_version"] == FORMAT_VERSION
    assert content["network"] == {
        "kind": "fc",
        "head": "paper",
        "num_nodes": 40,
        "hyperparameters": {"hidden_sizes": [8, 8]},
    }
    assert FiberLayout.from_dict(content["layout"]) == LAYOUT
    assert isinstance(content["package_version"], str)
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]  # atomic


def test_corrupt_and_truncated_files_are_value_errors(saved, tmp_path: Path) -> None:
    path, _, _ = saved
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint(bad)
    bad.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="corrupt"):
        LearnedEstimator(bad)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_wrong_version_missing_keys_and_non_dicts(saved, tmp_path: Path) -> None:
    path, _, _ = saved
    content = torch.load(path, weights_only=True)
    other = tmp_path / "other.pt"
    torch.save({**content, "format_version": FORMAT_VERSION + 1}, other)
    with pytest.raises(ValueError, match="format_version"):
        load_checkpoint(other)
    torch.save({k: v for k, v in content.items() if k != "normalization"}, other)
    with pytest.raises(ValueError, match="normalization"):
        load_checkpoint(other)
    torch.save([1, 2, 3], other)
    with pytest.raises(ValueError, match="not a dict"):
        load_checkpoint(other)
    broken = dict(content)
    broken["model_state"] = {k: v[:1] for k, v in content["model_state"].items()}
    torch.save(broken, other)
    with pytest.raises(ValueError, match="does not fit"):
        LearnedEstimator(other)


def test_layout_mismatch_names_the_fields(saved) -> None:
    path, _, _ = saved
    with pytest.raises(ValueError, match=r"pitch_mm: expected 25\.0.*30\.0"):
        load_checkpoint(path, expected_layout=FiberLayout(pitch_mm=25.0))
    with pytest.raises(ValueError, match="num_samples"):
        LearnedEstimator(path, expected_layout=FiberLayout(num_samples=30))


def test_save_rejects_incomplete_config(tmp_path: Path, saved) -> None:
    _, net, norm = saved
    with pytest.raises(ValueError, match="kind"):
        save_checkpoint(tmp_path / "x.pt", net.state_dict(), {"head": "paper"}, {}, LAYOUT, {})
    with pytest.raises(ValueError, match="clashes"):
        save_checkpoint(
            tmp_path / "x.pt",
            net.state_dict(),
            CONFIG,
            norm.to_dict(),
            LAYOUT,
            {},
            extra={"layout": 1},
        )


# ------------------------------------------------------------------ every entry, every error
def test_optional_entries_and_a_layout_given_as_a_dict_round_trip(tmp_path: Path, saved) -> None:
    import fbg_env

    _, net, norm = saved
    layout = FiberLayout(num_samples=30)
    path = save_checkpoint(
        tmp_path / "full.pt",
        net.state_dict(),
        CONFIG,
        norm.to_dict(),
        layout.to_dict(),
        {},
        optimizer_state={"lr": 0.1},
        epoch=3.0,
        extra={"resume": {"step": 5}},
    )
    content = load_checkpoint(path, expected_layout=layout)
    assert content["network"]["num_nodes"] == 30  # from the layout's num_samples
    assert content["optimizer_state"] == {"lr": 0.1}
    assert content["epoch"] == 3 and isinstance(content["epoch"], int)
    assert content["resume"] == {"step": 5}
    assert content["package_version"] == fbg_env.__version__
    plain = torch.load(saved[0], weights_only=True)
    assert "optimizer_state" not in plain and "epoch" not in plain
    # a layout dict without num_samples means the default 40 gratings
    partial = {k: v for k, v in LAYOUT.to_dict().items() if k != "num_samples"}
    path = save_checkpoint(tmp_path / "p.pt", net.state_dict(), CONFIG, norm.to_dict(), partial, {})
    assert load_checkpoint(path, expected_layout=FiberLayout())["network"]["num_nodes"] == 40


def test_layout_differences_fill_missing_fields_with_the_defaults() -> None:
    from estimators.checkpoints import layout_differences

    assert layout_differences({}, {}) == []
    assert layout_differences({}, {"pitch_mm": 25.0}) == [
        "pitch_mm: expected 30.0, checkpoint has 25.0"
    ]
    assert layout_differences({"num_samples": 30}, {}) == [
        "num_samples: expected 30, checkpoint has 40"
    ]


def test_every_bad_content_names_the_file_and_the_problem(saved, tmp_path: Path) -> None:
    path, _, _ = saved
    content = torch.load(path, weights_only=True)
    other = tmp_path / "other.pt"
    where = re.escape(f"load_checkpoint({other})")
    cases = [
        ({**content, "format_version": 2},
         rf"^{where}: format_version 2, this package reads 1; retrain or convert the checkpoint$"),
        ([1, 2], rf"^{where}: not a checkpoint \(a list, not a dict\)$"),
        ({**content, "network": {k: v for k, v in content["network"].items() if k != "head"}},
         rf"^{where}: 'network' must hold \['kind', 'head', 'num_nodes', 'hyperparameters'\]$"),
        ({**content, "network": ["kind"]}, rf"^{where}: 'network' must hold "),
        ({**content, "model_state": {"w": [1.0]}},
         rf"^{where}: 'model_state' is not a dict of tensors$"),
        ({**content, "model_state": [1.0]}, rf"^{where}: 'model_state' is not a dict of tensors$"),
        ({**content, "layout": {**content["layout"], "pitch_mm": -1.0}},
         rf"^{where}: invalid sensor layout \(.+\)$"),
        ({**content, "network": {**content["network"], "num_nodes": 30}},
         rf"^{where}: network has 30 nodes but the layout 40 gratings$"),
    ]  # fmt: skip
    for bad, message in cases:
        torch.save(bad, other)
        with pytest.raises(ValueError, match=message):
            load_checkpoint(other)
    missing = tmp_path / "missing.pt"
    with pytest.raises(
        FileNotFoundError, match=rf"^load_checkpoint: no such file {re.escape(str(missing))}$"
    ):
        load_checkpoint(missing)


def test_a_layout_mismatch_lists_every_differing_field(saved) -> None:
    path, _, _ = saved
    with pytest.raises(
        ValueError,
        match=r"trained for another sensor layout; pitch_mm: expected 25\.0, checkpoint has "
        r"30\.0; gauge_length_mm: expected 2\.0, checkpoint has 1\.5$",
    ):
        load_checkpoint(path, expected_layout=FiberLayout(pitch_mm=25.0, gauge_length_mm=2.0))


class NotPlainData:
    """Not among the types a weights_only load accepts."""


def test_pickled_code_is_refused_not_run(saved, tmp_path: Path) -> None:
    path, _, _ = saved
    content = torch.load(path, weights_only=True)
    evil = tmp_path / "evil.pt"
    torch.save({**content, "metrics": {"x": NotPlainData()}}, evil)
    with pytest.raises(ValueError, match=r": corrupt, truncated or not a checkpoint \(\w+: .+\)$"):
        load_checkpoint(evil)


def test_the_load_error_names_its_type_and_first_line(saved, monkeypatch) -> None:
    path, _, _ = saved
    where = re.escape(f"load_checkpoint({path})")

    def failing(message):
        def load(*args, **kwargs):
            raise RuntimeError(message)

        return load

    monkeypatch.setattr(torch, "load", failing("first line\nsecond line"))
    with pytest.raises(
        ValueError,
        match=rf"^{where}: corrupt, truncated or not a checkpoint \(RuntimeError: first line\)$",
    ):
        load_checkpoint(path)
    monkeypatch.setattr(torch, "load", failing(""))
    with pytest.raises(ValueError, match=r"not a checkpoint \(RuntimeError: \)$"):
        load_checkpoint(path)
