"""A compiled forward pass of a trained FC or Conv1D :class:`~estimators.networks.ShapeForceNet`,
for the small batches of an env step.

At batch 1 torch spends more time dispatching its operators than computing: the Conv1D network
is about 1.6 M multiply-adds, ~0.06 ms of BLAS work, but its torch forward plus the un-scaling
around it took ~0.5 ms here. :class:`CompiledNetwork` snapshots the weights of an eval-mode
network into float32 arrays and evaluates the whole estimator path of
:meth:`estimators.learned.LearnedEstimator.predict` in one numba call per batch: z-score (dead
gratings imputed as 0), encoder (each Conv1d as an im2col matrix product, max-pool 2, ReLU; or
Linear + ReLU), the heads, and the un-scaling to curvature (1/m), bending direction (rad), force
distribution (N), force (N) and location (mm).

The matrix products run in float32 like torch's, so the outputs agree with the torch path to
float32 rounding (tested in ``tests/estimators/test_compiled_network.py``). LSTM encoders are not
compiled (:func:`compile_network` returns None): their torch path is used.
"""

from __future__ import annotations

import numba
import numpy as np

from estimators.interface import Estimate
from estimators.networks import Conv1DEncoder, FCEncoder, ShapeForceNet
from estimators.normalization import Normalization
from estimators.shape_integration import integrate_nodes

#: Batches up to this size use the compiled path (larger ones are faster in torch's kernels).
MAX_COMPILED_BATCH = 64

_PAPER, _COMPONENTS = 0, 1
_FC, _CONV = 0, 1


@numba.njit(cache=True)
def _conv_features(
    z: np.ndarray, weights: tuple, biases: tuple, kernel_size: int, out: np.ndarray
) -> None:
    """Conv1D encoder features of one z-scored sample ``z`` (M,) float32 into ``out`` (F,).

    Activations are held position-major (L, C) and each stage's weights transposed,
    (C_in * K, C_out): the product (L, C_in * K) @ (C_in * K, C_out) is about twice as fast in
    BLAS at these sizes as the channel-major one. ``out`` is torch's (C, L) flattening."""
    pad = kernel_size // 2
    x = np.empty((z.shape[0], 1), dtype=np.float32)
    x[:, 0] = z
    for stage in range(len(weights)):
        w, b = weights[stage], biases[stage]
        length, channels = x.shape
        cols = np.zeros((length, channels * kernel_size), dtype=np.float32)
        for position in range(length):
            for k in range(kernel_size):
                source = position + k - pad
                if 0 <= source < length:
                    for c in range(channels):
                        cols[position, c * kernel_size + k] = x[source, c]
        y = np.dot(cols, w)  # (L, C_out)
        half = length // 2
        pooled = np.empty((half, w.shape[1]), dtype=np.float32)
        for position in range(half):
            for c in range(w.shape[1]):
                v = max(y[2 * position, c], y[2 * position + 1, c]) + b[c]
                pooled[position, c] = v if v > 0.0 else 0.0
        x = pooled
    length, channels = x.shape
    for c in range(channels):
        for position in range(length):
            out[c * length + position] = x[position, c]


@numba.njit(cache=True)
def _fc_features(z: np.ndarray, weights: tuple, biases: tuple, out: np.ndarray) -> None:
    """FC encoder features of one z-scored sample ``z`` (M,) float32 into ``out`` (F,)."""
    x = z.copy()
    for stage in range(len(weights)):
        y = np.dot(weights[stage], x) + biases[stage]
        x = np.maximum(y, np.float32(0.0))
    out[:] = x


@numba.njit(cache=True)
def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + np.exp(-x))


