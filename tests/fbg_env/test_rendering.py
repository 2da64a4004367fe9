"""Headless rendering: force colour map, scope colouring, scene and tip images, the example."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.rendering import (
    SceneRenderer,
    default_camera,
    force_to_rgba,
    segment_forces_n,
)
from fbg_env.sim.ground_truth import Contact
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.scope import TUBE_RGBA
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def free_sim():
    sim = ScopeSimulator()
    sim.reset(ActuatorState(bend_rad=np.pi / 2))
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def kidney_sim():
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    sim.reset(relaxed=False)
    sim.step(ActuatorState(insertion_mm=10.0), 1.2)
    yield sim
    sim.close()


def _contact(force_n: float, segment: int) -> Contact:
    return Contact(
        force_n=force_n,
        point_world_mm=np.zeros(3),
        normal_world=np.array([1.0, 0.0, 0.0]),
        arc_mm=0.0,
        link_index=segment,
        body="kidney",
        force_world_n=np.array([force_n, 0.0, 0.0]),
    )


def _near(image: np.ndarray, rgb: np.ndarray, tol: float) -> np.ndarray:
    """Pixels whose colour is a shade (brightness 0.3..1.2) of ``rgb`` within ``tol``."""
    pixels = image.reshape(-1, 3).astype(np.float64) / 255.0
    ref = np.asarray(rgb, dtype=np.float64)
    scale = (pixels @ ref) / (ref @ ref)
    residual = np.linalg.norm(pixels - scale[:, None] * ref, axis=1)
    return (residual < tol) & (scale > 0.3) & (scale < 1.2)


# ---------------------------------------------------------------------- colour map
def test_force_colors_are_monotonic_and_clipped() -> None:
    forces = np.linspace(0.0, 1.0, 101)
    rgba = force_to_rgba(forces, force_limit_n=0.5)
    assert rgba.shape == (101, 4)
    assert np.all((rgba >= 0.0) & (rgba <= 1.0))
    np.testing.assert_allclose(rgba[0, :3], TUBE_RGBA[:3])  # unloaded: the tube's blue
    assert np.all(np.diff(rgba[:, 0]) >= -1e-12)  # red never decreases
    assert np.all(np.diff(rgba[:, 2]) <= 1e-12)  # blue never increases
    at_limit = force_to_rgba(0.5, 0.5)
    np.testing.assert_allclose(force_to_rgba(0.8, 0.5), at_limit)  # clipped at the limit
    np.testing.assert_allclose(force_to_rgba(50.0, 0.5), at_limit)
    assert at_limit[0] > 0.9 and at_limit[1] < 0.2 and at_limit[2] < 0.1  # red
    half = force_to_rgba(0.25, 0.5)
    assert half[0] > 0.9 and half[1] > 0.7 and half[2] < 0.1  # yellow
    np.testing.assert_allclose(force_to_rgba([-1.0, np.nan], 0.5)[:, :3], [TUBE_RGBA[:3]] * 2)


def test_quantised_colors_leave_blue_only_without_contact() -> None:
    rgba = force_to_rgba(np.array([0.0, 1e-4, 0.26, 0.49, 0.5]), 0.5, levels=8)
    np.testing.assert_allclose(rgba[0, :3], TUBE_RGBA[:3])
    assert not np.allclose(rgba[1, :3], TUBE_RGBA[:3])  # any contact shows
    np.testing.assert_allclose(rgba[3], rgba[4])  # 0.49 N rounds up to the limit's colour
    with pytest.raises(ValueError, match="force_limit_n"):
        force_to_rgba(0.1, 0.0)


def test_segment_forces_sum_contacts_per_segment(free_sim: ScopeSimulator) -> None:
    truth = free_sim.ground_truth()
    n = len(free_sim.scope.segment_links)
    loaded = replace(truth, contacts=(_contact(0.2, 3), _contact(0.1, 3), _contact(0.4, n + 5)))
    forces = segment_forces_n(loaded, n)
    assert forces.shape == (n,)
    assert forces[3] == pytest.approx(0.3)
    assert forces.sum() == pytest.approx(0.3)  # the out-of-range segment is ignored


# ---------------------------------------------------------------------- renderer
def test_free_scene_render_shows_the_blue_scope(free_sim: ScopeSimulator) -> None:
    renderer = SceneRenderer(free_sim, width=160, height=120)
    image = renderer.render()
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.astype(float).var() > 50.0
    assert _near(image, TUBE_RGBA[:3], 0.08).sum() > 100


def test_loaded_segment_is_recoloured_only_on_change(free_sim: ScopeSimulator) -> None:
    renderer = SceneRenderer(free_sim, width=160, height=120)
    truth = free_sim.ground_truth()
    n = renderer.num_segments
    renderer.update_colors(truth)
    assert renderer.color_updates == n  # the first call sets every segment
    renderer.update_colors(truth)
    assert renderer.color_updates == n  # nothing changed: no slow recolouring
    loaded = replace(truth, contacts=(_contact(0.6, n - 2),))
    forces = renderer.update_colors(loaded)
    assert renderer.color_updates == n + 1
    assert forces[n - 2] == pytest.approx(0.6)
    image = renderer.render(loaded)
    assert renderer.color_updates == n + 1
    red = _near(image, force_to_rgba(0.6)[:3], 0.1)
    assert red.sum() > 5  # the loaded segment is drawn red
    renderer.update_colors(truth)  # unloaded again: back to blue
    assert renderer.color_updates == n + 2
    assert _near(renderer.render(truth), force_to_rgba(0.6)[:3], 0.1).sum() == 0


def test_kidney_render_and_tip_view(kidney_sim: ScopeSimulator) -> None:
    renderer = SceneRenderer(kidney_sim, width=240, height=180)
    truth = kidney_sim.ground_truth()
    image = renderer.render(truth)
    assert image.shape == (180, 240, 3) and image.dtype == np.uint8
    assert image.astype(float).var() > 50.0
    assert _near(image, TUBE_RGBA[:3], 0.08).sum() > 50  # the scope, not hidden by the walls
    tip = renderer.render_tip_view(truth, width=96, height=72)
    assert tip.shape == (72, 96, 3) and tip.dtype == np.uint8
    assert tip.astype(float).var() > 1.0
    camera = default_camera(kidney_sim, 240, 180)
    anatomy = kidney_sim.scene.anatomy
    offset = getattr(kidney_sim.scene, "offset_mm", np.zeros(3))
    # The kidney's centre is in front of the camera, inside the clipping range.
    depth = (np.asarray(anatomy.pelvis_center_mm) + offset - camera.eye_mm) @ (
        np.subtract(camera.target_mm, camera.eye_mm)
        / np.linalg.norm(np.subtract(camera.target_mm, camera.eye_mm))
    )
    assert camera.near_mm < depth < camera.far_mm


def test_renderer_rejects_bad_sizes(free_sim: ScopeSimulator) -> None:
    with pytest.raises(ValueError, match="width and height"):
        SceneRenderer(free_sim, width=0, height=10)


# ---------------------------------------------------------------------- example
def test_example_script_writes_a_png(tmp_path: Path) -> None:
    import imageio.v3 as iio

    out = tmp_path / "kidney.png"
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path}
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "render_kidney.py"),
            "--out",
            str(out),
            "--width",
            "120",
            "--height",
            "90",
            "--bend-deg",
            "60",
            "--insertion-mm",
            "15",
        ],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = iio.imread(out)
    assert image.shape[:2] == (90, 120)
    assert image[..., :3].astype(float).var() > 50.0


def test_default_camera_follows_the_active_anatomy() -> None:
    rng = np.random.default_rng(3)
    scene = KidneyScene([sample_kidney(rng), sample_kidney(rng)])
    if not hasattr(scene, "select"):
        pytest.skip("single-anatomy KidneyScene")
    sim = ScopeSimulator(scene=scene)
    try:
        renderer = SceneRenderer(sim, width=120, height=90)
        first = renderer.camera
        scene.select(1, 0)
        second = renderer.camera
        shift = np.subtract(second.target_mm, first.target_mm)
        assert np.linalg.norm(shift - (scene.offsets_mm[1] - scene.offsets_mm[0])) < 60.0
        sim.reset(relaxed=False)
        assert _near(renderer.render(), TUBE_RGBA[:3], 0.08).sum() > 10
    finally:
        sim.close()
