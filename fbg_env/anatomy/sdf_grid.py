"""A signed distance field sampled on a regular grid, read back by trilinear interpolation.

The kidney's analytic field (:meth:`fbg_env.anatomy.kidney.KidneyAnatomy.signed_distance`, a smooth
union of 14 primitives) costs ~1 us per point in numpy; the contact model asks for ~120 points
per substep, so the field is sampled once on a 0.5 mm grid (a few MB, cached on disk like the
meshes) and interpolated by a compiled kernel. Trilinear interpolation of a smooth field on a
0.5 mm grid is accurate to ~h^2 |curvature| / 8 = 0.03 mm in the contact band (a test measures
it against the analytic field); its gradient, the wall normal, is the exact derivative of the
interpolant.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np

from fbg_env.anatomy.meshing import sample_grid
from fbg_env.utils.atomic_files import atomic_write

#: Bumped whenever grids are sampled differently (invalidates cached files).
GRID_FORMAT_VERSION = 1


class SdfGrid:
    """Values of a signed distance field (mm) at the nodes of a regular grid.

    Args:
        values: (nx, ny, nz) distances at ``origin_mm + spacing_mm * (i, j, k)``, mm.
        origin_mm: (3,) position of node (0, 0, 0), mm.
        spacing_mm: node spacing, mm.
    """

    def __init__(self, values: np.ndarray, origin_mm: np.ndarray, spacing_mm: float) -> None:
        values = np.asarray(values, dtype=np.float32)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"values: expected a (nx, ny, nz) grid, each >= 2, got {values.shape}")
        if not spacing_mm > 0:
            raise ValueError(f"spacing_mm must be > 0, got {spacing_mm!r}")
        self.values = np.ascontiguousarray(values)
        self.origin_mm = np.asarray(origin_mm, dtype=np.float64).reshape(3)
        self.spacing_mm = float(spacing_mm)

    @classmethod
    def sample(
        cls,
        field: Callable[[np.ndarray], np.ndarray],
        lower_mm: np.ndarray,
        upper_mm: np.ndarray,
        spacing_mm: float,
    ) -> SdfGrid:
        """Sample ``field`` ((K, 3) mm -> (K,) mm) on the grid covering [lower, upper]."""
        lower = np.asarray(lower_mm, dtype=np.float64)
        upper = np.asarray(upper_mm, dtype=np.float64)
        if not spacing_mm > 0 or np.any(upper <= lower):
            raise ValueError("need spacing_mm > 0 and upper_mm > lower_mm on every axis")
        shape = tuple(int(n) for n in np.ceil((upper - lower) / spacing_mm).astype(int) + 1)
        values = sample_grid(field, lower, spacing_mm, shape).astype(np.float32)
        return cls(values, lower, spacing_mm)

    @classmethod
    def cached(
        cls,
        key: dict,
        field: Callable[[np.ndarray], np.ndarray],
        lower_mm: np.ndarray,
        upper_mm: np.ndarray,
        spacing_mm: float,
        cache_dir: str | os.PathLike,
    ) -> SdfGrid:
        """:meth:`sample`, stored once per ``key`` (a JSON-able description of the field) in
        ``cache_dir`` and memory-mapped from there afterwards (processes share the pages)."""
        record = json.dumps(
            {"key": key, "spacing": spacing_mm, "format": GRID_FORMAT_VERSION}, sort_keys=True
        )
        digest = hashlib.sha256(record.encode()).hexdigest()[:20]
        path = Path(cache_dir) / f"sdf_{digest}.npy"
        meta = path.with_suffix(".json")
        if path.exists() and meta.exists():
            info = json.loads(meta.read_text())
            return cls(np.load(path, mmap_mode="r"), np.array(info["origin_mm"]), spacing_mm)
        grid = cls.sample(field, lower_mm, upper_mm, spacing_mm)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Values first, then the record that marks them complete; both atomic.
        atomic_write(path, lambda stream: np.save(stream, grid.values))
        text = json.dumps({"origin_mm": grid.origin_mm.tolist(), "record": record})
        atomic_write(meta, lambda stream: stream.write(text), binary=False)
        return grid

    @property
    def upper_mm(self) -> np.ndarray:
        """(3,) position of the last grid node, mm."""
        return self.origin_mm + self.spacing_mm * (np.array(self.values.shape) - 1)

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (K,) mm and gradients (K, 3) at points (K, 3) mm. Outside the grid the
        value is that at the nearest grid point plus the distance to it (deep in tissue)."""
        points = np.ascontiguousarray(points_mm, dtype=np.float64).reshape(-1, 3)
        return _trilinear(points, self.origin_mm, 1.0 / self.spacing_mm, self.values)


