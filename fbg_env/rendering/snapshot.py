"""Scripted pictures: :func:`drive_scope` steers a simulator to a pose and
:func:`render_kidney_png` writes a PNG of the scope bent inside a kidney (with a tip-camera
inset); the core of ``examples/render_kidney.py`` and ``fbg render``. Units: mm, deg, N.
"""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.rendering.colors import DEFAULT_FORCE_LIMIT_N
from fbg_env.rendering.renderer import SceneRenderer
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

#: Defaults of :func:`render_kidney_png`: the bending section arcs through the pelvis toward the
#: lateral calyces, touching the wall (seed 0).
DEFAULT_BEND_DEG = 120.0
DEFAULT_INSERTION_MM = 30.0


def drive_scope(
    sim, target, pre_insertion_mm: float = 12.0, settle_s: float = 1.0, chunk_s: float = 0.1
) -> bool:
    """Reset ``sim`` and drive its scope to the :class:`~fbg_env.sim.simulator.ActuatorState`
    ``target``, robustly enough for a picture.

    The scope is first inserted straight by ``pre_insertion_mm`` (its tip just past the end of the
    access sheath in a kidney), then bent, rolled and advanced to the target together, each at its
    rate limit (bending while advancing keeps the tip off the pelvis wall), and held for
    ``settle_s``. Should the physics fault on the way, the run is replayed (same actions, same
    trajectory) up to the last healthy ``chunk_s`` and stops there.

    Returns:
        True when the target was reached without a physics fault.
    """
    cfg = sim.config
    start_mm = min(float(target.insertion_mm), float(pre_insertion_mm))
    t_bend = max(
        abs(target.roll_rad) / cfg.max_roll_rate_rad_s,
        abs(target.bend_rad) / cfg.max_bend_rate_rad_s,
        abs(target.insertion_mm - start_mm) / cfg.max_insertion_speed_mm_s,
    )
    plan = [
        (ActuatorState(insertion_mm=start_mm), start_mm / cfg.max_insertion_speed_mm_s + 0.3),
        (target, t_bend + settle_s),
    ]

    def run(limit: int | None) -> int:
        sim.reset(relaxed=False)
        total = 0
        for goal, duration in plan:
            chunks = max(1, round(duration / chunk_s))
            if limit is not None:
                chunks = min(chunks, limit - total)
            for _ in range(chunks):
                sim.step(goal, chunk_s)
                if sim.physics_fault:
                    return total
                total += 1
        return total

    healthy = run(None)
    if not sim.physics_fault:
        return True
    run(healthy)
    return False


def _inset(image: np.ndarray, inset: np.ndarray, border: int = 2) -> np.ndarray:
    """``inset`` pasted into the top-right corner of ``image`` with a dark frame."""
    out = image.copy()
    h, w = inset.shape[:2]
    width = out.shape[1]
    out[: h + 2 * border, width - w - 2 * border :] = 40
    out[border : border + h, width - w - border : width - border] = inset
    return out


def render_kidney_png(
    out_path: str | os.PathLike,
    seed: int = 0,
    bend_deg: float = DEFAULT_BEND_DEG,
    insertion_mm: float = DEFAULT_INSERTION_MM,
    roll_deg: float | None = None,
    width: int = 480,
    height: int = 360,
    tip_view: bool = True,
    force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
    pre_insertion_mm: float = 12.0,
    settle_s: float = 1.0,
) -> Path:
    """Sample a kidney, drive the scope into it and write a PNG of the scene.

    The scope is first inserted straight by ``pre_insertion_mm`` (its tip just past the end of the
    access sheath), then bent, rolled and advanced to ``insertion_mm`` together, each at its rate
    limit (bending while advancing, as a urologist does, keeps the tip off the pelvis wall), and
    left to settle for ``settle_s`` (see :func:`drive_scope`, which also survives a physics
    fault).

    Args:
        out_path: PNG file to write (parent folders are created).
        seed: seed of the anatomy generator.
        bend_deg: tendon bend, degrees (+-270).
        insertion_mm: insertion of the tube base along the ureter, mm.
        roll_deg: roll about the ureter axis, degrees; default: toward the kidney's lateral side,
            so the bend lies in the calyces' plane and in the image plane.
        width: image width, pixels.
        height: image height, pixels.
        tip_view: paste the endoscope tip view as an inset in the top-right corner.
        force_limit_n: contact force drawn fully red, N.
        pre_insertion_mm: straight insertion before bending starts, mm.
        settle_s: time the actuators are held at the end, s.

    Returns:
        The path written.
    """
    anatomy = sample_kidney(np.random.default_rng(seed))
    sim = ScopeSimulator(scene=KidneyScene(anatomy))
    try:
        roll = (
            float(np.deg2rad(roll_deg))
            if roll_deg is not None
            else float(anatomy.lateral_azimuth_rad)
        )
        target = ActuatorState(insertion_mm, roll, float(np.deg2rad(bend_deg)))
        drive_scope(sim, target, pre_insertion_mm=pre_insertion_mm, settle_s=settle_s)
        renderer = SceneRenderer(sim, width, height, force_limit_n=force_limit_n)
        truth = sim.ground_truth()
        image = renderer.render(truth)
        if tip_view:
            inset = renderer.render_tip_view(
                truth, width=max(width // 3, 1), height=max(height // 3, 1)
            )
            image = _inset(image, inset)
        path = Path(out_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(path, image)
        return path
    finally:
        sim.close()
