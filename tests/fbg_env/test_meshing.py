"""Tests of Surface Nets meshing and OBJ writing (fbg_env.anatomy.meshing)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fbg_env.anatomy import meshing
from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.anatomy.kidney import KidneyAnatomy
from fbg_env.anatomy.meshing import mesh_cache_path, read_obj, surface_mesh, write_obj

CENTER = np.array([0.3, -0.2, 0.1])
RADIUS = 5.0
VOXEL = 0.5


def sphere(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - CENTER, axis=1) - RADIUS


def edge_counts(faces: np.ndarray) -> np.ndarray:
    """How many faces share each undirected edge."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def mesh_box(sdf: Callable[[np.ndarray], np.ndarray], half: float = 7.0, **kwargs):
    return surface_mesh(sdf, CENTER - half, CENTER + half, VOXEL, **kwargs)


@pytest.fixture(scope="module")
def sphere_mesh() -> tuple[np.ndarray, np.ndarray]:
    return mesh_box(sphere)


def test_sphere_vertices_lie_on_the_surface(sphere_mesh) -> None:
    vertices, faces = sphere_mesh
    assert vertices.dtype == np.float64 and faces.dtype == np.int64
    assert vertices.shape[1] == 3 and faces.shape[1] == 3
    radius = np.linalg.norm(vertices - CENTER, axis=1)
    assert np.all(np.abs(radius - RADIUS) < 0.1 * VOXEL)


def test_unprojected_surface_nets_vertices_are_close() -> None:
    vertices, faces = mesh_box(sphere, project_steps=0)
    radius = np.linalg.norm(vertices - CENTER, axis=1)
    assert np.all(np.abs(radius - RADIUS) < 0.1 * VOXEL)
    assert np.all(edge_counts(faces) == 2)


def test_sphere_mesh_is_watertight_with_inward_normals_and_right_volume(sphere_mesh) -> None:
    vertices, faces = sphere_mesh
    assert np.all(edge_counts(faces) == 2)
    # Each directed edge appears once: orientation is consistent across neighbours.
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert np.unique(directed, axis=0).shape[0] == directed.shape[0]
    exact = 4.0 / 3.0 * np.pi * RADIUS**3
    volume = signed_volume(vertices, faces)
    assert volume < 0  # normals point into the lumen (negative sdf)
    assert abs(-volume - exact) < 0.03 * exact
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", normals, (a + b + c) / 3 - CENTER) < 0)
    # Euler characteristic of a sphere.
    n_edges = edge_counts(faces).shape[0]
    assert vertices.shape[0] - n_edges + faces.shape[0] == 2


def test_inverted_field_flips_orientation() -> None:
    vertices, faces = mesh_box(lambda p: -sphere(p))
    assert signed_volume(vertices, faces) > 0  # lumen outside: normals point outward


def test_torus_topology() -> None:
    def torus(points: np.ndarray) -> np.ndarray:
        p = points - CENTER
        ring = np.hypot(p[:, 0], p[:, 1]) - 4.0
        return np.hypot(ring, p[:, 2]) - 1.5

    vertices, faces = mesh_box(torus)
    assert np.all(edge_counts(faces) == 2)
    assert vertices.shape[0] - edge_counts(faces).shape[0] + faces.shape[0] == 0
    exact = 2 * np.pi**2 * 4.0 * 1.5**2
    assert abs(-signed_volume(vertices, faces) - exact) < 0.03 * exact


def test_empty_field_gives_empty_mesh() -> None:
    vertices, faces = mesh_box(lambda p: np.ones(p.shape[0]))
    assert vertices.shape == (0, 3) and faces.shape == (0, 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"voxel_mm": 0.0}, "voxel_mm"),
        ({"voxel_mm": float("nan")}, "voxel_mm"),
        ({"upper_mm": CENTER - 8.0}, "upper_mm"),
        ({"lower_mm": np.zeros(2)}, "lower_mm"),
        ({"project_steps": -1}, "project_steps"),
        ({"sdf": lambda p: np.zeros((p.shape[0], 2))}, "sdf"),
        ({"sdf": lambda p: np.full(p.shape[0], np.nan)}, "sdf"),
    ],
)
def test_surface_mesh_validation(kwargs: dict, match: str) -> None:
    args = {"sdf": sphere, "lower_mm": CENTER - 7, "upper_mm": CENTER + 7, "voxel_mm": VOXEL}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        surface_mesh(**args)


