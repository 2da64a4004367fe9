"""LearnedEstimator: decoding of each head, dead gratings, input checks, the registry factory."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_strains import LAYOUT, make_dataset

from estimators.checkpoints import save_checkpoint
from estimators.interface import CONTACT_THRESHOLD_N
from estimators.learned import LearnedEstimator
from estimators.networks import build_network
from estimators.normalization import Normalization
from estimators.registry import make_estimator

M = LAYOUT.num_samples
ARCS = np.asarray(LAYOUT.axial_positions_mm)


@pytest.fixture(scope="module")
def norm() -> Normalization:
    return Normalization.fit(make_dataset(80, seed=5))


def constant_net(head: str, **biases: np.ndarray) -> torch.nn.Module:
    """A network whose heads ignore the input: zero weights, the given pre-activation biases."""
    net = build_network("fc", M, head, hidden_sizes=[4])
    with torch.no_grad():
        for name, module in net.named_children():
            if name.endswith("_head"):
                module.weight.zero_()
                module.bias.copy_(torch.as_tensor(biases[name[: -len("_head")]]))
    return net


def logit(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return np.log(p / (1.0 - p))


def test_paper_head_decodes_min_max_and_argmax_location(norm: Normalization) -> None:
    kappa = np.linspace(5.0, 50.0, M)
    phi = np.full(M, 2.0)
    peak = 25
    distribution = np.full(M, 1e-3)
    distribution[peak] = 0.5
    force_n = 0.3
    net = constant_net(
        "paper",
        curvature=logit(norm.curvature.transform(kappa)),
        direction=logit(norm.direction.transform(phi)),
        force_distribution=logit(distribution),
        force_magnitude=logit([norm.force.transform(force_n)]),
    )
    estimate = LearnedEstimator.from_parts(net, norm, LAYOUT).estimate(np.zeros((3, M)))
    np.testing.assert_allclose(estimate.curvature_per_m, np.broadcast_to(kappa, (3, M)), rtol=1e-5)
    np.testing.assert_allclose(estimate.bend_direction_rad, 2.0, rtol=1e-5)
    np.testing.assert_allclose(estimate.force_n, force_n, rtol=1e-5)
    np.testing.assert_allclose(estimate.force_location_mm, ARCS[peak])
    np.testing.assert_allclose(
        estimate.force_distribution_n[:, peak], 0.5 * norm.force_scale_n, rtol=1e-5
    )
    assert estimate.contact.all() and estimate.has_force
    assert estimate.node_positions_mm.shape == (3, M, 3) and estimate.tip_mm.shape == (3, 3)
    np.testing.assert_array_equal(estimate.twist_rate_rad_per_m, 0.0)


def test_components_head_decodes_the_curvature_vector(norm: Normalization) -> None:
    c = np.stack([np.full(M, -20.0), np.full(M, 15.0)], axis=-1)  # kappa 25, phi atan2(15,-20)
    net = constant_net(
        "components",
        components=np.arctanh(norm.components.transform(c)).reshape(-1),
        force_distribution=np.zeros(M),
        force_magnitude=[-30.0],
    )
    estimate = LearnedEstimator.from_parts(net, norm, LAYOUT).estimate(np.zeros(M))
    np.testing.assert_allclose(estimate.curvature_per_m, 25.0, rtol=1e-5)
    np.testing.assert_allclose(estimate.bend_direction_rad, math.atan2(15.0, -20.0), rtol=1e-5)
    # Force below the threshold: no contact, location 0 (the data sets' convention).
    assert estimate.force_n[0] < CONTACT_THRESHOLD_N
    assert not estimate.contact[0] and estimate.force_location_mm[0] == 0.0


def test_dead_gratings_are_imputed_and_flagged(norm: Normalization) -> None:
    torch.manual_seed(0)
    estimator = LearnedEstimator.from_parts(
        build_network("conv1d", M, channels=[4, 8, 8]), norm, LAYOUT
    )
    strains = make_dataset(4, seed=9).strains_ue.astype(np.float64)
    strains[0, [3, 17]] = np.nan
    strains[2, :] = np.nan
    estimate = estimator.estimate(strains)
    for field in ("curvature_per_m", "node_positions_mm", "tip_mm", "force_n"):
        assert np.all(np.isfinite(getattr(estimate, field))), field
    expected = np.zeros((4, M), dtype=bool)
    expected[0, [3, 17]] = True
    expected[2] = True
    np.testing.assert_array_equal(estimate.dead_gratings, expected)
    # A dead grating is imputed as its training mean: same as passing that mean.
    filled = strains[:1].copy()
    filled[0, [3, 17]] = norm.strains.mean_ue[[3, 17]]
    np.testing.assert_allclose(
        estimator.estimate(filled).curvature_per_m, estimate.curvature_per_m[:1], rtol=1e-6
    )


def test_wrong_shapes_and_infinite_strains_raise(norm: Normalization) -> None:
    estimator = LearnedEstimator.from_parts(build_network("fc", M), norm, LAYOUT, "fc")
    for bad in (np.zeros(M - 1), np.zeros((2, M + 1)), np.zeros((2, 2, M))):
        with pytest.raises(ValueError, match=r"\(B, 40\)"):
            estimator.estimate(bad)
    strains = np.zeros((1, M))
    strains[0, 4] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        estimator.estimate(strains)
    assert estimator.estimate(np.zeros(M)).batch_size == 1


def test_registry_factory_loads_a_checkpoint(tmp_path: Path, norm: Normalization) -> None:
    net = build_network("fc", M, hidden_sizes=[4])
    config = {"kind": "fc", "head": "paper", "hyperparameters": {"hidden_sizes": [4]}}
    path = save_checkpoint(tmp_path / "fc.pt", net.state_dict(), config, norm.to_dict(), LAYOUT, {})
    estimator = make_estimator("fc", num_nodes=M, checkpoint=str(path), layout=LAYOUT, unrelated=1)
    assert estimator.kind == "fc" and estimator.estimate(np.zeros(M)).batch_size == 1
    with pytest.raises(ValueError, match="checkpoint has 40 nodes, need 30"):
        make_estimator("fc", num_nodes=30, checkpoint=path)
    with pytest.raises(ValueError, match="no checkpoint at"):
        make_estimator("fc", num_nodes=M, checkpoint=tmp_path / "none.pt")


def test_denormal_weights_are_zeroed_at_load_without_changing_any_output() -> None:
    from estimators.learned import flush_denormal_weights
    from estimators.pretrained_files import checkpoint_path

    content = torch.load(checkpoint_path("conv1d_kidney"), weights_only=False, map_location="cpu")
    spec = content["network"]
    raw = build_network(spec["kind"], spec["num_nodes"], spec["head"], **spec["hyperparameters"])
    raw.load_state_dict(content["model_state"])
    tiny = torch.finfo(torch.float32).tiny
    denormal = sum(int(((p.abs() < tiny) & (p != 0)).sum()) for p in raw.parameters())
    assert denormal > 100  # weight decay leaves thousands in the shipped network
    loaded = make_estimator("conv1d_kidney")
    assert not any(((p.abs() < tiny) & (p != 0)).any() for p in loaded.network.parameters())
    reference = LearnedEstimator.from_parts(raw, loaded.normalization, loaded.layout).freeze()
    strains = make_dataset(200, seed=3).strains_ue
    for rows in (slice(0, 1), slice(0, 200)):  # the compiled batch-1 path and torch's
        a, b = loaded.estimate(strains[rows]), reference.estimate(strains[rows])
        np.testing.assert_array_equal(a.tip_mm, b.tip_mm)
        np.testing.assert_array_equal(a.force_distribution_n, b.force_distribution_n)
    assert flush_denormal_weights(raw) == denormal and flush_denormal_weights(raw) == 0
