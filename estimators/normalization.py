"""Input and target scaling of the learned estimators (paper III-A, III-B, III-C).

* Strains: per-node z-score ``(eps - E[eps]) / Std[eps]`` with mean and std (µε) of each grating
  over the *training* split, ignoring dead gratings (NaN). A dead grating is imputed as its node
  mean, i.e. 0 after z-scoring.
* Curvature (1/m) and bending direction (rad): min-max scaled to [0, 1] with one (min, max) pair
  each over all nodes of the training split ("the minimum/maximum values within the workspace");
  the direction is wrapped to (-pi, pi] before (``-pi`` and ``pi`` are one bending plane).
* Curvature vector (1/m, the ``components`` head): divided by the largest absolute component of
  the training split, so it lies in [-1, 1].
* Force magnitude (N): min-max scaled; the force distribution (N) is divided by ``F_max``, the
  largest training force.

Every scaler is a frozen dataclass with JSON-safe ``to_dict`` / ``from_dict`` (plain floats and
lists), so it can live in a ``torch.load(weights_only=True)`` checkpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Smallest std (µε) used to z-score a grating; a constant grating would otherwise divide by 0.
MIN_STRAIN_STD_UE = 1e-6


def _finite_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return result


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi]."""
    angle = np.asarray(angle_rad, dtype=np.float64)
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def _need_keys(where: str, data: Any, keys: tuple[str, ...]) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"{where}.from_dict expects a dict, got {type(data).__name__}")
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"{where}.from_dict: missing keys {missing}")


