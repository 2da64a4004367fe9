"""The paper's learned shape/force networks (Sec. III): a strain encoder and one-layer heads.

Input: z-scored strains (B, M) (:mod:`estimators.normalization`), base to tip. Encoders (paper
III-A, sizes as published):

* :class:`FCEncoder`: M -> 64 -> 64, ReLU after each layer.
* :class:`LSTMEncoder`: the M strains as a base-to-tip *spatial* sequence of scalars into an LSTM
  with hidden size 64 and 3 stacked layers; the last layer's outputs at all M steps are flattened
  (M * 64 features).
* :class:`Conv1DEncoder`: 1 -> 64 -> 128 -> 256 channels, each Conv1d (kernel 3, "same" padding;
  the paper gives no kernel size) followed by ReLU and max-pool 2; flattened
  (256 * floor(floor(floor(M/2)/2)/2) = 1280 features for M = 40). Beside the paper's, a
  Conv1D may also read the actuator state, and its change over the last control step
  (``actuator_inputs`` 1 and 2, :class:`Conv1DEncoder`).

Heads: one linear layer each (paper IV-A: "one fully connected layer"), all on the shared
features. Outputs are *scaled* values (see :mod:`estimators.normalization`):

* ``head="paper"`` (paper-faithful): curvature (M,) and bending direction ``phi_b`` (M,), each a
  sigmoid of a linear layer, regressing min-max-scaled targets in [0, 1]. (The paper calls the
  second one "twist"; in its eq. 3 ``eps = -kappa r sin(phi + alpha)`` it is the bending-plane
  angle, ``bend_direction_rad`` here.)
* ``head="components"`` (a variant beside the paper's, not instead of it): the curvature vector
  ``(kappa cos phi_b, kappa sin phi_b)`` per node (M, 2), tanh of a linear layer, regressing
  max-abs-scaled targets in [-1, 1]. It is continuous where ``phi_b`` wraps at +/-pi and through a
  straight tube, where ``phi_b`` is undefined.
* Force distribution (M,): the paper's Gaussian ``f_i = F_c exp(-(x_i - x_c)^2 / (2 sigma_f^2))``
  divided by ``F_max`` (the largest training force), so targets lie in [0, 1]. A **sigmoid** (not a
  softplus): the target range is bounded, the sigmoid keeps every prediction in it (never a
  negative force, never above the largest force the network was trained on), it matches the
  paper's treatment of its other heads, and the argmax that gives the contact location is
  unaffected by the choice. A softplus is unbounded above and, like the sigmoid, reaches 0 only
  asymptotically, so it buys nothing for targets that are mostly ~0.
* Force magnitude (1,): sigmoid of a linear layer on the min-max-scaled force.

Units of the un-scaled quantities: 1/m, rad, N; see :mod:`estimators.normalization`.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from estimators.actuator_inputs import ACTUATOR_INPUT_LEVELS, num_features

#: Encoder kinds accepted by :func:`build_network`.
KINDS = ("fc", "lstm", "conv1d")
#: Shape-head variants accepted by :class:`ShapeForceNet`.
HEADS = ("paper", "components")

#: The paper's sizes; :func:`build_network` accepts overrides of these keys only.
DEFAULT_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "fc": {"hidden_sizes": [64, 64]},
    "lstm": {"hidden_size": 64, "num_layers": 3},
    "conv1d": {"channels": [64, 128, 256], "kernel_size": 3},
}
#: Options beyond the paper's sizes, off by default: a configuration holds one only when it is
#: on, so the configurations of networks without it read as before.
OPTIONAL_HYPERPARAMETERS: dict[str, dict[str, Any]] = {"conv1d": {"actuator_inputs": 0}}
#: Units of the actuator state's embedding in a Conv1D encoder with ``actuator_inputs``.
ACTUATOR_EMBEDDING = 64


class FCEncoder(nn.Module):
    """Fully connected encoder: (B, M) -> (B, hidden_sizes[-1]), ReLU after every layer."""

    def __init__(self, num_nodes: int, hidden_sizes: tuple[int, ...] | list[int] = (64, 64)):
        super().__init__()
        sizes = [int(num_nodes), *(int(h) for h in hidden_sizes)]
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"FCEncoder: need >= 1 positive hidden size, got {hidden_sizes}")
        layers: list[nn.Module] = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
        self.layers = nn.Sequential(*layers)
        self.output_size = sizes[-1]

    def forward(self, strains: torch.Tensor) -> torch.Tensor:
        return self.layers(strains)


class LSTMEncoder(nn.Module):
    """Spatial LSTM over the M strains, base to tip: (B, M) -> (B, M * hidden_size).

    Each node's z-scored strain is one step of a sequence of scalars; the top layer's outputs
    ``h`` at all M steps are flattened (the paper: "the final outputs h are flattened").
    """

    def __init__(self, num_nodes: int, hidden_size: int = 64, num_layers: int = 3) -> None:
        super().__init__()
        if hidden_size < 1 or num_layers < 1:
            raise ValueError(
                f"LSTMEncoder: hidden_size and num_layers must be >= 1, got {hidden_size}, "
                f"{num_layers}"
            )
        self.lstm = nn.LSTM(
            input_size=1, hidden_size=int(hidden_size), num_layers=int(num_layers), batch_first=True
        )
        self.output_size = int(num_nodes) * int(hidden_size)

    def forward(self, strains: torch.Tensor) -> torch.Tensor:
        outputs, _ = self.lstm(strains.unsqueeze(-1))  # (B, M, H)
        return outputs.flatten(1)


class Conv1DEncoder(nn.Module):
    """Conv1d stack over the node axis: (B, M) -> (B, channels[-1] * M // 2**len(channels)).

    Each stage: Conv1d (kernel ``kernel_size``, same padding), ReLU, MaxPool1d(2) (evaluated as
    pool-then-ReLU, which gives identical values).

    With ``actuator_inputs`` (not the paper's) the encoder also reads the actuator state's
    features (:func:`~estimators.actuator_inputs.actuator_features`; level 1: the state's 4,
    level 2: also the 3 of its change over the last control step, ``motion=True``): the first
    convolution sees them as channels constant along the nodes, beside the strains and a
    channel of the node's place (-1 at the base to 1 at the tip, so a filter can relate a node
    to the insertion), and a linear layer of :data:`ACTUATOR_EMBEDDING` units with ReLU adds
    them to the features. ``True`` means level 1.
    """

    def __init__(
        self,
        num_nodes: int,
        channels: tuple[int, ...] | list[int] = (64, 128, 256),
        kernel_size: int = 3,
        actuator_inputs: int = 0,
    ) -> None:
        super().__init__()
        level = int(actuator_inputs)
        if level not in ACTUATOR_INPUT_LEVELS:
            raise ValueError(
                f"Conv1DEncoder: actuator_inputs must be one of {ACTUATOR_INPUT_LEVELS}, got "
                f"{actuator_inputs!r}"
            )
        #: 0: strains only; 1: also the actuator state; 2: also its last change.
        self.actuator_level = level
        self.actuator_inputs = level > 0
        self.num_actuator_features = num_features(level)
        self.num_nodes = int(num_nodes)
        channels = [int(c) for c in channels]
        if not channels or min(channels) < 1 or kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(
                "Conv1DEncoder: need >= 1 positive channel count and an odd kernel_size, got "
                f"{channels}, {kernel_size}"
            )
        length = int(num_nodes)
        layers: list[nn.Module] = []
        fan_in = 1 + (self.num_actuator_features + 1 if self.actuator_inputs else 0)
        for fan_out in channels:
            if length < 2:
                raise ValueError(
                    f"Conv1DEncoder: {num_nodes} nodes are too few for {len(channels)} pooling "
                    "stages"
                )
            # max-pool before ReLU: the same values (ReLU is monotone, so it commutes with max)
            # on half the elements, ~25% faster; parameter names are unchanged.
            layers += [
                nn.Conv1d(fan_in, fan_out, kernel_size, padding=kernel_size // 2),
                nn.MaxPool1d(2),
                nn.ReLU(),
            ]
            fan_in = fan_out
            length //= 2
        self.layers = nn.Sequential(*layers)
        self.output_size = channels[-1] * length
        if self.actuator_inputs:
            self.actuator_embedding = nn.Linear(self.num_actuator_features, ACTUATOR_EMBEDDING)
            self.register_buffer(
                "node_place", torch.linspace(-1.0, 1.0, self.num_nodes), persistent=False
            )
            self.output_size += ACTUATOR_EMBEDDING

    def forward(self, strains: torch.Tensor, actuators: torch.Tensor | None = None) -> torch.Tensor:
        """Features (B, output_size) of z-scored strains (B, M) and, with
        ``actuator_inputs``, the actuator features (B, 4) or (B, 7) (level 2) of
        :func:`~estimators.actuator_inputs.actuator_features`."""
        # The functional ops directly (same values as ``self.layers(x)``): module calls cost
        # more than the convolutions themselves at batch 1.
        x = strains.unsqueeze(1)
        if self.actuator_inputs:
            if actuators is None:
                raise ValueError("Conv1DEncoder: built with actuator_inputs, needs actuators")
            batch, count = strains.shape[0], self.num_actuator_features
            if tuple(actuators.shape) != (batch, count):
                raise ValueError(
                    f"Conv1DEncoder: expected actuator features ({batch}, {count}), got "
                    f"{tuple(actuators.shape)}"
                )
            x = torch.cat(
                [
                    x,
                    actuators[:, :, None].expand(batch, count, self.num_nodes),
                    self.node_place[None, None, :].expand(batch, 1, self.num_nodes),
                ],
                dim=1,
            )
        for index in range(0, len(self.layers), 3):
            conv = self.layers[index]
            x = F.relu(F.max_pool1d(F.conv1d(x, conv.weight, conv.bias, padding=conv.padding), 2))
        if not self.actuator_inputs:
            return x.flatten(1)
        return torch.cat([x.flatten(1), F.relu(self.actuator_embedding(actuators))], dim=1)


class ShapeForceNet(nn.Module):
    """Shared encoder plus one-linear-layer heads (paper Fig. 3); outputs in scaled units.

    ``forward`` returns a dict of tensors:

    * ``"curvature"`` (B, M) and ``"direction"`` (B, M) in [0, 1] (``head="paper"``), or
      ``"components"`` (B, M, 2) in [-1, 1] (``head="components"``);
    * ``"force_distribution"`` (B, M) in [0, 1] (times ``F_max`` gives N);
    * ``"force_magnitude"`` (B,) in [0, 1] (min-max-scaled N).
    """

    def __init__(self, encoder: nn.Module, num_nodes: int, head: str = "paper") -> None:
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"ShapeForceNet: head must be one of {HEADS}, got {head!r}")
        self.encoder = encoder
        self.num_nodes = int(num_nodes)
        self.head = head
        features = int(encoder.output_size)
        if head == "paper":
            self.curvature_head = nn.Linear(features, self.num_nodes)
            self.direction_head = nn.Linear(features, self.num_nodes)
        else:
            self.components_head = nn.Linear(features, 2 * self.num_nodes)
        self.force_distribution_head = nn.Linear(features, self.num_nodes)
        self.force_magnitude_head = nn.Linear(features, 1)

    @property
    def uses_actuators(self) -> bool:
        """Whether the encoder also reads the actuator features (``actuator_inputs``)."""
        return bool(getattr(self.encoder, "actuator_inputs", False))

    @property
    def uses_actuator_motion(self) -> bool:
        """Whether those features include the actuators' last change (``actuator_inputs``
        2)."""
        return int(getattr(self.encoder, "actuator_level", 0)) == 2

    def forward(
        self, strains: torch.Tensor, actuators: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """The scaled outputs of z-scored strains (B, M) (and, for an encoder with
        ``actuator_inputs``, the actuator features (B, 4) or (B, 7))."""
        features = (
            self.encoder(strains, actuators) if self.uses_actuators else self.encoder(strains)
        )
        out: dict[str, torch.Tensor] = {}

        def head(layer: nn.Linear) -> torch.Tensor:
            return F.linear(features, layer.weight, layer.bias)

        if self.head == "paper":
            out["curvature"] = torch.sigmoid(head(self.curvature_head))
            out["direction"] = torch.sigmoid(head(self.direction_head))
        else:
            components = torch.tanh(head(self.components_head))
            out["components"] = components.view(-1, self.num_nodes, 2)
        out["force_distribution"] = torch.sigmoid(head(self.force_distribution_head))
        out["force_magnitude"] = torch.sigmoid(head(self.force_magnitude_head)).squeeze(-1)
        return out


def resolve_hyperparameters(kind: str, overrides: Mapping[str, Any] | None = None) -> dict:
    """The paper's hyperparameters of ``kind`` updated by ``overrides`` (JSON-safe dict).

    Raises ValueError for an unknown kind, an override key the encoder does not have, or a
    Conv1D ``kernel_size`` that is not odd and >= 1 ("same" padding keeps the node axis).
    """
    if kind not in KINDS:
        raise ValueError(f"network kind must be one of {KINDS}, got {kind!r}")
    params = {
        k: (list(v) if isinstance(v, (list, tuple)) else v)
        for k, v in DEFAULT_HYPERPARAMETERS[kind].items()
    }
    optional = OPTIONAL_HYPERPARAMETERS.get(kind, {})
    for key, value in dict(overrides or {}).items():
        if key not in params and key not in optional:
            valid = sorted([*params, *optional])
            raise ValueError(f"unknown {kind} hyperparameter {key!r}; valid: {valid}")
        params[key] = [int(v) for v in value] if isinstance(value, (list, tuple)) else int(value)
    for key, default in optional.items():
        if key in params and params[key] == default:
            del params[key]  # off: the configuration reads as one without the option
    if params.get("actuator_inputs", 0) not in ACTUATOR_INPUT_LEVELS:
        raise ValueError(
            f"conv1d actuator_inputs must be one of {ACTUATOR_INPUT_LEVELS} (none, the state, "
            f"the state and its last change), got {params['actuator_inputs']}"
        )
    if kind == "conv1d" and (params["kernel_size"] < 1 or params["kernel_size"] % 2 == 0):
        raise ValueError(
            f"conv1d kernel_size must be odd and >= 1 ('same' padding), got {params['kernel_size']}"
        )
    return params


def build_network(
    kind: str, num_nodes: int, head: str = "paper", **hyperparameters: Any
) -> ShapeForceNet:
    """A :class:`ShapeForceNet` with the ``kind`` encoder ("fc", "lstm", "conv1d").

    ``hyperparameters`` override the paper's sizes (:data:`DEFAULT_HYPERPARAMETERS`), e.g.
    ``build_network("fc", 40, hidden_sizes=[16, 16])`` for a tiny test network.
    """
    params = resolve_hyperparameters(kind, hyperparameters)
    if num_nodes < 3:
        raise ValueError(f"build_network: num_nodes must be >= 3, got {num_nodes}")
    if kind == "fc":
        encoder: nn.Module = FCEncoder(num_nodes, params["hidden_sizes"])
    elif kind == "lstm":
        encoder = LSTMEncoder(num_nodes, params["hidden_size"], params["num_layers"])
    else:
        encoder = Conv1DEncoder(
            num_nodes,
            params["channels"],
            params["kernel_size"],
            actuator_inputs=int(params.get("actuator_inputs", 0)),
        )
    return ShapeForceNet(encoder, num_nodes, head)


def count_parameters(network: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in network.parameters() if p.requires_grad)


__all__ = [
    "ACTUATOR_EMBEDDING",
    "DEFAULT_HYPERPARAMETERS",
    "HEADS",
    "KINDS",
    "OPTIONAL_HYPERPARAMETERS",
    "Conv1DEncoder",
    "FCEncoder",
    "LSTMEncoder",
    "ShapeForceNet",
    "build_network",
    "count_parameters",
    "resolve_hyperparameters",
]