@numba.njit(cache=True)
def _predict(
    strains: np.ndarray,
    mean_ue: np.ndarray,
    std_ue: np.ndarray,
    encoder: int,
    weights: tuple,
    biases: tuple,
    kernel_size: int,
    feature_size: int,
    head_weight: np.ndarray,
    head_bias: np.ndarray,
    head: int,
    scales: np.ndarray,
    node_arc_mm: np.ndarray,
    contact_threshold_n: float,
):
    """The estimator path of a batch of strains (B, M) µε; see the module docstring.

    ``scales``: (curvature min, span, direction min, span, components scale, force min, span,
    F_max), the un-scaling of the heads."""
    batch, m = strains.shape
    kappa = np.empty((batch, m))
    phi = np.empty((batch, m))
    distribution = np.empty((batch, m))
    force = np.empty(batch)
    location = np.empty(batch)
    contact = np.empty(batch, dtype=np.bool_)
    dead = np.isnan(strains)
    z = np.empty(m, dtype=np.float32)
    features = np.empty(feature_size, dtype=np.float32)
    for b in range(batch):
        for i in range(m):
            z[i] = 0.0 if dead[b, i] else (strains[b, i] - mean_ue[i]) / std_ue[i]
        if encoder == _CONV:
            _conv_features(z, weights, biases, kernel_size, features)
        else:
            _fc_features(z, weights, biases, features)
        raw = np.dot(head_weight, features) + head_bias
        if head == _PAPER:
            for i in range(m):
                curvature = _sigmoid(raw[i]) * scales[1] + scales[0]
                kappa[b, i] = curvature if curvature > 0.0 else 0.0
                phi[b, i] = _sigmoid(raw[m + i]) * scales[3] + scales[2]
            offset = 2 * m
        else:
            for i in range(m):
                cx = np.tanh(raw[2 * i]) * scales[4]
                cy = np.tanh(raw[2 * i + 1]) * scales[4]
                kappa[b, i] = np.hypot(cx, cy)
                phi[b, i] = np.arctan2(cy, cx)
            offset = 2 * m
        best = 0
        for i in range(m):
            distribution[b, i] = _sigmoid(raw[offset + i]) * scales[7]
            if distribution[b, i] > distribution[b, best]:
                best = i
        magnitude = _sigmoid(raw[offset + m]) * scales[6] + scales[5]
        force[b] = magnitude if magnitude > 0.0 else 0.0
        contact[b] = force[b] > contact_threshold_n
        location[b] = node_arc_mm[best] if contact[b] else 0.0
    return kappa, phi, distribution, force, location, contact, dead


@numba.njit(cache=True)
def _estimate(
    strains: np.ndarray,
    mean_ue: np.ndarray,
    std_ue: np.ndarray,
    encoder: int,
    weights: tuple,
    biases: tuple,
    kernel_size: int,
    feature_size: int,
    head_weight: np.ndarray,
    head_bias: np.ndarray,
    head: int,
    scales: np.ndarray,
    node_arc_mm: np.ndarray,
    contact_threshold_n: float,
    cell_lengths_mm: np.ndarray,
):
    """:func:`_predict` and the shape integrated from its curvature without twist
    (:func:`~estimators.shape_integration.integrate_nodes` over the cell halves
    ``cell_lengths_mm``), in one call: the fields of an
    :class:`~estimators.interface.Estimate`, in its order."""
    kappa, phi, distribution, force, location, contact, dead = _predict(
        strains, mean_ue, std_ue, encoder, weights, biases, kernel_size, feature_size,
        head_weight, head_bias, head, scales, node_arc_mm, contact_threshold_n,
    )  # fmt: skip
    twist = np.zeros_like(kappa)
    nodes, tip = integrate_nodes(kappa, phi, twist, cell_lengths_mm)
    return kappa, phi, twist, nodes, tip, distribution, force, location, contact, dead


def _flushed_float32(values: np.ndarray) -> np.ndarray:
    """C-contiguous float32 copy with subnormal values set to 0. Trained weights hold some
    (weight decay drives unused ones toward 0), and subnormal operands halved the BLAS speed here;
    a product with one is below float32 resolution of any output."""
    array = np.array(values, dtype=np.float32, order="C")
    array[np.abs(array) < np.finfo(np.float32).tiny] = 0.0
    return array


