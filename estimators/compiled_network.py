"""A compiled forward pass of a trained FC or Conv1D :class:`~estimators.networks.ShapeForceNet`,
for the small batches of an env step.

At batch 1 torch spends more time dispatching its operators than computing: the Conv1D network
is about 1.6 M multiply-adds, but its torch forward plus the un-scaling around it took ~0.5 ms
here. :class:`CompiledNetwork` snapshots the weights of an eval-mode network into float32 arrays
and evaluates the whole estimator path of :meth:`estimators.learned.LearnedEstimator.predict`
for a batch in a few calls: z-score (dead gratings imputed as 0), encoder (each Conv1d as an
im2col matrix product, max-pool 2, ReLU; or Linear + ReLU), the heads, and the un-scaling to
curvature (1/m), bending direction (rad), force distribution (N), force (N) and location (mm),
with the shape integrated from the curvature. Everything but the Conv1D products is compiled
(numba). The Conv1D products and its heads are numpy's stacked ``matmul``: one BLAS call per
sample, so each sample's outputs are the bits a batch of one gives it, on numpy's bundled
BLAS, which ran these small products twice as fast as the SciPy BLAS that numba's ``np.dot``
calls, with the same bits (``conv1d`` at batch 16: 1.3 ms against 2.3 ms with the products
inside the compiled calls; ``benchmarks/bench_estimators.py``).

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
def _z_scores(strains: np.ndarray, mean_ue: np.ndarray, std_ue: np.ndarray):
    """The z-scores (B, M) float32 of strains (B, M) µε (dead gratings, NaN, imputed as 0) and
    the dead mask (B, M)."""
    batch, m = strains.shape
    dead = np.isnan(strains)
    z = np.empty((batch, m), dtype=np.float32)
    for b in range(batch):
        for i in range(m):
            z[b, i] = 0.0 if dead[b, i] else (strains[b, i] - mean_ue[i]) / std_ue[i]
    return z, dead


@numba.njit(cache=True)
def _im2col(x: np.ndarray, kernel_size: int) -> np.ndarray:
    """The im2col columns (B, L, C * K) of activations ``x`` (B, L, C) float32 held
    position-major, in (c, k) order, zero-padded by K // 2 at both ends."""
    batch, length, channels = x.shape
    pad = kernel_size // 2
    cols = np.zeros((batch, length, channels * kernel_size), dtype=np.float32)
    for b in range(batch):
        for position in range(length):
            for k in range(kernel_size):
                source = position + k - pad
                if 0 <= source < length:
                    for c in range(channels):
                        cols[b, position, c * kernel_size + k] = x[b, source, c]
    return cols


@numba.njit(cache=True)
def _pool_relu(y: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """Max-pool 2 along the positions of a convolution's products ``y`` (B, L, C_out), its bias
    added after the pooling (the same value: the bias is constant along L), then ReLU."""
    batch, length, channels = y.shape
    half = length // 2
    pooled = np.empty((batch, half, channels), dtype=np.float32)
    for b in range(batch):
        for position in range(half):
            for c in range(channels):
                v = max(y[b, 2 * position, c], y[b, 2 * position + 1, c]) + bias[c]
                pooled[b, position, c] = v if v > 0.0 else 0.0
    return pooled


def _conv_features(
    z: np.ndarray,
    weights: tuple,
    biases: tuple,
    kernel_size: int,
    extra_channels: np.ndarray | None = None,
) -> np.ndarray:
    """Conv1D encoder features (B, F) float32 of z-scores ``z`` (B, M) float32.

    Each stage is an im2col product, activations held position-major (B, L, C) and the weights
    transposed, (C_in * K, C_out): about twice as fast in BLAS at these sizes as the
    channel-major one. The products are numpy's stacked ``matmul``, which calls BLAS once per
    sample with that sample's own operands, so each row gets the bits a batch of one gives it
    (the vector env's sub-envs equal single envs); and numpy's bundled BLAS, not the SciPy BLAS
    that numba's ``np.dot`` calls, runs them (twice as fast at these sizes here, the same
    bits). The features are torch's (C, L) flattening. ``extra_channels`` (B, L, E) float32:
    input channels after the strains' (an encoder with ``actuator_inputs``)."""
    x = z[:, :, None]
    if extra_channels is not None:
        x = np.concatenate([x, extra_channels], axis=2)
    for w, b in zip(weights, biases, strict=True):
        x = _pool_relu(np.matmul(_im2col(x, kernel_size), w), b)
    return np.ascontiguousarray(np.swapaxes(x, 1, 2)).reshape(x.shape[0], -1)


@numba.njit(cache=True)
def _fc_heads(
    z: np.ndarray, weights: tuple, biases: tuple, head_weight: np.ndarray, head_bias: np.ndarray
) -> np.ndarray:
    """The heads' outputs (B, H) float32 of an FC encoder on z-scores ``z`` (B, M) float32:
    per sample ``W @ x + b`` and ReLU per stage, then the heads (products this small run
    faster inside one compiled call than as numpy calls)."""
    raw = np.empty((z.shape[0], head_weight.shape[0]), dtype=np.float32)
    for row in range(z.shape[0]):
        x = z[row].copy()
        for stage in range(len(weights)):
            y = np.dot(weights[stage], x) + biases[stage]
            x = np.maximum(y, np.float32(0.0))
        raw[row] = np.dot(head_weight, x) + head_bias
    return raw


@numba.njit(cache=True)
def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + np.exp(-x))


