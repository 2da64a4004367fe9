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
====================  =====  =====================================================  ==========

The ``"raw"`` observation replaces the first six blocks with the M strains / strain_scale
([-1, 1], dead gratings imputed as 0) and measures the target from the tube base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from fbg_env.sim.scope_config import ScopeConfig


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
    """

    curvature_scale_per_m: float = 150.0
    force_scale_n: float = 2.0
    target_scale_mm: float = 150.0
    strain_scale_ue: float = 6000.0
    curvature_bins: int = 8


class ObservationBuilder:
    """Builds flat float32 observations of kind ``"estimate"`` or ``"raw"``."""

    def __init__(
        self,
        kind: str,
        num_nodes: int,
        scope: ScopeConfig,
        scales: ObservationScales | None = None,
    ) -> None:
        if kind not in ("estimate", "raw"):
            raise ValueError(f"observation kind must be 'estimate' or 'raw', got {kind!r}")
        self.kind = kind
        self.num_nodes = int(num_nodes)
        self.scope = scope
        self.scales = scales if scales is not None else ObservationScales()
        k = self.scales.curvature_bins
        if kind == "estimate":
            self.blocks = {
                "tip_position": 3,
                "tip_direction": 3,
                "curvature_profile": 2 * k,
                "force": 1,
                "force_location": 1,
                "contact": 1,
                "target_relative": 3,
                "actuators": 3,
            }
        else:
            self.blocks = {"strains": self.num_nodes, "target_relative": 3, "actuators": 3}
        self.size = sum(self.blocks.values())
        low = np.full(self.size, -1.0, dtype=np.float32)
        if kind == "estimate":
            start = 3 + 3 + 2 * k
            low[start : start + 3] = 0.0  # force, location and contact are non-negative
        self.space = spaces.Box(
            low=low, high=np.ones(self.size, dtype=np.float32), dtype=np.float32
        )
        self._low64 = self.space.low.astype(np.float64)
        self._high64 = self.space.high.astype(np.float64)
        self._bins = np.array_split(np.arange(self.num_nodes), k)
        # (K, M) averaging matrix: row b is the mean over bin b's nodes (an empty bin, with
        # fewer nodes than bins, reads 0).
        self._bin_mean = np.zeros((k, self.num_nodes))
        for row, nodes in enumerate(self._bins):
            if len(nodes):
                self._bin_mean[row, nodes] = 1.0 / len(nodes)

    def slices(self) -> dict[str, slice]:
        """Where each named block sits in the vector."""
        out, start = {}, 0
        for name, size in self.blocks.items():
            out[name] = slice(start, start + size)
            start += size
        return out

    def actuator_block(self, insertion_mm: float, roll_rad: float, bend_rad: float) -> np.ndarray:
        low, high = self.scope.insertion_range_mm
        return np.array(
            [
                2.0 * (insertion_mm - low) / (high - low) - 1.0,
                roll_rad / np.pi,
                bend_rad / self.scope.max_bend_rad,
            ]
        )

    def from_estimate(
        self,
        estimate,
        index: int,
        target_base_mm: np.ndarray,
        actuators: np.ndarray,
    ) -> np.ndarray:
        """Observation from row ``index`` of an :class:`~estimators.interface.Estimate`.

        ``target_base_mm`` is the target in the tube base frame (mm); ``actuators`` the output
        of :meth:`actuator_block`.
        """
        s = self.scales
        length = self.scope.tube_length_mm
        tip = estimate.tip_mm[index]
        direction = tip - estimate.node_positions_mm[index, -1]
        norm = math.sqrt(float(direction @ direction))
        direction = direction / norm if norm > 1e-9 else _AXIAL
        kappa = estimate.curvature_per_m[index]
        phi = estimate.bend_direction_rad[index]
        # bin by bin: the (c_x, c_y) means, interleaved
        profile = np.empty(2 * self.scales.curvature_bins)
        profile[0::2] = self._bin_mean @ (kappa * np.cos(phi))
        profile[1::2] = self._bin_mean @ (kappa * np.sin(phi))
        out = np.empty(self.size)
        k2 = profile.shape[0]
        out[0:3] = tip / length
        out[3:6] = direction
        out[6 : 6 + k2] = profile / s.curvature_scale_per_m
        out[6 + k2] = _finite_or_zero(estimate.force_n[index]) / s.force_scale_n
        out[7 + k2] = _finite_or_zero(estimate.force_location_mm[index]) / length
        out[8 + k2] = float(estimate.contact[index])
        out[9 + k2 : 12 + k2] = (target_base_mm - tip) / s.target_scale_mm
        out[12 + k2 :] = actuators
        return self._bounded(out)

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
        return self._finish(parts)

    def _finish(self, parts) -> np.ndarray:
        return self._bounded(
            np.concatenate([np.ravel(np.asarray(p, dtype=np.float64)) for p in parts])
        )

    def _bounded(self, vector: np.ndarray) -> np.ndarray:
        """``vector`` (float64) as float32, NaN as 0, clipped into the space."""
        np.nan_to_num(vector, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        np.clip(vector, self._low64, self._high64, out=vector)
        return vector.astype(np.float32)


#: The tube axis in its base frame: the tip direction when the estimate gives none.
_AXIAL = np.array([0.0, 0.0, 1.0])
_AXIAL.setflags(write=False)


def _finite_or_zero(value: float) -> float:
    """``value`` as a float, 0 where it is NaN or infinite (an estimator without force)."""
    number = float(value)
    return number if math.isfinite(number) else 0.0