# ------------------------------------------------------------------------------------ kidney


@pytest.fixture(scope="module")
def kidney() -> KidneyAnatomy:
    return sample_kidney(np.random.default_rng(0))


@pytest.fixture(scope="module")
def kidney_mesh(kidney: KidneyAnatomy) -> tuple[np.ndarray, np.ndarray]:
    return surface_mesh(kidney.signed_distance, *kidney.bounds_mm(), voxel_mm=0.75)


def test_kidney_mesh_is_closed_oriented_and_on_the_surface(kidney, kidney_mesh) -> None:
    vertices, faces = kidney_mesh
    counts = edge_counts(faces)
    # No boundary: every edge is shared by an even number of triangles, nearly all by exactly
    # two (a saddle inside a grid face can make a rare edge shared by four).
    assert np.all(counts % 2 == 0)
    assert np.mean(counts == 2) > 0.9999
    assert signed_volume(vertices, faces) < 0
    assert np.all(np.abs(kidney.signed_distance(vertices)) < 0.05 * 0.75)
    # Face normals point toward negative sdf (into the lumen).
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    keep = lengths > 1e-9
    unit = normals[keep] / lengths[keep, None]
    centroids = ((a + b + c) / 3)[keep]
    step = kidney.signed_distance(centroids + 0.2 * unit) - kidney.signed_distance(centroids)
    assert np.mean(step < 0) > 0.999


def test_kidney_ureter_is_resolved(kidney, kidney_mesh) -> None:
    vertices, _ = kidney_mesh
    mid = vertices[(vertices[:, 2] > -100) & (vertices[:, 2] < -20)]
    assert mid.shape[0] > 500
    radius = np.hypot(mid[:, 0], mid[:, 1])
    np.testing.assert_allclose(radius, kidney.ureter_radius_mm, atol=0.02)


def test_kidney_mesh_is_deterministic_per_seed() -> None:
    def mesh(seed: int) -> tuple[np.ndarray, np.ndarray]:
        anatomy = sample_kidney(np.random.default_rng(seed))
        return surface_mesh(anatomy.signed_distance, *anatomy.bounds_mm(), voxel_mm=1.5)

    first, again, other = mesh(7), mesh(7), mesh(8)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert first[0].shape != other[0].shape or not np.allclose(first[0], other[0])


# ------------------------------------------------------------------------------------ files


def test_write_obj_round_trip_and_leaves_no_temp_files(tmp_path: Path, sphere_mesh) -> None:
    vertices, faces = sphere_mesh
    path = write_obj(tmp_path / "sphere.obj", vertices, faces, comment="sphere\nr = 5 mm")
    assert path == tmp_path / "sphere.obj"
    assert sorted(os.listdir(tmp_path)) == ["sphere.obj"]
    text = path.read_text().splitlines()
    assert text[0] == "# sphere" and text[1] == "# r = 5 mm"
    read_vertices, read_faces = read_obj(path)
    np.testing.assert_allclose(read_vertices, vertices, atol=1e-6)
    np.testing.assert_array_equal(read_faces, faces)


def test_write_obj_failure_keeps_the_old_file(tmp_path: Path, sphere_mesh, monkeypatch) -> None:
    vertices, faces = sphere_mesh
    path = tmp_path / "mesh.obj"
    path.write_text("old")

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(meshing.np, "savetxt", broken)
    with pytest.raises(OSError, match="disk full"):
        write_obj(path, vertices, faces)
    assert path.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["mesh.obj"]


def test_write_obj_validation(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="faces"):
        write_obj(tmp_path / "x.obj", np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="vertices"):
        write_obj(tmp_path / "x.obj", np.zeros((3, 2)), np.array([[0, 1, 2]]))
    assert not list(tmp_path.iterdir())


def test_mesh_cache_path_is_a_stable_hash(tmp_path: Path, kidney) -> None:
    key = kidney.to_dict()
    path = mesh_cache_path(key, 0.75, tmp_path)
    assert path == mesh_cache_path(kidney.to_dict(), 0.75, tmp_path)
    assert path.parent == tmp_path and path.suffix == ".obj"
    assert path != mesh_cache_path(key, 1.0, tmp_path)
    other = sample_kidney(np.random.default_rng(1)).to_dict()
    assert path != mesh_cache_path(other, 0.75, tmp_path)