@numba.njit(cache=True, inline="always")
def _cell(p: float, origin: float, inv_h: float, size: int) -> tuple[int, float, float]:
    """Grid cell index, fraction within it and squared distance (mm^2) beyond the grid of one
    coordinate ``p`` (mm) on an axis of ``size`` nodes from ``origin`` (mm)."""
    u = (p - origin) * inv_h
    top = size - 1.0
    outside2 = 0.0
    if u < 0.0:
        outside2 = (u / inv_h) ** 2
        u = 0.0
    elif u > top:
        outside2 = ((u - top) / inv_h) ** 2
        u = top
    i = min(int(u), size - 2)
    return i, u - i, outside2


@numba.njit(cache=True)
def trilinear_point(
    values: np.ndarray, origin: np.ndarray, inv_h: float, px: float, py: float, pz: float
) -> tuple[float, float, float, float]:
    """Distance (mm) and its gradient (3 floats) at one point of a grid (compiled; see
    :meth:`SdfGrid.query`): trilinear interpolation and its exact partial derivatives."""
    # Scalars only: no per-call allocation (this runs per contact element, per substep).
    i, fx, out_x = _cell(px, origin[0], inv_h, values.shape[0])
    j, fy, out_y = _cell(py, origin[1], inv_h, values.shape[1])
    m, fz, out_z = _cell(pz, origin[2], inv_h, values.shape[2])
    outside2 = 0.0
    outside2 += out_x
    outside2 += out_y
    outside2 += out_z
    c000 = values[i, j, m]
    c100 = values[i + 1, j, m]
    c010 = values[i, j + 1, m]
    c110 = values[i + 1, j + 1, m]
    c001 = values[i, j, m + 1]
    c101 = values[i + 1, j, m + 1]
    c011 = values[i, j + 1, m + 1]
    c111 = values[i + 1, j + 1, m + 1]
    c00 = c000 + (c100 - c000) * fx
    c10 = c010 + (c110 - c010) * fx
    c01 = c001 + (c101 - c001) * fx
    c11 = c011 + (c111 - c011) * fx
    c0 = c00 + (c10 - c00) * fy
    c1 = c01 + (c11 - c01) * fy
    distance = c0 + (c1 - c0) * fz + np.sqrt(outside2)
    dx0 = (c100 - c000) + ((c110 - c010) - (c100 - c000)) * fy
    dx1 = (c101 - c001) + ((c111 - c011) - (c101 - c001)) * fy
    gx = (dx0 + (dx1 - dx0) * fz) * inv_h
    gy = ((c10 - c00) + ((c11 - c01) - (c10 - c00)) * fz) * inv_h
    gz = (c1 - c0) * inv_h
    return distance, gx, gy, gz


@numba.njit(cache=True)
def _trilinear(
    points: np.ndarray, origin: np.ndarray, inv_h: float, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    count = points.shape[0]
    dist = np.empty(count)
    grad = np.empty((count, 3))
    for k in range(count):
        d, gx, gy, gz = trilinear_point(values, origin, inv_h, points[k, 0], points[k, 1],
                                        points[k, 2])  # fmt: skip
        dist[k] = d
        grad[k, 0], grad[k, 1], grad[k, 2] = gx, gy, gz
    return dist, grad
