"""Checkpoints: atomic round trip, weights_only loading, clear errors for every kind of bad file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators.checkpoints import FORMAT_VERSION, load_checkpoint, save_checkpoint
from estimators.learned import LearnedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization
from fbg_env.fiber_layout import FiberLayout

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
    reference = LearnedEstimator.from_parts(net, norm, LAYOUT, "fc")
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
