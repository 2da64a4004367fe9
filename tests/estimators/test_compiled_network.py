"""The compiled small-batch path of LearnedEstimator gives the torch path's estimates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators.compiled_network import MAX_COMPILED_BATCH, compile_network
from estimators.interface import CONTACT_THRESHOLD_N
from estimators.learned import LearnedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization

M = LAYOUT.num_samples
ARCS = np.asarray(LAYOUT.axial_positions_mm)
FIELDS = (
    "curvature_per_m",
    "bend_direction_rad",
    "force_distribution_n",
    "force_n",
    "node_positions_mm",
    "tip_mm",
)


@pytest.fixture(scope="module")
def data():
    return make_dataset(40, seed=11)


@pytest.fixture(scope="module")
def norm(data) -> Normalization:
    return Normalization.fit(data)


def random_net(kind: str, head: str, seed: int, norm: Normalization, data, **sizes):
    """Random weights, large enough that every unit matters; the force head's bias puts the
    median force of ``data`` at the contact threshold, so both sides of it are exercised."""
    torch.manual_seed(seed)
    net = build_network(kind, M, head, **sizes)
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.normal_(0.0, 0.3)
        z, _ = norm.strains.transform(data.strains_ue)
        features = net.encoder(torch.from_numpy(z))
        head_layer = net.force_magnitude_head
        pre = (features @ head_layer.weight.T).squeeze(-1).numpy()
        p = norm.force.transform(CONTACT_THRESHOLD_N)
        head_layer.bias.fill_(float(np.log(p / (1.0 - p)) - np.median(pre)))
    return net.eval()


CASES = [
    ("fc", "paper", {"hidden_sizes": [16, 8]}),
    ("fc", "components", {"hidden_sizes": [12]}),
    ("conv1d", "paper", {"channels": [4, 8, 16], "kernel_size": 3}),
    ("conv1d", "components", {"channels": [3, 5], "kernel_size": 5}),
]


@pytest.mark.parametrize(("kind", "head", "sizes"), CASES)
def test_compiled_matches_torch_with_dead_gratings(data, norm, kind, head, sizes) -> None:
    net = random_net(kind, head, seed=3, norm=norm, data=data, **sizes)
    torch_path = LearnedEstimator.from_parts(net, norm, LAYOUT, kind)
    compiled = LearnedEstimator.from_parts(net, norm, LAYOUT, kind).freeze()
    strains = data.strains_ue.copy()
    strains[2, 5] = strains[7, [0, 39]] = np.nan
    a, b = compiled.estimate(strains), torch_path.estimate(strains)
    for field in FIELDS:  # float32 rounding; positions (mm) accumulate it along the tube
        atol = 1e-4 if field in ("node_positions_mm", "tip_mm") else 1e-5
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=2e-5, atol=atol)
    np.testing.assert_array_equal(a.dead_gratings, b.dead_gratings)
    assert a.dead_gratings[2, 5] and a.dead_gratings[7, 39]
    # Location and contact follow from the distribution and force (argmax away from ties).
    reference = b.force_distribution_n
    top_two = np.sort(reference, axis=1)[:, -2:]
    clear = (top_two[:, 1] - top_two[:, 0] > 1e-4) & (
        np.abs(b.force_n - CONTACT_THRESHOLD_N) > 1e-4
    )
    assert clear.sum() >= 12
    np.testing.assert_array_equal(a.contact[clear], b.contact[clear])
    np.testing.assert_array_equal(a.force_location_mm[clear], b.force_location_mm[clear])
    assert 0 < a.contact.sum() < len(strains)  # both branches of the contact decision


@pytest.mark.parametrize(("kind", "head", "sizes"), CASES)
def test_batch_one_equals_its_row_of_a_batch(data, norm, kind, head, sizes) -> None:
    """Each row of a batch gets the bits a batch of one gives it (the vector env's sub-envs
    equal single envs): one product per sample, never one for the stacked batch."""
    net = random_net(kind, head, seed=4, norm=norm, data=data, **sizes)
    estimator = LearnedEstimator.from_parts(net, norm, LAYOUT, kind).freeze()
    batch = estimator.estimate(data.strains_ue[:16])
    for row in (0, 3, 15):
        single = estimator.estimate(data.strains_ue[row])
        for field in FIELDS:
            assert getattr(single, field)[0].tobytes() == getattr(batch, field)[row].tobytes()


def test_large_batches_take_the_torch_path(data, norm) -> None:
    net = random_net("fc", "paper", seed=5, norm=norm, data=data, hidden_sizes=[8])
    frozen = LearnedEstimator.from_parts(net, norm, LAYOUT).freeze()
    plain = LearnedEstimator.from_parts(net, norm, LAYOUT)
    strains = np.resize(data.strains_ue, (MAX_COMPILED_BATCH + 1, M))
    np.testing.assert_array_equal(
        frozen.estimate(strains).curvature_per_m, plain.estimate(strains).curvature_per_m
    )


def test_freeze_snapshots_the_weights(data, norm) -> None:
    net = random_net("fc", "paper", seed=6, norm=norm, data=data, hidden_sizes=[8])
    estimator = LearnedEstimator.from_parts(net, norm, LAYOUT).freeze()
    before = estimator.estimate(data.strains_ue[:2]).curvature_per_m
    with torch.no_grad():
        net.curvature_head.bias.add_(1.0)
    np.testing.assert_array_equal(estimator.estimate(data.strains_ue[:2]).curvature_per_m, before)
    after = estimator.freeze().estimate(data.strains_ue[:2]).curvature_per_m
    assert np.all(after > before)


def test_lstm_does_not_compile(norm) -> None:
    net = build_network("lstm", M, hidden_size=4, num_layers=1)
    assert compile_network(net, norm, ARCS, CONTACT_THRESHOLD_N) is None


@pytest.mark.parametrize(("kind", "head", "sizes"), CASES)
def test_fused_estimate_is_the_prediction_and_its_integrated_shape(
    data, norm, kind, head, sizes
) -> None:
    """The one-call estimate (prediction + shape) equals the two steps it fuses, bitwise."""
    net = random_net(kind, head, seed=7, norm=norm, data=data, **sizes)
    estimator = LearnedEstimator.from_parts(net, norm, LAYOUT, kind).freeze()
    strains = data.strains_ue[:9].copy()
    strains[4, 3] = np.nan
    fused = estimator.estimate(strains)
    p = estimator.predict(strains)
    kappa, phi = p["curvature_per_m"], p["bend_direction_rad"]
    nodes, tip = estimator._shape(kappa, phi, np.zeros_like(kappa))
    expected = {
        "curvature_per_m": kappa, "bend_direction_rad": phi,
        "twist_rate_rad_per_m": np.zeros_like(kappa), "node_positions_mm": nodes, "tip_mm": tip,
        "force_distribution_n": p["force_distribution_n"], "force_n": p["force_n"],
        "force_location_mm": p["force_location_mm"], "contact": p["contact"],
        "dead_gratings": p["dead_gratings"],
    }  # fmt: skip
    for field, value in expected.items():
        got = getattr(fused, field)
        assert got.dtype == value.dtype and got.shape == value.shape, field
        assert got.tobytes() == value.tobytes(), field


def test_fused_estimate_checks_its_input(data, norm) -> None:
    net = random_net("fc", "paper", seed=8, norm=norm, data=data, hidden_sizes=[8])
    estimator = LearnedEstimator.from_parts(net, norm, LAYOUT).freeze()
    bad = data.strains_ue[:2].copy()
    bad[1, 2] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        estimator.estimate(bad)
    with pytest.raises(ValueError, match="shape"):
        estimator.estimate(data.strains_ue[:2, :-1])
