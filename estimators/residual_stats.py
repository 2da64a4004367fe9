"""Each estimator's validation residuals (:class:`ResidualStats`): the measurement noise ``R`` of
its ``+kalman`` variant, measured by :func:`residual_variances` and stored as versioned JSON.

Units: 1/m (curvature vector), N (force), mm (location).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimators.interface import (
    CONTACT_THRESHOLD_N,
    Estimator,
)
from fbg_env.utils.atomic_files import atomic_write

#: Residual-stats file format version.
RESIDUALS_FORMAT_VERSION = 1


@dataclass(frozen=True)
class ResidualStats:
    """Mean squared validation residuals (estimate - truth) of one estimator, per channel.

    The second moment about zero (not about the mean) is stored: across devices and states a
    calibration bias is as random as noise, and the filter should not trust it away.

    Attributes:
        curvature_vector_var: (M, 2) residual variance of (c_x, c_y) per node, (1/m)^2.
        force_var: force-magnitude residual variance, N^2 (NaN: the estimator gives no force).
        location_var: contact-location residual variance over samples with contact, mm^2 (NaN:
            no force, or no contact in the validation set).
        num_samples: validation samples the statistics come from.
    """

    curvature_vector_var: np.ndarray
    force_var: float = math.nan
    location_var: float = math.nan
    num_samples: int = 0

    def __post_init__(self) -> None:
        var = np.array(self.curvature_vector_var, dtype=np.float64)
        if var.ndim != 2 or var.shape[1] != 2 or var.shape[0] < 1:
            raise ValueError(f"curvature_vector_var must have shape (M, 2), got {var.shape}")
        if not np.all(np.isfinite(var)) or np.any(var < 0):
            raise ValueError("curvature_vector_var must be finite and >= 0")
        var.setflags(write=False)
        object.__setattr__(self, "curvature_vector_var", var)
        for name in ("force_var", "location_var"):
            value = float(getattr(self, name))
            if not (math.isnan(value) or (math.isfinite(value) and value >= 0)):
                raise ValueError(f"{name} must be NaN or finite and >= 0, got {value}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "num_samples", int(self.num_samples))

    @property
    def num_nodes(self) -> int:
        return int(self.curvature_vector_var.shape[0])

    def to_dict(self) -> dict[str, object]:
        """JSON-safe dict (NaN stored as null)."""

        def nan_to_none(value: float) -> float | None:
            return None if math.isnan(value) else value

        return {
            "format_version": RESIDUALS_FORMAT_VERSION,
            "curvature_vector_var": self.curvature_vector_var.tolist(),
            "force_var": nan_to_none(self.force_var),
            "location_var": nan_to_none(self.location_var),
            "num_samples": self.num_samples,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> ResidualStats:
        """Inverse of :meth:`to_dict`; a wrong version or unknown keys raise ValueError."""
        if not isinstance(data, dict):
            raise ValueError(f"ResidualStats.from_dict expects a dict, got {type(data).__name__}")
        known = {"format_version", "curvature_vector_var", "force_var", "location_var"}
        unknown = sorted(set(data) - known - {"num_samples"})
        if unknown:
            raise ValueError(f"ResidualStats.from_dict: unknown keys {unknown}")
        version = data.get("format_version")
        if version != RESIDUALS_FORMAT_VERSION:
            raise ValueError(
                f"ResidualStats: format_version {version!r}, expected {RESIDUALS_FORMAT_VERSION}"
            )

        def none_to_nan(value: object) -> float:
            return math.nan if value is None else float(value)  # type: ignore[arg-type]

        return cls(
            curvature_vector_var=np.asarray(data["curvature_vector_var"], dtype=np.float64),
            force_var=none_to_nan(data.get("force_var")),
            location_var=none_to_nan(data.get("location_var")),
            num_samples=int(data.get("num_samples", 0)),  # type: ignore[arg-type]
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write as JSON atomically (temporary file in the same folder, then rename)."""
        atomic_write(path, lambda stream: json.dump(self.to_dict(), stream, indent=1), binary=False)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ResidualStats:
        """Read a file written by :meth:`save`; a corrupt file raises ValueError."""
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"ResidualStats: {path} is not valid JSON ({error})") from error
        return cls.from_dict(data)


def residual_variances(
    estimator: Estimator,
    strains_ue: np.ndarray,
    truth_curvature_vector_per_m: np.ndarray,
    truth_force_n: np.ndarray | None = None,
    truth_location_mm: np.ndarray | None = None,
    batch_size: int = 4096,
    actuators: np.ndarray | None = None,
) -> ResidualStats:
    """Validation residuals of ``estimator`` on N samples, per channel.

    The estimator is reset first and fed the samples in batches as independent rows (for a
    temporal estimator pass one trajectory at a time in order). The location residual uses only
    samples whose true force exceeds :data:`~estimators.interface.CONTACT_THRESHOLD_N`.

    Args:
        estimator: any estimator.
        strains_ue: (N, M) strains, µε.
        truth_curvature_vector_per_m: (N, M, 2) true curvature vectors (c_x, c_y), 1/m
            (``GroundTruth.curvature_vector_per_m``).
        truth_force_n: (N,) true contact force magnitude, N (None: force statistics NaN).
        truth_location_mm: (N,) true contact location, mm from the proximal end.
        batch_size: rows per ``estimate`` call.
        actuators: (N, 6) actuator rows (insertion mm, roll rad, bend rad and their changes
            over the last control step; (N, 3) without the changes), for an estimator that
            reads them (``uses_actuators``; ignored by the others).
    """
    strains = np.asarray(strains_ue, dtype=np.float64)
    truth_c = np.asarray(truth_curvature_vector_per_m, dtype=np.float64)
    if strains.ndim != 2 or truth_c.shape != (*strains.shape, 2):
        raise ValueError(
            "residual_variances: strains must be (N, M) and truth curvature vectors (N, M, 2), "
            f"got {strains.shape} and {truth_c.shape}"
        )
    n = strains.shape[0]
    if n < 1:
        raise ValueError("residual_variances: needs at least one sample")
    if estimator.uses_actuators and actuators is None:
        raise ValueError(f"residual_variances: {estimator.name} needs actuators (N, 6)")
    estimator.reset()
    curvature, force, location = [], [], []
    for start in range(0, n, int(batch_size)):
        rows = slice(start, start + int(batch_size))
        state = None if actuators is None else actuators[rows]
        est = estimator.estimate_with_actuators(strains[rows], state)
        curvature.append(
            est.curvature_per_m[..., None]
            * np.stack([np.cos(est.bend_direction_rad), np.sin(est.bend_direction_rad)], -1)
        )
        force.append(est.force_n)
        location.append(est.force_location_mm)
    curvature_var = np.mean((np.concatenate(curvature) - truth_c) ** 2, axis=0)
    force_var = location_var = math.nan
    est_force = np.concatenate(force)
    if truth_force_n is not None and np.all(np.isfinite(est_force)):
        truth_f = np.asarray(truth_force_n, dtype=np.float64).reshape(n)
        force_var = float(np.mean((est_force - truth_f) ** 2))
        if truth_location_mm is not None:
            truth_l = np.asarray(truth_location_mm, dtype=np.float64).reshape(n)
            touching = truth_f > CONTACT_THRESHOLD_N
            est_l = np.concatenate(location)
            if np.any(touching) and np.all(np.isfinite(est_l[touching])):
                location_var = float(np.mean((est_l[touching] - truth_l[touching]) ** 2))
    return ResidualStats(curvature_var, force_var, location_var, n)
