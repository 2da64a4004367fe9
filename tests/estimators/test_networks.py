"""The paper's encoders and heads (Sec. III): sizes, output shapes and ranges, argument checks."""

from __future__ import annotations

import pytest
import torch

from estimators.networks import (
    Conv1DEncoder,
    FCEncoder,
    LSTMEncoder,
    ShapeForceNet,
    build_network,
    count_parameters,
)

M = 40


@pytest.mark.parametrize(
    ("encoder", "features"),
    [(FCEncoder(M), 64), (LSTMEncoder(M), M * 64), (Conv1DEncoder(M), 256 * 5)],
)
def test_paper_encoders_have_the_published_feature_sizes(encoder, features: int) -> None:
    out = encoder(torch.zeros(3, M))
    assert out.shape == (3, features) == (3, encoder.output_size)


def test_encoder_layers_follow_the_paper() -> None:
    lstm = LSTMEncoder(M).lstm
    assert (lstm.input_size, lstm.hidden_size, lstm.num_layers) == (1, 64, 3)
    convs = [m for m in Conv1DEncoder(M).layers if isinstance(m, torch.nn.Conv1d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [(1, 64), (64, 128), (128, 256)]
    pools = [m for m in Conv1DEncoder(M).layers if isinstance(m, torch.nn.MaxPool1d)]
    assert len(pools) == 3 and all(p.kernel_size == 2 for p in pools)
    linears = [m for m in FCEncoder(M).layers if isinstance(m, torch.nn.Linear)]
    assert [(lin.in_features, lin.out_features) for lin in linears] == [(40, 64), (64, 64)]


@pytest.mark.parametrize("kind", ["fc", "lstm", "conv1d"])
@pytest.mark.parametrize("head", ["paper", "components"])
def test_output_shapes_and_ranges(kind: str, head: str) -> None:
    torch.manual_seed(0)
    net = build_network(kind, M, head)
    out = net(3.0 * torch.randn(7, M))
    assert out["force_distribution"].shape == (7, M)
    assert out["force_magnitude"].shape == (7,)
    assert torch.all((out["force_distribution"] >= 0) & (out["force_distribution"] <= 1))
    assert torch.all((out["force_magnitude"] >= 0) & (out["force_magnitude"] <= 1))
    if head == "paper":
        assert set(out) == {"curvature", "direction", "force_distribution", "force_magnitude"}
        for key in ("curvature", "direction"):
            assert out[key].shape == (7, M)
            assert torch.all((out[key] >= 0) & (out[key] <= 1))
    else:
        assert set(out) == {"components", "force_distribution", "force_magnitude"}
        assert out["components"].shape == (7, M, 2)
        assert torch.all(out["components"].abs() <= 1)


def test_heads_are_single_linear_layers() -> None:
    net = build_network("conv1d", M)
    for name in ("curvature_head", "direction_head", "force_distribution_head"):
        head = getattr(net, name)
        assert isinstance(head, torch.nn.Linear) and head.out_features == M
    assert net.force_magnitude_head.out_features == 1
    # conv stack (64*3+64) + (128*64*3+128) + (256*128*3+256), heads 1280 x (3 M + 1) + biases
    assert count_parameters(net) == 123_520 + 1280 * 121 + 121


def test_hyperparameter_overrides_make_tiny_networks() -> None:
    net = build_network("conv1d", M, channels=[4, 8], kernel_size=5)
    assert net.encoder.output_size == 8 * 10
    assert net(torch.zeros(2, M))["curvature"].shape == (2, M)
    assert build_network("lstm", M, hidden_size=8, num_layers=1).encoder.output_size == M * 8


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: build_network("mlp", M), "kind"),
        (lambda: build_network("fc", M, head="angles"), "head"),
        (lambda: build_network("fc", M, hidden=[3]), "hidden"),
        (lambda: build_network("fc", 2), "num_nodes"),
        (lambda: build_network("conv1d", 6, channels=[4, 4, 4]), "too few"),
        (lambda: build_network("conv1d", M, kernel_size=4), "kernel_size must be odd"),
        (lambda: build_network("conv1d", M, kernel_size=-1), "kernel_size must be odd"),
        (lambda: ShapeForceNet(FCEncoder(M), M, head="x"), "head"),
    ],
)
def test_bad_arguments_raise_value_error(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