class CompiledNetwork:
    """Frozen float32 weights of an FC or Conv1D network and its normalisation, evaluated by
    :func:`_predict`. Build with :func:`compile_network`; later changes to the torch network's
    weights are not seen."""

    def __init__(
        self,
        network: ShapeForceNet,
        normalization: Normalization,
        node_arc_mm: np.ndarray,
        contact_threshold_n: float,
    ) -> None:
        encoder = network.encoder
        if isinstance(encoder, Conv1DEncoder):
            convs = [encoder.layers[i] for i in range(0, len(encoder.layers), 3)]
            self._encoder = _CONV
            self._kernel_size = int(convs[0].kernel_size[0])
            # (C_out, C_in, K) -> (C_in * K, C_out): im2col columns in (c, k) order, transposed.
            weights = [c.weight.detach().numpy().reshape(c.weight.shape[0], -1).T for c in convs]
            biases = [c.bias.detach().numpy() for c in convs]
        elif isinstance(encoder, FCEncoder):
            linears = [layer for layer in encoder.layers if hasattr(layer, "weight")]
            self._encoder = _FC
            self._kernel_size = 0
            weights = [layer.weight.detach().numpy() for layer in linears]
            biases = [layer.bias.detach().numpy() for layer in linears]
        else:
            raise ValueError(
                "CompiledNetwork: only FC and Conv1D encoders compile, got "
                f"{type(encoder).__name__}"
            )
        as32 = _flushed_float32
        self._weights = tuple(as32(w) for w in weights)
        self._biases = tuple(as32(b) for b in biases)
        self._feature_size = int(encoder.output_size)
        if network.head == "paper":
            heads = [network.curvature_head, network.direction_head]
            self._head = _PAPER
        else:
            heads = [network.components_head]
            self._head = _COMPONENTS
        heads += [network.force_distribution_head, network.force_magnitude_head]
        self._head_weight = as32(np.vstack([h.weight.detach().numpy() for h in heads]))
        self._head_bias = as32(np.concatenate([h.bias.detach().numpy() for h in heads]))
        norm = normalization
        self._mean = np.ascontiguousarray(norm.strains.mean_ue, dtype=np.float64)
        self._std = np.ascontiguousarray(norm.strains.std_ue, dtype=np.float64)

        self._scales = np.array(
            [
                norm.curvature.minimum, norm.curvature.span, norm.direction.minimum,
                norm.direction.span, norm.components.scale, norm.force.minimum, norm.force.span,
                norm.force_scale_n,
            ],
            dtype=np.float64,
        )  # fmt: skip
        self._node_arc_mm = np.ascontiguousarray(node_arc_mm, dtype=np.float64)
        self._threshold = float(contact_threshold_n)

    def predict(self, strains_ue: np.ndarray) -> dict[str, np.ndarray]:
        """The keys of :meth:`~estimators.learned.LearnedEstimator.predict` for (B, M) float64
        strains (µε, NaN for dead gratings; the caller has checked shape and infinities)."""
        return prediction(*_predict(*self._arguments(strains_ue)))

    def estimate(self, strains_ue: np.ndarray, cell_lengths_mm: np.ndarray) -> Estimate:
        """The :class:`~estimators.interface.Estimate` of
        :meth:`~estimators.learned.LearnedEstimator.estimate` (the prediction, no twist, the
        shape integrated over the cell halves ``cell_lengths_mm`` (2M,) mm of
        :class:`~estimators.shape_integration.ShapeIntegrator`) in one compiled call; strains as
        for :meth:`predict`."""
        return Estimate(*_estimate(*self._arguments(strains_ue), cell_lengths_mm))

    def _arguments(self, strains_ue: np.ndarray) -> tuple:
        """The arguments of :func:`_predict` for (B, M) strains, µε."""
        return (
            np.ascontiguousarray(strains_ue, dtype=np.float64), self._mean, self._std,
            self._encoder, self._weights, self._biases, self._kernel_size, self._feature_size,
            self._head_weight, self._head_bias, self._head, self._scales, self._node_arc_mm,
            self._threshold,
        )  # fmt: skip


def prediction(
    kappa: np.ndarray,
    phi: np.ndarray,
    distribution: np.ndarray,
    force: np.ndarray,
    location: np.ndarray,
    contact: np.ndarray,
    dead: np.ndarray,
) -> dict[str, np.ndarray]:
    """The record :meth:`~estimators.learned.LearnedEstimator.predict` returns: curvature (B, M)
    1/m, bending direction (B, M) rad, force distribution (B, M) N, force (B,) N, location (B,)
    mm, contact (B,), dead gratings (B, M)."""
    return {
        "curvature_per_m": kappa,
        "bend_direction_rad": phi,
        "force_distribution_n": distribution,
        "force_n": force,
        "force_location_mm": location,
        "contact": contact,
        "dead_gratings": dead,
    }


def compile_network(
    network: ShapeForceNet,
    normalization: Normalization,
    node_arc_mm: np.ndarray,
    contact_threshold_n: float,
) -> CompiledNetwork | None:
    """A :class:`CompiledNetwork` of ``network``, or None for an encoder that does not compile
    (LSTM)."""
    if not isinstance(network.encoder, (Conv1DEncoder, FCEncoder)):
        return None
    return CompiledNetwork(network, normalization, node_arc_mm, contact_threshold_n)


__all__ = ["MAX_COMPILED_BATCH", "CompiledNetwork", "compile_network", "prediction"]