@numba.njit(cache=True)
def _unscaled(
    raw: np.ndarray,
    dead: np.ndarray,
    head: int,
    scales: np.ndarray,
    node_arc_mm: np.ndarray,
    contact_threshold_n: float,
):
    """The heads' outputs ``raw`` (B, H) float32 un-scaled to curvature, direction, force
    distribution, force, location and contact; with ``dead`` the fields of :func:`prediction`.

    ``scales``: (curvature min, span, direction min, span, components scale, force min, span,
    F_max), the un-scaling of the heads."""
    batch, m = dead.shape
    kappa = np.empty((batch, m))
    phi = np.empty((batch, m))
    distribution = np.empty((batch, m))
    force = np.empty(batch)
    location = np.empty(batch)
    contact = np.empty(batch, dtype=np.bool_)
    for b in range(batch):
        if head == _PAPER:
            for i in range(m):
                curvature = _sigmoid(raw[b, i]) * scales[1] + scales[0]
                kappa[b, i] = curvature if curvature > 0.0 else 0.0
                phi[b, i] = _sigmoid(raw[b, m + i]) * scales[3] + scales[2]
            offset = 2 * m
        else:
            for i in range(m):
                cx = np.tanh(raw[b, 2 * i]) * scales[4]
                cy = np.tanh(raw[b, 2 * i + 1]) * scales[4]
                kappa[b, i] = np.hypot(cx, cy)
                phi[b, i] = np.arctan2(cy, cx)
            offset = 2 * m
        best = 0
        for i in range(m):
            distribution[b, i] = _sigmoid(raw[b, offset + i]) * scales[7]
            if distribution[b, i] > distribution[b, best]:
                best = i
        magnitude = _sigmoid(raw[b, offset + m]) * scales[6] + scales[5]
        force[b] = magnitude if magnitude > 0.0 else 0.0
        contact[b] = force[b] > contact_threshold_n
        location[b] = node_arc_mm[best] if contact[b] else 0.0
    return kappa, phi, distribution, force, location, contact, dead


@numba.njit(cache=True)
def _unscaled_and_shape(
    raw: np.ndarray,
    dead: np.ndarray,
    head: int,
    scales: np.ndarray,
    node_arc_mm: np.ndarray,
    contact_threshold_n: float,
    cell_lengths_mm: np.ndarray,
):
    """:func:`_unscaled` and the shape integrated from its curvature without twist
    (:func:`~estimators.shape_integration.integrate_nodes` over the cell halves
    ``cell_lengths_mm``), in one call: the fields of an
    :class:`~estimators.interface.Estimate`, in its order."""
    kappa, phi, distribution, force, location, contact, dead = _unscaled(
        raw, dead, head, scales, node_arc_mm, contact_threshold_n
    )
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
        self._node_place = None
        if network.uses_actuators:
            embedding = encoder.actuator_embedding
            self._embedding_weight = _flushed_float32(embedding.weight.detach().numpy().T)
            self._embedding_bias = _flushed_float32(embedding.bias.detach().numpy())
            self._node_place = np.array(encoder.node_place.numpy(), dtype=np.float32)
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

    def predict(
        self, strains_ue: np.ndarray, features: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """The keys of :meth:`~estimators.learned.LearnedEstimator.predict` for (B, M) float64
        strains (µε, NaN for dead gratings; the caller has checked shape and infinities) and,
        for a network that reads them, the (B, 4) or (B, 7) actuator ``features``."""
        raw, dead = self._heads(strains_ue, features)
        return prediction(
            *_unscaled(raw, dead, self._head, self._scales, self._node_arc_mm, self._threshold)
        )

    def estimate(
        self,
        strains_ue: np.ndarray,
        cell_lengths_mm: np.ndarray,
        features: np.ndarray | None = None,
    ) -> Estimate:
        """The :class:`~estimators.interface.Estimate` of
        :meth:`~estimators.learned.LearnedEstimator.estimate` (the prediction, no twist, the
        shape integrated over the cell halves ``cell_lengths_mm`` (2M,) mm of
        :class:`~estimators.shape_integration.ShapeIntegrator`); strains and ``features`` as
        for :meth:`predict`."""
        raw, dead = self._heads(strains_ue, features)
        return Estimate(
            *_unscaled_and_shape(
                raw, dead, self._head, self._scales, self._node_arc_mm, self._threshold,
                cell_lengths_mm,
            )
        )  # fmt: skip

    def _heads(
        self, strains_ue: np.ndarray, actuator_features: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The heads' scaled outputs (B, H) float32 of (B, M) strains µε (and the (B, 4) or
        (B, 7) actuator features of a network that reads them), and the dead mask."""
        z, dead = _z_scores(
            np.ascontiguousarray(strains_ue, dtype=np.float64), self._mean, self._std
        )
        if self._encoder == _FC:
            raw = _fc_heads(z, self._weights, self._biases, self._head_weight, self._head_bias)
            return raw, dead
        extra = None
        if self._node_place is not None:
            if actuator_features is None:
                raise ValueError("CompiledNetwork: this network reads the actuator features")
            a = np.ascontiguousarray(actuator_features, dtype=np.float32)
            batch, m = z.shape
            extra = np.empty((batch, m, a.shape[1] + 1), dtype=np.float32)
            extra[:, :, :-1] = a[:, None, :]
            extra[:, :, -1] = self._node_place
        features = _conv_features(z, self._weights, self._biases, self._kernel_size, extra)
        if extra is not None:
            # the embedding row by row (stacked products, a row's bits those of a batch of 1)
            embedded = np.matmul(a[:, None, :], self._embedding_weight)[:, 0] + self._embedding_bias
            features = np.concatenate([features, np.maximum(embedded, np.float32(0.0))], axis=1)
        raw = np.matmul(self._head_weight, features[:, :, None])[:, :, 0] + self._head_bias
        return raw, dead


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
