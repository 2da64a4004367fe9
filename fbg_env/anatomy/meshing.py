"""Triangle meshes of signed-distance fields (Naive Surface Nets) and atomic OBJ files.

Convention: the region where the field is negative is the *lumen*, the free space the scope moves
in, and every triangle's normal (right-hand rule on its vertex order) points into it. For a closed
surface around the lumen the divergence-theorem volume ``sum(v0 . (v1 x v2)) / 6`` is therefore
*negative*, minus the lumen volume. Units follow the field, mm throughout this package.

Meshing a kidney::

    lower, upper = anatomy.bounds_mm()
    vertices, faces = surface_mesh(anatomy.signed_distance, lower, upper, voxel_mm=0.75)
    write_obj(path, vertices, faces)
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.utils.atomic_files import atomic_write

__all__ = ["mesh_cache_path", "read_obj", "surface_mesh", "tube_mesh", "write_obj"]

SDF = Callable[[np.ndarray], np.ndarray]

_CHUNK_POINTS = 1 << 18  # points per sdf call while sampling the grid (bounds memory)


def _evaluate(sdf: SDF, points: np.ndarray, what: str) -> np.ndarray:
    values = np.asarray(sdf(points), dtype=np.float64).reshape(-1)
    if values.shape[0] != points.shape[0]:
        raise ValueError(
            f"sdf: expected {points.shape[0]} values for (N, 3) points, got shape "
            f"{np.shape(values)}"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError(f"sdf: returned non-finite values at {what}")
    return values


def sample_grid(sdf: SDF, lower: np.ndarray, voxel: float, shape: tuple[int, int, int]):
    """Field values at the grid nodes ``lower + voxel * (i, j, k)``, shape ``shape``."""
    nx, ny, nz = shape
    values = np.empty(shape, dtype=np.float64)
    j, k = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    plane = np.column_stack([j.ravel(), k.ravel()]) * voxel + lower[1:]
    slab = max(1, _CHUNK_POINTS // plane.shape[0])
    for start in range(0, nx, slab):
        stop = min(nx, start + slab)
        xs = lower[0] + voxel * np.arange(start, stop)
        points = np.empty((stop - start, plane.shape[0], 3))
        points[:, :, 0] = xs[:, None]
        points[:, :, 1:] = plane[None, :, :]
        values[start:stop] = _evaluate(sdf, points.reshape(-1, 3), "grid nodes").reshape(
            stop - start, ny, nz
        )
    return values


def surface_mesh(
    sdf: SDF,
    lower_mm: np.ndarray | tuple[float, float, float],
    upper_mm: np.ndarray | tuple[float, float, float],
    voxel_mm: float,
    *,
    project_steps: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the zero level set of ``sdf`` inside a box by Naive Surface Nets.

    The box is sampled on a regular grid with spacing ``voxel_mm`` starting at ``lower_mm`` (the
    last node may lie up to one voxel beyond ``upper_mm``). Every grid cell whose corners change
    sign gets one vertex, the mean of the points where its crossing edges meet the surface (linear
    interpolation of the field along each edge); optionally the vertex is then moved onto the
    surface by Newton steps ``x -= f(x) g / |g|^2`` with a central-difference gradient ``g``
    (each step at most one voxel long). Every grid edge with a sign change yields a quad over the
    four cells sharing it, split along its shorter diagonal into two triangles.

    Triangles are consistently oriented with normals pointing toward negative field values (the
    lumen). If the zero set stays away from the box faces and is resolved by the grid (no
    feature thinner than a voxel) the mesh is closed: every edge is shared by exactly two
    triangles. Surface crossing the box is left open there.

    Args:
        sdf: Vectorised field, ``(N, 3) points -> (N,) values``, negative in the lumen (mm).
        lower_mm: (3,) lower corner of the box, mm.
        upper_mm: (3,) upper corner of the box, mm.
        voxel_mm: Grid spacing, mm; features need a few voxels across to be meshed faithfully.
        project_steps: Newton projection steps onto the surface (0 keeps the Surface Nets
            positions).

    Returns:
        ``(vertices (V, 3) float64 mm, faces (F, 3) int64)`` with 0-based vertex indices.
    """
    lower = np.asarray(lower_mm, dtype=np.float64).reshape(-1)
    upper = np.asarray(upper_mm, dtype=np.float64).reshape(-1)
    if lower.shape != (3,) or upper.shape != (3,):
        raise ValueError(
            f"lower_mm, upper_mm: expected shape (3,), got {lower.shape}, {upper.shape}"
        )
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(upper > lower)):
        raise ValueError(f"upper_mm: must be finite and above lower_mm, got {lower} .. {upper}")
    voxel = float(voxel_mm)
    if not (np.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel_mm: must be finite and > 0, got {voxel_mm!r}")
    if int(project_steps) != project_steps or project_steps < 0:
        raise ValueError(f"project_steps: expected an int >= 0, got {project_steps!r}")
    shape_arr = np.ceil((upper - lower) / voxel - 1e-9).astype(np.int64) + 1
    shape_arr = np.maximum(shape_arr, 2)
    if int(np.prod(shape_arr)) > 200_000_000:
        raise ValueError(f"voxel_mm: grid of {shape_arr.tolist()} nodes is too large")
    shape = (int(shape_arr[0]), int(shape_arr[1]), int(shape_arr[2]))

    values = sample_grid(sdf, lower, voxel, shape)
    inside = values < 0.0
    cell_shape = np.array(shape) - 1
    cell_strides = np.array([cell_shape[1] * cell_shape[2], cell_shape[2], 1], dtype=np.int64)

    crossing_cells: list[np.ndarray] = []  # (E, 4) cell linear ids, -1 where outside the grid
    crossing_points: list[np.ndarray] = []  # (E, 3) crossing position in grid units
    flips: list[np.ndarray] = []  # (E,) lower node inside -> reverse the quad
    # Cells around an edge along `axis`, counter-clockwise seen from +axis in the (u, v) plane,
    # u = axis + 1, v = axis + 2 (mod 3): offsets (du, dv) subtracted from the edge's lower node.
    ring = ((1, 1), (0, 1), (0, 0), (1, 0))
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        lo_slice = [slice(None)] * 3
        hi_slice = [slice(None)] * 3
        lo_slice[axis] = slice(0, -1)
        hi_slice[axis] = slice(1, None)
        lo_in = inside[tuple(lo_slice)]
        change = lo_in != inside[tuple(hi_slice)]
        nodes = np.stack(np.nonzero(change), axis=1)  # (E, 3) lower node of each crossing edge
        if nodes.shape[0] == 0:
            continue
        f0 = values[tuple(lo_slice)][change]
        f1 = values[tuple(hi_slice)][change]
        point = nodes.astype(np.float64)
        point[:, axis] += f0 / (f0 - f1)
        cells = np.empty((nodes.shape[0], 4), dtype=np.int64)
        for slot, (du, dv) in enumerate(ring):
            cu = nodes[:, u] - du
            cv = nodes[:, v] - dv
            valid = (cu >= 0) & (cu < cell_shape[u]) & (cv >= 0) & (cv < cell_shape[v])
            ids = nodes[:, axis] * cell_strides[axis] + cu * cell_strides[u] + cv * cell_strides[v]
            cells[:, slot] = np.where(valid, ids, -1)
        crossing_cells.append(cells)
        crossing_points.append(point)
        flips.append(lo_in[change])

    if not crossing_cells:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    cells = np.concatenate(crossing_cells)
    points = np.concatenate(crossing_points)
    flip = np.concatenate(flips)

    # One vertex per cell with a sign change: mean of its edges' crossing points.
    flat_cells = cells.reshape(-1)
    used = flat_cells >= 0
    active, vertex_of = np.unique(flat_cells[used], return_inverse=True)
    owner_points = np.repeat(points, 4, axis=0)[used]
    counts = np.bincount(vertex_of, minlength=active.shape[0]).astype(np.float64)
    grid_vertices = (
        np.column_stack(
            [
                np.bincount(vertex_of, weights=owner_points[:, d], minlength=active.shape[0])
                for d in range(3)
            ]
        )
        / counts[:, None]
    )
    vertices = lower + voxel * grid_vertices

    # One quad per crossing edge whose four cells all exist.
    complete = np.all(cells >= 0, axis=1)
    quads = np.searchsorted(active, cells[complete])
    quads[flip[complete]] = quads[flip[complete]][:, ::-1]

    if project_steps:
        vertices = _project(sdf, vertices, voxel, int(project_steps))

    q0, q1, q2, q3 = (quads[:, i] for i in range(4))
    diag02 = np.einsum("ij,ij->i", vertices[q0] - vertices[q2], vertices[q0] - vertices[q2])
    diag13 = np.einsum("ij,ij->i", vertices[q1] - vertices[q3], vertices[q1] - vertices[q3])
    split02 = diag02 <= diag13
    first = np.where(split02[:, None], np.column_stack([q0, q1, q2]), np.column_stack([q0, q1, q3]))
    second = np.where(
        split02[:, None], np.column_stack([q0, q2, q3]), np.column_stack([q1, q2, q3])
    )
    faces = np.concatenate([first, second]).astype(np.int64)
    return np.ascontiguousarray(vertices, dtype=np.float64), faces


def _project(sdf: SDF, vertices: np.ndarray, voxel: float, steps: int) -> np.ndarray:
    """Newton steps onto the zero set with a central-difference gradient (step <= one voxel)."""
    h = 1e-3 * voxel
    offsets = np.vstack([np.zeros(3), h * np.eye(3), -h * np.eye(3)])  # (7, 3)
    x = vertices.copy()
    for _ in range(steps):
        probe = (x[None, :, :] + offsets[:, None, :]).reshape(-1, 3)
        f = _evaluate(sdf, probe, "projection probes").reshape(7, -1)
        grad = (f[1:4] - f[4:7]).T / (2.0 * h)  # (V, 3)
        norm2 = np.einsum("ij,ij->i", grad, grad)
        ok = norm2 > 1e-12
        step = np.zeros_like(x)
        step[ok] = -(f[0][ok] / norm2[ok])[:, None] * grad[ok]
        length = np.linalg.norm(step, axis=1)
        scale = np.minimum(1.0, voxel / np.maximum(length, 1e-300))
        x += step * scale[:, None]
    return x


def tube_mesh(
    start_mm: np.ndarray,
    end_mm: np.ndarray,
    radius_mm: float,
    sides: int = 16,
    ring_length_mm: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """An open polygonal tube (a rigid sheath) from ``start_mm`` to ``end_mm``, normals inward.

    The polygon's inscribed radius is ``radius_mm``, so a tube of that clearance fits anywhere.
    Few large triangles keep collision against a long straight sheath cheap, where a
    surface-nets mesh of it costs pybullet milliseconds per step.
    """
    start = np.asarray(start_mm, dtype=np.float64)
    end = np.asarray(end_mm, dtype=np.float64)
    axis = end - start
    length = float(np.linalg.norm(axis))
    if length <= 0 or radius_mm <= 0 or sides < 3 or ring_length_mm <= 0:
        raise ValueError("tube_mesh needs distinct ends, radius_mm > 0, sides >= 3, ring > 0")
    axis /= length
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    rings = max(1, int(np.ceil(length / ring_length_mm)))
    circumradius = radius_mm / np.cos(np.pi / sides)
    angles = 2 * np.pi * np.arange(sides) / sides
    circle = circumradius * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
    heights = np.linspace(0.0, length, rings + 1)
    vertices = (start + heights[:, None, None] * axis + circle[None, :, :]).reshape(-1, 3)
    i = np.arange(rings)[:, None] * sides
    k = np.arange(sides)[None, :]
    a, b = i + k, i + (k + 1) % sides
    c, d = a + sides, b + sides
    # (a, c, b) and (b, c, d) wind so that normals point toward the axis.
    faces = np.concatenate(
        [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)]
    )
    return vertices, faces.astype(np.int64)


def write_obj(
    path: str | os.PathLike[str], vertices: np.ndarray, faces: np.ndarray, *, comment: str = ""
) -> Path:
    """Write a Wavefront OBJ atomically (temp file in the same directory, then ``os.replace``).

    Args:
        path: Destination file; its directory must exist.
        vertices: (V, 3) positions (units kept as given, mm here).
        faces: (F, 3) 0-based vertex indices (written 1-based, as OBJ requires).
        comment: Optional text for a leading ``#`` comment line.

    Returns:
        The destination path.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.all(np.isfinite(vertices)):
        raise ValueError(f"vertices: expected finite (V, 3), got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces: expected integer (F, 3), got {faces.dtype} {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[0]):
        raise ValueError("faces: indices out of range of vertices")

    def write(stream) -> None:
        if comment:
            stream.write("".join(f"# {line}\n" for line in comment.splitlines()))
        np.savetxt(stream, vertices, fmt="v %.6f %.6f %.6f")
        np.savetxt(stream, faces.astype(np.int64) + 1, fmt="f %d %d %d")

    if not Path(path).parent.is_dir():
        raise FileNotFoundError(f"write_obj: folder {Path(path).parent} does not exist")
    return atomic_write(path, write, binary=False)


def read_obj(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read the ``v`` and triangular ``f`` records of an OBJ (as written by :func:`write_obj`).

    Returns:
        ``(vertices (V, 3) float64, faces (F, 3) int64 0-based)``.
    """
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    with open(path, encoding="ascii") as stream:
        for line in stream:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                vertices.append([float(p) for p in parts[1:4]])
            elif parts[0] == "f":
                if len(parts) != 4:
                    raise ValueError(f"{path}: only triangles are supported, got {line.strip()!r}")
                faces.append([int(p.split("/")[0]) - 1 for p in parts[1:4]])
    return (
        np.array(vertices, dtype=np.float64).reshape(-1, 3),
        np.array(faces, dtype=np.int64).reshape(-1, 3),
    )


def mesh_cache_path(
    key: Mapping[str, Any], voxel_mm: float, cache_dir: str | os.PathLike[str]
) -> Path:
    """Deterministic OBJ path for a mesh of the field described by ``key`` at ``voxel_mm``.

    ``key`` is any JSON-serialisable description of the field, e.g. ``anatomy.to_dict()``; the
    file name is a hash of it and the voxel size, so a changed anatomy never reuses a stale mesh.
    """
    payload = json.dumps({"key": key, "voxel_mm": float(voxel_mm)}, sort_keys=True)
    digest = hashlib.sha256(payload.encode("utf-8")).hexdigest()[:20]
    return Path(cache_dir) / f"mesh_{digest}.obj"
