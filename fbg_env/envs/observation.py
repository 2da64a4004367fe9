"""The observation vector: what an agent sees, built only from an estimate (or raw strains).

Layout of the ``"estimate"`` observation (float32; every bound is a true bound, values are
clipped into it):

====================  =====  =====================================================  ==========
name                  size   meaning                                                bound
====================  =====  =====================================================  ==========
tip_position          3      estimated tip, tube base frame, / tube length          [-1, 1]
tip_direction         3      estimated tip tangent (unit vector), base frame        [-1, 1]
curvature_profile     2*K    mean (kappa cos phi, kappa sin phi) over K arc bins,   [-1, 1]
                             / curvature_scale
force                 1      estimated contact force / force_scale                  [0, 1]
force_location        1      estimated contact location / tube length               [0, 1]
contact               1      1 if a contact is estimated                            [0, 1]
target_relative       3      target - estimated tip, base frame, / target_scale     [-1, 1]
actuators             3      insertion (0..1 of range), roll / pi, bend / max       [-1, 1]
force_profile         P      largest value of the estimated force distribution in   [0, 1]
                             each of P arc bins, / force_scale (only when
                             ``force_profile_bins`` P > 0; default 0: no block)
====================  =====  =====================================================  ==========

The ``"raw"`` observation replaces the first six blocks with the M strains / strain_scale
([-1, 1], dead gratings imputed as 0) and measures the target from the tube base.

Each layout is an :class:`ObservationType` (:class:`EstimatedObservation`,
:class:`RawStrainObservation`), chosen by :func:`make_observation`; each has its ``space``, an
``encode`` (physical quantities in, bounded vector out) and a ``decode`` (vector back to mm, N,
rad), so no consumer needs the scales.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from numbers import Real
from typing import ClassVar

import numba
import numpy as np
from gymnasium import spaces

from fbg_env.estimation.interface import Estimate
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.validation import checked_int


@dataclass(frozen=True)
class ObservationScales:
    """Normalisation of the observation (each block is divided by its scale, then clipped).

    Attributes:
        curvature_scale_per_m: curvature mapped to 1, 1/m (a little above the 118 1/m of a
            270 deg bend).
        force_scale_n: contact force mapped to 1, N.
        target_scale_mm: distance mapped to 1, mm.
        strain_scale_ue: strain mapped to 1, microstrain (max bend gives ~4500).
        curvature_bins: K, the number of arc bins of the compact curvature profile.
        force_profile_bins: P, the number of arc bins of the coarse force profile (0: the
            observation carries the dominant contact only, no profile block).
    """

    curvature_scale_per_m: float = 150.0
    force_scale_n: float = 2.0
    target_scale_mm: float = 150.0
    strain_scale_ue: float = 6000.0
    curvature_bins: int = 8
    force_profile_bins: int = 0

    def __post_init__(self) -> None:
        for name, low in (("curvature_bins", 1), ("force_profile_bins", 0)):
            value = checked_int(getattr(self, name), f"ObservationScales.{name}", minimum=low)
            object.__setattr__(self, name, value)
        scales = [f.name for f in fields(self) if not f.name.endswith("_bins")]
        bad = [n for n in scales if not _positive_number(getattr(self, n))]
        if bad:
            raise ValueError(
                f"ObservationScales.{bad[0]} must be a number > 0, got {getattr(self, bad[0])!r}"
            )


def _positive_number(value: object) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool) and value > 0


@dataclass(frozen=True)
class DecodedObservation:
    """An observation vector read back into physical units (the inverse of ``encode`` up to
    clipping and float32 rounding).

    Attributes:
        target_base_mm: (3,) the target in the tube base frame, mm.
        insertion_mm: insertion of the tube base, mm.
        roll_rad: roll about the entry axis, rad.
        bend_rad: tendon bend, rad.
        tip_mm: (3,) estimated tip in the tube base frame, mm (``"estimate"`` only, else None).
        tip_direction: (3,) estimated tip tangent (``"estimate"`` only).
        curvature_profile_per_m: (K, 2) mean (c_x, c_y) per arc bin, 1/m (``"estimate"`` only).
        force_n: estimated contact force, N (``"estimate"`` only).
        force_location_mm: estimated contact location from the proximal end, mm
            (``"estimate"`` only).
        contact: whether a contact is estimated (``"estimate"`` only).
        strains_ue: (M,) strains, microstrain (``"raw"`` only; dead gratings read 0).
        force_profile_n: (P,) largest estimated force distribution value per arc bin, N
            (``"estimate"`` with ``force_profile_bins`` P > 0 only).
    """

    target_base_mm: np.ndarray
    insertion_mm: float
    roll_rad: float
    bend_rad: float
    tip_mm: np.ndarray | None = None
    tip_direction: np.ndarray | None = None
    curvature_profile_per_m: np.ndarray | None = None
    force_n: float | None = None
    force_location_mm: float | None = None
    contact: bool | None = None
    strains_ue: np.ndarray | None = None
    force_profile_n: np.ndarray | None = None


class ObservationType(ABC):
    """A flat float32 observation layout: named blocks, a bounded ``Box`` space, encode/decode.

    Args:
        num_nodes: number of sensing nodes M (strains per reading), >= 1.
        scope: the scope the actuator block is normalised by.
        scales: normalisation of the blocks (default :class:`ObservationScales()`).
    """

    #: ``"estimate"`` or ``"raw"``.
    kind: ClassVar[str]

    def __init__(
        self, num_nodes: int, scope: ScopeConfig, scales: ObservationScales | None = None
    ) -> None:
        num_nodes = checked_int(num_nodes, "num_nodes", minimum=1)
        if not isinstance(scope, ScopeConfig):
            raise TypeError(f"scope must be a ScopeConfig, got {type(scope).__name__}")
        if scales is not None and not isinstance(scales, ObservationScales):
            raise TypeError(f"scales must be ObservationScales, got {type(scales).__name__}")
        self.num_nodes = int(num_nodes)
        self.scope = scope
        self.scales = scales if scales is not None else ObservationScales()
        self.blocks: dict[str, int] = self._blocks()
        self.size = sum(self.blocks.values())
        low = np.full(self.size, -1.0, dtype=np.float32)
        for name in self._non_negative:
            if name in self.blocks:
                low[self.slices()[name]] = 0.0
        #: The observation space (a ``gymnasium.spaces.Box``; every bound is a true bound).
        self.space = spaces.Box(
            low=low, high=np.ones(self.size, dtype=np.float32), dtype=np.float32
        )
        self._low64 = self.space.low.astype(np.float64)
        self._high64 = self.space.high.astype(np.float64)

    _non_negative: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def _blocks(self) -> dict[str, int]:
        """Block names and sizes, in vector order."""

    def encode(
        self,
        strains_ue: np.ndarray,
        estimate: Estimate | None,
        target_base_mm: np.ndarray,
        actuators: np.ndarray,
        index: int = 0,
    ) -> np.ndarray:
        """The observation of one reading: the (M,) strains (microstrain), row ``index`` of the
        estimate (ignored by ``"raw"``), the target in the tube base frame (mm) and the output of
        :meth:`actuator_block`."""
        return self._encode(strains_ue, estimate, target_base_mm, actuators, index)

    @abstractmethod
    def _encode(self, strains_ue, estimate, target_base_mm, actuators, index) -> np.ndarray:
        """:meth:`encode` of this layout."""

    def encode_rows(
        self,
        strains_ue: np.ndarray,
        estimate: Estimate | None,
        target_base_mm: np.ndarray,
        actuators: np.ndarray,
        rows: np.ndarray,
    ) -> np.ndarray:
        """:meth:`encode` of B readings at once, (B, size) float32, each row the bits
        :meth:`encode` gives it: the (B, M) strains, rows ``rows`` (B,) of the estimate, the
        (B, 3) targets in the tube base frame (mm) and the (B, 3) output of
        :meth:`actuator_rows` (the native vector env's sub-envs, one call)."""
        return self._encode_rows(strains_ue, estimate, target_base_mm, actuators, rows)

    @abstractmethod
    def _encode_rows(self, strains_ue, estimate, target_base_mm, actuators, rows) -> np.ndarray:
        """:meth:`encode_rows` of this layout."""

    @abstractmethod
    def decode(self, observation: np.ndarray) -> DecodedObservation:
        """``observation`` (shape ``(size,)``) back in mm, N, rad and microstrain."""

    def slices(self) -> dict[str, slice]:
        """Where each named block sits in the vector."""
        out, start = {}, 0
        for name, size in self.blocks.items():
            out[name] = slice(start, start + size)
            start += size
        return out

    def actuator_block(self, insertion_mm: float, roll_rad: float, bend_rad: float) -> np.ndarray:
        """Insertion (mm), roll (rad) and bend (rad) normalised to [-1, 1]."""
        low, high = self.scope.insertion_range_mm
        return np.array(
            [
                2.0 * (insertion_mm - low) / (high - low) - 1.0,
                roll_rad / np.pi,
                bend_rad / self.scope.max_bend_rad,
            ]
        )

    def actuator_rows(self, actuators: np.ndarray) -> np.ndarray:
        """:meth:`actuator_block` of each row of (B, 3) actuator states (insertion mm, roll
        rad, bend rad), (B, 3): the same arithmetic element by element."""
        low, high = self.scope.insertion_range_mm
        out = np.empty((actuators.shape[0], 3))
        out[:, 0] = 2.0 * (actuators[:, 0] - low) / (high - low) - 1.0
        out[:, 1] = actuators[:, 1] / np.pi
        out[:, 2] = actuators[:, 2] / self.scope.max_bend_rad
        return out

    def _as_vector(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        if o.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {o.shape}")
        return o

    def _decode_common(self, o: np.ndarray, target_base_mm: np.ndarray) -> dict:
        """The actuator block of ``o`` in mm and rad, with the target (mm)."""
        insertion_frac, roll_norm, bend_norm = o[self.slices()["actuators"]]
        low, high = self.scope.insertion_range_mm
        return {
            "target_base_mm": target_base_mm,
            "insertion_mm": float(low + 0.5 * (insertion_frac + 1.0) * (high - low)),
            "roll_rad": float(roll_norm) * math.pi,
            "bend_rad": float(bend_norm) * self.scope.max_bend_rad,
        }

    def _bounded(self, vector: np.ndarray) -> np.ndarray:
        """``vector`` (float64, changed in place) as float32, NaN as 0, clipped into the space.

        Clipping first and zeroing NaN after gives the values of ``nan_to_num`` (NaN 0, +-inf
        +-1) followed by the clip, since every bound is -1, 0 or 1: an infinity ends on its
        bound either way and 0 lies inside every block (at a fifth of ``nan_to_num``'s time).
        """
        vector.clip(self._low64, self._high64, out=vector)
        vector[np.isnan(vector)] = 0.0
        return vector.astype(np.float32)


class EstimatedObservation(ObservationType):
    """The ``"estimate"`` layout: what an estimator makes of the strains (see the module table)."""

    kind = "estimate"
    _non_negative = ("force", "force_location", "contact", "force_profile")

    def __init__(
        self, num_nodes: int, scope: ScopeConfig, scales: ObservationScales | None = None
    ) -> None:
        super().__init__(num_nodes, scope, scales)
        k = self.scales.curvature_bins
        self._bins = np.array_split(np.arange(self.num_nodes), k)
        # (K, M) averaging matrix: row b is the mean over bin b's nodes (an empty bin, with
        # fewer nodes than bins, reads 0).
        self._bin_mean = np.zeros((k, self.num_nodes))
        for row, nodes in enumerate(self._bins):
            if len(nodes):
                self._bin_mean[row, nodes] = 1.0 / len(nodes)
        s = self.scales
        #: What the blocks are divided by: tube length, curvature, force, target scales.
        self._divisors = np.array(
            [scope.tube_length_mm, s.curvature_scale_per_m, s.force_scale_n, s.target_scale_mm]
        )
        profile = s.force_profile_bins
        if profile > self.num_nodes:
            raise ValueError(
                f"ObservationScales.force_profile_bins must be at most num_nodes="
                f"{self.num_nodes} (each bin holds a node), got {profile}"
            )
        # The compiled kernel writes the blocks before the force profile; the profile block
        # (the last, when there is one) is the maximum over each bin's nodes.
        fixed = self.size - profile
        self._kernel_low, self._kernel_high = self._low64[:fixed], self._high64[:fixed]
        self._profile_starts = np.array(
            [nodes[0] for nodes in np.array_split(np.arange(self.num_nodes), max(profile, 1))]
        )

    def _blocks(self) -> dict[str, int]:
        return {
            "tip_position": 3,
            "tip_direction": 3,
            "curvature_profile": 2 * self.scales.curvature_bins,
            "force": 1,
            "force_location": 1,
            "contact": 1,
            "target_relative": 3,
            "actuators": 3,
            **({"force_profile": p} if (p := self.scales.force_profile_bins) else {}),
        }

    def _force_profile(self, distribution_n: np.ndarray) -> np.ndarray:
        """The (..., P) float32 force-profile block of (..., M) force distributions (N): the
        largest value over each bin's nodes / force scale, clipped into [0, 1], NaN as 0 (an
        estimator without force)."""
        peaks = np.maximum.reduceat(distribution_n, self._profile_starts, axis=-1)
        peaks = peaks / self.scales.force_scale_n
        peaks.clip(0.0, 1.0, out=peaks)
        peaks[np.isnan(peaks)] = 0.0
        return peaks.astype(np.float32)

    def _encode(self, strains_ue, estimate, target_base_mm, actuators, index) -> np.ndarray:
        if estimate is None:
            raise TypeError("an 'estimate' observation needs an Estimate, got None")
        return self.from_estimate(estimate, index, target_base_mm, actuators)

    def from_estimate(
        self,
        estimate: Estimate,
        index: int,
        target_base_mm: np.ndarray,
        actuators: np.ndarray,
    ) -> np.ndarray:
        """Observation from row ``index`` of an :class:`~fbg_env.estimation.Estimate`.

        ``target_base_mm`` is the target in the tube base frame (mm); ``actuators`` the output
        of :meth:`actuator_block`.
        """
        tip = estimate.tip_mm[index]
        offset = tip - estimate.node_positions_mm[index, -1]
        kappa = estimate.curvature_per_m[index]
        phi = estimate.bend_direction_rad[index]
        # The products stay numpy's (its BLAS sums in its own order, its sin/cos are its own);
        # the compiled kernel only divides, places and clips.
        vector = _estimate_vector(
            tip, offset, math.sqrt(float(offset @ offset)),
            self._bin_mean @ (kappa * np.cos(phi)), self._bin_mean @ (kappa * np.sin(phi)),
            float(estimate.force_n[index]), float(estimate.force_location_mm[index]),
            float(estimate.contact[index]), np.asarray(target_base_mm, dtype=np.float64),
            actuators, self._divisors, self._kernel_low, self._kernel_high,
        )  # fmt: skip
        if not self.scales.force_profile_bins:
            return vector
        profile = self._force_profile(estimate.force_distribution_n[index].astype(np.float64))
        return np.concatenate([vector, profile])

    def from_estimate_rows(
        self,
        estimate: Estimate,
        rows: np.ndarray,
        target_base_mm: np.ndarray,
        actuators: np.ndarray,
    ) -> np.ndarray:
        """:meth:`from_estimate` of rows ``rows`` (B,) of ``estimate``, with (B, 3) targets
        (mm) and (B, 3) actuator blocks: (B, size) float32."""
        rows = np.asarray(rows, dtype=np.int64)
        tips = estimate.tip_mm[rows]
        offsets = tips - estimate.node_positions_mm[rows, -1]
        kappa = estimate.curvature_per_m[rows]
        phi = estimate.bend_direction_rad[rows]
        # from_estimate's products, stacked: numpy computes a stacked product matrix by matrix
        # with the BLAS call of one (a matrix-matrix product would sum in another order), and
        # the compiled kernel divides, places and clips each row as from_estimate's does.
        components = np.stack([kappa * np.cos(phi), kappa * np.sin(phi)], axis=1)  # (B, 2, M)
        means = np.matmul(self._bin_mean, components[..., None])[..., 0]  # (B, 2, K)
        norms = np.sqrt(np.matmul(offsets[:, None, :], offsets[:, :, None])[:, 0, 0])
        vectors = _estimate_vectors(
            tips, offsets, norms, means, estimate.force_n[rows].astype(np.float64),
            estimate.force_location_mm[rows].astype(np.float64),
            estimate.contact[rows].astype(np.float64),
            np.asarray(target_base_mm, dtype=np.float64), np.asarray(actuators, np.float64),
            self._divisors, self._kernel_low, self._kernel_high,
        )  # fmt: skip
        if not self.scales.force_profile_bins:
            return vectors
        profile = self._force_profile(estimate.force_distribution_n[rows].astype(np.float64))
        return np.concatenate([vectors, profile], axis=1)

    def _encode_rows(self, strains_ue, estimate, target_base_mm, actuators, rows) -> np.ndarray:
        if estimate is None:
            raise TypeError("an 'estimate' observation needs an Estimate, got None")
        return self.from_estimate_rows(estimate, rows, target_base_mm, actuators)

    def decode(self, observation: np.ndarray) -> DecodedObservation:
        o = self._as_vector(observation)
        s, sl = self.scales, self.slices()
        length = self.scope.tube_length_mm
        tip = o[sl["tip_position"]] * length
        target = tip + o[sl["target_relative"]] * s.target_scale_mm
        return DecodedObservation(
            **self._decode_common(o, target),
            tip_mm=tip,
            tip_direction=o[sl["tip_direction"]].copy(),
            curvature_profile_per_m=o[sl["curvature_profile"]].reshape(-1, 2)
            * s.curvature_scale_per_m,
            force_n=float(o[sl["force"]][0]) * s.force_scale_n,
            force_location_mm=float(o[sl["force_location"]][0]) * length,
            contact=float(o[sl["contact"]][0]) > 0.5,
            force_profile_n=(
                o[sl["force_profile"]] * s.force_scale_n if "force_profile" in sl else None
            ),
        )


class RawStrainObservation(ObservationType):
    """The ``"raw"`` layout: the M strains, the target from the tube base and the actuators."""

    kind = "raw"

    def __init__(
        self, num_nodes: int, scope: ScopeConfig, scales: ObservationScales | None = None
    ) -> None:
        if isinstance(scales, ObservationScales) and scales.force_profile_bins:
            raise ValueError(
                "the 'raw' observation has no force profile (it carries no estimate): "
                f"force_profile_bins must be 0, got {scales.force_profile_bins}"
            )
        super().__init__(num_nodes, scope, scales)

    def _blocks(self) -> dict[str, int]:
        return {"strains": self.num_nodes, "target_relative": 3, "actuators": 3}

    def _encode(self, strains_ue, estimate, target_base_mm, actuators, index) -> np.ndarray:
        return self.from_strains(strains_ue, target_base_mm, actuators)

    def from_strains(
        self, strains_ue: np.ndarray, target_base_mm: np.ndarray, actuators: np.ndarray
    ) -> np.ndarray:
        """The raw observation: strains (dead gratings as 0), target from the tube base."""
        strains = np.nan_to_num(np.asarray(strains_ue, dtype=np.float64), nan=0.0)
        parts = [
            strains / self.scales.strain_scale_ue,
            target_base_mm / self.scales.target_scale_mm,
            actuators,
        ]
        return self._bounded(
            np.concatenate([np.ravel(np.asarray(p, dtype=np.float64)) for p in parts])
        )

    def _encode_rows(self, strains_ue, estimate, target_base_mm, actuators, rows) -> np.ndarray:
        strains = np.nan_to_num(np.asarray(strains_ue, dtype=np.float64), nan=0.0)
        vectors = np.concatenate(
            [
                strains / self.scales.strain_scale_ue,
                np.asarray(target_base_mm, dtype=np.float64) / self.scales.target_scale_mm,
                np.asarray(actuators, dtype=np.float64),
            ],
            axis=1,
        )
        return self._bounded(vectors)

    def decode(self, observation: np.ndarray) -> DecodedObservation:
        o = self._as_vector(observation)
        s, sl = self.scales, self.slices()
        return DecodedObservation(
            **self._decode_common(o, o[sl["target_relative"]] * s.target_scale_mm),
            strains_ue=o[sl["strains"]] * s.strain_scale_ue,
        )


#: Observation kinds -> their types.
OBSERVATION_TYPES: dict[str, type[ObservationType]] = {
    EstimatedObservation.kind: EstimatedObservation,
    RawStrainObservation.kind: RawStrainObservation,
}


def make_observation(
    kind: str, num_nodes: int, scope: ScopeConfig, scales: ObservationScales | None = None
) -> ObservationType:
    """The observation type of ``kind`` (``"estimate"`` or ``"raw"``, see the module table)."""
    if kind not in OBSERVATION_TYPES:
        raise ValueError(f"observation kind must be 'estimate' or 'raw', got {kind!r}")
    return OBSERVATION_TYPES[kind](num_nodes, scope, scales)


def ObservationBuilder(
    kind: str, num_nodes: int, scope: ScopeConfig, scales: ObservationScales | None = None
) -> ObservationType:
    """Deprecated: use :func:`make_observation` (same arguments)."""
    warnings.warn(
        "ObservationBuilder is deprecated; use fbg_env.envs.observation.make_observation",
        DeprecationWarning,
        stacklevel=2,
    )
    return make_observation(kind, num_nodes, scope, scales)


@numba.njit(cache=True)
def _bounded_value(value: float, low: float, high: float) -> float:
    """``value`` clipped into [``low``, ``high``] as ``np.clip`` does (NaN stays NaN; ``x > low``
    and ``x < high`` pick, so -0 against a bound of 0 gives the bound), then NaN as 0."""
    if np.isnan(value):
        return 0.0
    value = value if value > low else low
    return value if value < high else high


@numba.njit(cache=True)
def _estimate_vectors(
    tips: np.ndarray,
    offsets: np.ndarray,
    norms: np.ndarray,
    means: np.ndarray,
    force: np.ndarray,
    location: np.ndarray,
    contact: np.ndarray,
    target_base: np.ndarray,
    actuators: np.ndarray,
    divisors: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """:func:`_estimate_vector` of B rows, (B, size) float32: ``means`` (B, 2, K) holds each
    row's mean curvature components, the other arguments are the rows of its own."""
    out = np.empty((tips.shape[0], low.shape[0]), dtype=np.float32)
    for b in range(tips.shape[0]):
        out[b] = _estimate_vector(
            tips[b], offsets[b], norms[b], means[b, 0], means[b, 1], force[b], location[b],
            contact[b], target_base[b], actuators[b], divisors, low, high,
        )  # fmt: skip
    return out


@numba.njit(cache=True)
def _estimate_vector(
    tip: np.ndarray,
    offset: np.ndarray,
    norm: float,
    mean_cx: np.ndarray,
    mean_cy: np.ndarray,
    force: float,
    location: float,
    contact: float,
    target_base: np.ndarray,
    actuators: np.ndarray,
    divisors: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """The float32 ``"estimate"`` observation (see the module table) of a tip (3,) mm, the
    offset (3,) mm from the last node to it and that offset's ``norm`` (mm), the bins' mean
    curvature components (K,) 1/m, force (N), location (mm) and contact (1 or 0), the target
    in the base frame (3,) mm and the actuator block (3,); ``divisors`` are the tube length
    (mm), curvature (1/m), force (N) and target (mm) scales, ``low``/``high`` the space's
    bounds. Element by element the numpy steps it replaces: the same divisions, the tube axis
    (0, 0, 1) as the direction of an offset of norm <= 1e-9, a non-finite force or location
    read as 0 (an estimator without force), the clip of :meth:`ObservationType._bounded`."""
    length, curvature_scale, force_scale, target_scale = (
        divisors[0], divisors[1], divisors[2], divisors[3],
    )  # fmt: skip
    k = mean_cx.shape[0]
    out = np.empty(low.shape[0])
    for i in range(3):
        out[i] = tip[i] / length
        out[3 + i] = offset[i] / norm if norm > 1e-9 else (1.0 if i == 2 else 0.0)
        out[9 + 2 * k + i] = (target_base[i] - tip[i]) / target_scale
        out[12 + 2 * k + i] = actuators[i]
    for b in range(k):
        out[6 + 2 * b] = mean_cx[b] / curvature_scale
        out[7 + 2 * b] = mean_cy[b] / curvature_scale
    out[6 + 2 * k] = (force if np.isfinite(force) else 0.0) / force_scale
    out[7 + 2 * k] = (location if np.isfinite(location) else 0.0) / length
    out[8 + 2 * k] = contact
    vector = np.empty(out.shape[0], dtype=np.float32)
    for i in range(out.shape[0]):
        vector[i] = _bounded_value(out[i], low[i], high[i])
    return vector