@dataclass(frozen=True, eq=False)
class StrainNormalizer:
    """Per-node z-score of strains.

    Attributes:
        mean_ue: (M,) mean strain of each grating over the training split, µε.
        std_ue: (M,) std of each grating, µε (>= :data:`MIN_STRAIN_STD_UE`).
    """

    mean_ue: np.ndarray
    std_ue: np.ndarray

    def __post_init__(self) -> None:
        mean = np.array(self.mean_ue, dtype=np.float64).reshape(-1)
        std = np.array(self.std_ue, dtype=np.float64).reshape(-1)
        if mean.shape != std.shape or mean.size < 1:
            raise ValueError(
                f"StrainNormalizer: mean and std need one shape (M,), got {mean.shape}, {std.shape}"
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("StrainNormalizer: mean must be finite and std finite and > 0")
        mean.setflags(write=False)
        std.setflags(write=False)
        object.__setattr__(self, "mean_ue", mean)
        object.__setattr__(self, "std_ue", std)

    @property
    def num_nodes(self) -> int:
        return int(self.mean_ue.shape[0])

    @classmethod
    def fit(cls, strains_ue: np.ndarray) -> StrainNormalizer:
        """Mean and std per node of (N, M) strains (µε), NaN (dead gratings) ignored.

        A grating dead in every row gets mean 0 and std 1 (its input is always imputed as 0).
        """
        strains = np.asarray(strains_ue, dtype=np.float64)
        if strains.ndim != 2 or strains.shape[0] < 1:
            raise ValueError(f"StrainNormalizer.fit: expected (N, M) strains, got {strains.shape}")
        valid = ~np.isnan(strains)
        count = valid.sum(axis=0)
        filled = np.where(valid, strains, 0.0)
        safe = np.maximum(count, 1)
        mean = filled.sum(axis=0) / safe
        var = (np.where(valid, strains - mean, 0.0) ** 2).sum(axis=0) / safe
        std = np.sqrt(var)
        mean = np.where(count > 0, mean, 0.0)
        std = np.where(count > 0, np.maximum(std, MIN_STRAIN_STD_UE), 1.0)
        return cls(mean, std)

    def transform(self, strains_ue: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, M) float32 z-scores with dead gratings (NaN) imputed as 0, and the dead mask."""
        strains = np.asarray(strains_ue, dtype=np.float64)
        dead = np.isnan(strains)
        z = (strains - self.mean_ue) / self.std_ue
        z[dead] = 0.0
        return z.astype(np.float32), dead

    def to_dict(self) -> dict[str, Any]:
        return {"mean_ue": self.mean_ue.tolist(), "std_ue": self.std_ue.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StrainNormalizer:
        _need_keys("StrainNormalizer", data, ("mean_ue", "std_ue"))
        return cls(np.asarray(data["mean_ue"], float), np.asarray(data["std_ue"], float))


@dataclass(frozen=True)
class MinMaxScaler:
    """``(x - minimum) / (maximum - minimum)``: [minimum, maximum] -> [0, 1] (any unit)."""

    minimum: float
    maximum: float

    def __post_init__(self) -> None:
        low = _finite_float("MinMaxScaler.minimum", self.minimum)
        high = _finite_float("MinMaxScaler.maximum", self.maximum)
        if high < low:
            raise ValueError(f"MinMaxScaler: maximum {high} < minimum {low}")
        object.__setattr__(self, "minimum", low)
        object.__setattr__(self, "maximum", high)

    @property
    def span(self) -> float:
        """maximum - minimum, or 1 for a degenerate (constant) range."""
        span = self.maximum - self.minimum
        return span if span > 0.0 else 1.0

    @classmethod
    def fit(cls, values: np.ndarray) -> MinMaxScaler:
        values = np.asarray(values, dtype=np.float64)
        if values.size < 1 or not np.all(np.isfinite(values)):
            raise ValueError("MinMaxScaler.fit: need finite values")
        return cls(float(values.min()), float(values.max()))

    def transform(self, values: np.ndarray) -> np.ndarray:
        return (np.asarray(values, dtype=np.float64) - self.minimum) / self.span

    def inverse(self, scaled: np.ndarray) -> np.ndarray:
        return np.asarray(scaled, dtype=np.float64) * self.span + self.minimum

    def to_dict(self) -> dict[str, float]:
        return {"minimum": self.minimum, "maximum": self.maximum}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MinMaxScaler:
        _need_keys("MinMaxScaler", data, ("minimum", "maximum"))
        return cls(data["minimum"], data["maximum"])


@dataclass(frozen=True)
class MaxAbsScaler:
    """``x / scale`` with ``scale`` the largest |x| of the training split: -> [-1, 1]."""

    scale: float

    def __post_init__(self) -> None:
        scale = _finite_float("MaxAbsScaler.scale", self.scale)
        if scale <= 0.0:
            raise ValueError(f"MaxAbsScaler.scale must be > 0, got {scale}")
        object.__setattr__(self, "scale", scale)

    @classmethod
    def fit(cls, values: np.ndarray) -> MaxAbsScaler:
        values = np.asarray(values, dtype=np.float64)
        if values.size < 1 or not np.all(np.isfinite(values)):
            raise ValueError("MaxAbsScaler.fit: need finite values")
        largest = float(np.max(np.abs(values)))
        return cls(largest if largest > 0.0 else 1.0)

    def transform(self, values: np.ndarray) -> np.ndarray:
        return np.asarray(values, dtype=np.float64) / self.scale

    def inverse(self, scaled: np.ndarray) -> np.ndarray:
        return np.asarray(scaled, dtype=np.float64) * self.scale

    def to_dict(self) -> dict[str, float]:
        return {"scale": self.scale}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MaxAbsScaler:
        _need_keys("MaxAbsScaler", data, ("scale",))
        return cls(data["scale"])


@dataclass(frozen=True)
class Normalization:
    """All scalers of one learned estimator, fitted on its training split.

    Attributes:
        strains: per-node z-score of the input, µε.
        curvature: min-max of curvature, 1/m (``paper`` head).
        direction: min-max of the bending direction phi_b, rad (``paper`` head).
        components: max-abs of the curvature vector components, 1/m (``components`` head).
        force: min-max of the force magnitude, N; ``force.maximum`` is F_max, the scale of the
            force distribution.
    """

    strains: StrainNormalizer
    curvature: MinMaxScaler
    direction: MinMaxScaler
    components: MaxAbsScaler
    force: MinMaxScaler

    @property
    def force_scale_n(self) -> float:
        """F_max (N): the force distribution's scale (1 if the training forces are all 0)."""
        return self.force.maximum if self.force.maximum > 0.0 else 1.0

    @classmethod
    def fit(cls, dataset: Any) -> Normalization:
        """Fit on a StrainDataset-like object (``strains_ue``, ``curvature_per_m``,
        ``bend_direction_rad``, ``curvature_vector_per_m``, ``force_n``): the training split."""
        force = np.asarray(dataset.force_n, dtype=np.float64)
        return cls(
            strains=StrainNormalizer.fit(dataset.strains_ue),
            curvature=MinMaxScaler.fit(dataset.curvature_per_m),
            direction=MinMaxScaler.fit(wrap_angle(dataset.bend_direction_rad)),
            components=MaxAbsScaler.fit(dataset.curvature_vector_per_m),
            force=MinMaxScaler(float(min(force.min(), 0.0)), float(force.max())),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "strains": self.strains.to_dict(),
            "curvature": self.curvature.to_dict(),
            "direction": self.direction.to_dict(),
            "components": self.components.to_dict(),
            "force": self.force.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Normalization:
        _need_keys(
            "Normalization", data, ("strains", "curvature", "direction", "components", "force")
        )
        return cls(
            strains=StrainNormalizer.from_dict(data["strains"]),
            curvature=MinMaxScaler.from_dict(data["curvature"]),
            direction=MinMaxScaler.from_dict(data["direction"]),
            components=MaxAbsScaler.from_dict(data["components"]),
            force=MinMaxScaler.from_dict(data["force"]),
        )


__all__ = [
    "MIN_STRAIN_STD_UE",
    "MaxAbsScaler",
    "MinMaxScaler",
    "Normalization",
    "StrainNormalizer",
    "wrap_angle",
]
