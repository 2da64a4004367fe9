"""Strain data sets for training and evaluating the estimators: simulated the way the paper did.

Three kinds, all stored as one :class:`StrainDataset` (one row per strain measurement):

* ``static`` (:func:`generate_static`, paper Sec. IV-B): the data-collection platform. Per sample a
  new device calibration and temperature offset, an in-plane tendon bend drawn uniformly in
  +/-270 deg, and (with ``contact_probability``) a force-controlled probe pressing within the
  distal 90 mm of the tube with 0-500 mN from the inside or the outside of the bend. The chain
  settles to equilibrium, then the ground truth and one noisy strain measurement are recorded.
* ``dynamic`` (:func:`generate_dynamic`, paper Sec. IV-C): from an initial bend of 30, 85, 120 or
  185 deg in contact with the probe, the probe holds its position while the bend sweeps at the rate
  limit to 270 deg and back; every control step is a row. Contacts come and go as in the paper.
  A sweep that presses the tube into the fixture beyond the static set's largest force turns
  back there (the paper's dynamic setups are "similar to those in the static experiments
  concerning ... force magnitude"), unless ``sweep="full"``.
* ``kidney`` (:func:`generate_kidney`): trajectories inside procedural kidneys (insert, then sweep
  the bend out and back with some roll; wall contacts occur).

Labels are always the *actual* ground truth at the recorded instant (the force the chain really
carries, where it really is), never the commanded probe values; those are kept beside the labels
(``commanded_force_n``, ``commanded_arc_mm``) only to measure how often a contact slipped.

Randomness: one ``np.random.SeedSequence(seed)`` spawns a child per sample (static) or trajectory
(dynamic, kidney); each is processed by a simulator restored to its initial state, so the result
does not depend on the number of worker processes nor on the backend (``backend="local"`` or
``"ray"``, every generator's last two arguments; see :mod:`estimators.data.pool`).

Units: mm, N, rad, 1/m, rad/m, microstrain (µε), s.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from estimators.data.container import (
    DEFAULT_CONTACT_THRESHOLD_N,
    DERIVED_FIELDS,
    FORMAT_VERSION,
    PAPER_INITIAL_BENDS_DEG,
    ROW_FIELDS,
    StrainDataset,
    json_safe,
    summarize,
)
from estimators.data.pool import generate_rows
from estimators.data.protocols import (
    DEFAULT_SWEEP,
    SWEEPS,
    GeneratorSettings,
    build_anatomies,
)
from fbg_env import __version__
from fbg_env.envs.task import DEFAULT_CONTROL_PERIOD_S, TaskConfig
from fbg_env.sensing.calibration import (
    DEFAULT_ANGLE_STD_RAD,
    DEFAULT_TRANSFER_STD_REL,
    check_spread,
)
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.validation import checked_bool, checked_int


def _assemble(
    rows: list[dict],
    infos: list[dict],
    timing: dict,
    settings: GeneratorSettings,
    seed: int,
    extra: dict,
) -> StrainDataset:

    if not rows:
        raise RuntimeError("no rows were generated (every sequence faulted at its start)")
    layout = FiberLayout()
    settle = np.array([info["settle_s"] for info in infos])
    generator = {k: v for k, v in asdict(settings).items() if k not in ("noise", "kind")}
    metadata = {
        "format_version": FORMAT_VERSION,
        "kind": settings.kind,
        "seed": seed,
        "layout": layout.to_dict(),
        "noise": settings.noise,
        "scope": asdict(ScopeConfig()),
        "contact_threshold_n": settings.contact_threshold_n,
        "generator": {**generator, **extra},
        "package_version": __version__,
        "diagnostics": {
            "settle_s_mean": float(settle.mean()),
            "settle_s_p95": float(np.percentile(settle, 95)),
            "settle_s_max": float(settle.max()),
            "settle_hit_max": int(np.sum(settle >= settings.max_settle_s - 1e-9)),
            "fault_retries": int(sum(info["retries"] for info in infos)),
            "sequences_cut_by_fault": int(sum(info["dropped_steps"] for info in infos)),
        },
        "timing": timing,
    }
    # the actuators' change is derived from the rows before (StrainDataset.actuator_change)
    arrays = {
        name: np.stack([row[name] for row in rows])
        for name in ROW_FIELDS
        if name not in DERIVED_FIELDS
    }
    dataset = StrainDataset(
        **arrays, node_arc_mm=np.asarray(layout.axial_positions_mm), metadata={}
    )
    metadata["stats"] = summarize(dataset)
    return StrainDataset(
        **dataset._rows(), node_arc_mm=dataset.node_arc_mm, metadata=json_safe(metadata)
    )


def _noise_dict(noise: Any) -> dict:

    config = SensorNoiseConfig() if noise is None else noise
    if not isinstance(config, SensorNoiseConfig):
        raise ValueError(f"noise must be a SensorNoiseConfig or None, got {noise!r}")
    return config.to_dict()


def _check_common(
    max_force_n: float, contact_span_mm: float, settle_s: float, max_settle_s: float
) -> None:
    if not 0.0 < max_force_n <= 5.0:
        raise ValueError(f"max_force_n must lie in (0, 5] N, got {max_force_n}")
    tube_mm = ScopeConfig.tube_length_mm
    if not 0.0 < contact_span_mm <= tube_mm:
        raise ValueError(f"contact_span_mm must lie in (0, {tube_mm:g}] mm, got {contact_span_mm}")
    if not 0.0 < settle_s <= max_settle_s:
        raise ValueError(
            f"need 0 < settle_s <= max_settle_s, got settle_s={settle_s}, "
            f"max_settle_s={max_settle_s}"
        )


#: Motions of :func:`generate_kidney`.
MOTIONS = ("sweep", "waypoints")


def _check_device_spread(transfer_std_rel: float | None, angle_std_rad: float | None) -> None:
    """ValueError in the caller's process (not a broken worker pool) for unusable spreads."""
    check_spread(
        DEFAULT_TRANSFER_STD_REL if transfer_std_rel is None else transfer_std_rel,
        DEFAULT_ANGLE_STD_RAD if angle_std_rad is None else angle_std_rad,
    )


def _check_in_situ(in_situ_calibration: bool) -> bool:
    return checked_bool(in_situ_calibration, "in_situ_calibration")


def _check_device_seed(device_seed: int | None) -> int | None:
    return checked_int(device_seed, "device_seed", minimum=0, allow_none=True)


def _settings(
    kind: str,
    noise: Any,
    contact_threshold_n: float,
    max_force_n: float,
    contact_span_mm: float,
    settle_s: float,
    max_settle_s: float,
    settle_window_s: float = 0.1,
    settle_force_tol_n: float = 1e-3,
    settle_tip_tol_mm: float = 0.02,
    control_period_s: float = 0.0,
    **protocol: Any,
) -> GeneratorSettings:
    """The settings every protocol shares (as floats) plus the ``protocol``'s own fields."""
    return GeneratorSettings(
        kind=kind,
        noise=_noise_dict(noise),
        contact_threshold_n=float(contact_threshold_n),
        max_force_n=float(max_force_n),
        contact_span_mm=float(contact_span_mm),
        settle_s=float(settle_s),
        max_settle_s=float(max_settle_s),
        settle_window_s=float(settle_window_s),
        settle_force_tol_n=float(settle_force_tol_n),
        settle_tip_tol_mm=float(settle_tip_tol_mm),
        control_period_s=float(control_period_s),
        **protocol,
    )


def _generate(
    settings: GeneratorSettings,
    count: int,
    seed: int,
    workers: int | None,
    progress: bool,
    chunk_size: int,
    mp_context: str,
    unit: str,
    backend: str,
    ray_address: str | None,
) -> StrainDataset:
    """Run ``count`` samples or trajectories (``unit``) in tasks of ``chunk_size`` and assemble
    the data set."""
    rows = generate_rows(
        settings,
        count,
        seed,
        workers,
        progress,
        chunk_size,
        mp_context,
        unit,
        backend=backend,
        ray_address=ray_address,
    )
    key = {"sample": "num_samples", "trajectory": "num_trajectories"}[unit]
    return _assemble(*rows, settings, seed, {key: count})


# ---------------------------------------------------------------------- public generators
def generate_static(
    num_samples: int = 6224,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    contact_probability: float = 0.85,
    max_force_n: float = TaskConfig.force_limit_n,
    contact_span_mm: float = 90.0,
    settle_s: float = 0.5,
    max_settle_s: float = 2.5,
    settle_window_s: float = 0.1,
    settle_force_tol_n: float = 1e-3,
    settle_tip_tol_mm: float = 0.02,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    chunk_size: int = 16,
    mp_context: str = "spawn",
    transfer_std_rel: float | None = None,
    angle_std_rad: float | None = None,
    device_seed: int | None = None,
    in_situ_calibration: bool = False,
    backend: str = "local",
    ray_address: str | None = None,
) -> StrainDataset:
    """The paper's static set (Sec. IV-B): one settled, noisy measurement per random setup.

    Per sample: a new device calibration and temperature offset; an in-plane bend uniform in
    [-270, 270] deg (roll 0); with ``contact_probability`` a probe at an arc uniform in the distal
    ``contact_span_mm`` (mm) pressing with a force uniform in (0, ``max_force_n``] N from the inside
    or the outside of the bend (azimuth 0 or pi). The chain settles at least ``settle_s`` (s), then
    in windows of ``settle_window_s`` until the largest contact force changes by less than
    ``settle_force_tol_n`` (N) and the tip by less than ``settle_tip_tol_mm`` (mm) per window, at
    most ``max_settle_s``. Contacts that slip off are recorded as they are (no contact).

    Args:
        num_samples: number of samples (the paper: 6224).
        seed: seed of the ``np.random.SeedSequence`` spawning one child per sample.
        workers: worker processes (None: all cores); the result is the same for any count.
        progress: show a tqdm bar.
        noise: a :class:`~fbg_env.sensing.sensor_noise.SensorNoiseConfig` (default: its defaults).
        max_force_n: largest probe force, N (default: the task's force limit,
            :attr:`TaskConfig.force_limit_n <fbg_env.envs.task.TaskConfig.force_limit_n>`, the
            paper's validated 0.5 N sensing range).
        contact_threshold_n: label ``contact`` is ``force_n`` above this, N.
        chunk_size: samples per worker task.
        mp_context: multiprocessing start method of the pool ("spawn", "fork", "forkserver").
        transfer_std_rel: per-device strain-transfer error spread (relative; None: the sensor's
            default 8 %), for robustness sets outside the training range.
        angle_std_rad: per-device grating angle error spread, rad (None: the default 3 deg).
        device_seed: one device for every sample, the calibration drawn from this seed (the
            paper's platform: one tube, calibrated once); None (default) draws a new device per
            sample.
        in_situ_calibration: run the in-situ calibration routine on every device and record the
            strains it corrects to the nominal device's
            (:mod:`fbg_env.sensing.in_situ_calibration`; the same option of every generator).
        backend: ``"local"`` (this process or worker processes) or ``"ray"`` (one Ray task per
            chunk); the data set is the same, bitwise, on either
            (:mod:`fbg_env.utils.execution`).
        ray_address: the Ray cluster to join (``backend="ray"``; None: a local instance).

    With ``mp_context="spawn"`` (the default: safe with torch and a connected pybullet in the
    parent) a calling script needs the ``if __name__ == "__main__":`` guard.

    Returns:
        A :class:`StrainDataset` of kind "static" with ``num_samples`` rows.
    """
    if not 0.0 <= contact_probability <= 1.0:
        raise ValueError(f"contact_probability must lie in [0, 1], got {contact_probability}")
    _check_common(max_force_n, contact_span_mm, settle_s, max_settle_s)
    _check_device_spread(transfer_std_rel, angle_std_rad)
    settings = _settings(
        "static",
        noise,
        contact_threshold_n,
        max_force_n,
        contact_span_mm,
        settle_s,
        max_settle_s,
        settle_window_s=settle_window_s,
        settle_force_tol_n=settle_force_tol_n,
        settle_tip_tol_mm=settle_tip_tol_mm,
        contact_probability=float(contact_probability),
        transfer_std_rel=transfer_std_rel,
        angle_std_rad=angle_std_rad,
        device_seed=_check_device_seed(device_seed),
        in_situ=_check_in_situ(in_situ_calibration),
    )
    return _generate(
        settings,
        num_samples,
        seed,
        workers,
        progress,
        chunk_size,
        mp_context,
        "sample",
        backend,
        ray_address,
    )


def generate_dynamic(
    num_trajectories: int = 20,
    seed: int = 1,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    initial_bends_deg: Sequence[float] = PAPER_INITIAL_BENDS_DEG,
    bend_jitter_deg: float = 5.0,
    min_force_n: float = 0.05,
    max_force_n: float = TaskConfig.force_limit_n,
    sweep: str = DEFAULT_SWEEP,
    contact_span_mm: float = 90.0,
    control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
    settle_s: float = 0.5,
    max_settle_s: float = 2.5,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    mp_context: str = "spawn",
    device_seed: int | None = None,
    in_situ_calibration: bool = False,
    backend: str = "local",
    ray_address: str | None = None,
) -> StrainDataset:
    """The paper's dynamic tests (Sec. IV-C): bend sweeps against a fixture that holds still.

    Trajectory k starts at ``initial_bends_deg[k % len]`` (deg) plus a jitter uniform in
    +/-``bend_jitter_deg``, with a random sign; one device per trajectory. The probe engages at an
    arc uniform in the distal ``contact_span_mm`` with a force uniform in (``min_force_n``,
    ``max_force_n``] N from a random side, the chain settles, then the probe holds its position
    (:meth:`~fbg_env.sim.scenes.ProbeScene.hold`) while the bend sweeps at the rate limit to 270 deg
    and back, one row per ``control_period_s`` (s) step (the temperature drifts between rows).
    Lost contacts are what the held fixture gives. ``sweep``: ``"turn-back"`` (default) bends
    back toward the initial bend from the first row whose contact passes ``max_force_n`` on the
    way out, and ends the trajectory at such a row on the way back, so the forces stay in the
    static set's range as the paper describes its dynamic setups (that row passes it by one
    control step's increase); ``"full"`` always sweeps to 270 deg and back (a sweep toward the
    held probe then presses up to about 2.3x ``max_force_n``). ``device_seed``: one
    device for every trajectory (as :func:`generate_static`).

    Returns:
        A :class:`StrainDataset` of kind "dynamic"; ``sequence_id`` is the trajectory.
    """
    bends = tuple(float(b) for b in initial_bends_deg)
    if not bends or not all(0.0 <= b <= 270.0 for b in bends):
        raise ValueError(f"initial_bends_deg must be non-empty, within [0, 270] deg, got {bends}")
    if not 0.0 <= min_force_n < max_force_n:
        raise ValueError(f"need 0 <= min_force_n < max_force_n, got {min_force_n}, {max_force_n}")
    if not control_period_s > 0:
        raise ValueError(f"control_period_s must be > 0, got {control_period_s}")
    if sweep not in SWEEPS:
        raise ValueError(f"sweep must be one of {', '.join(SWEEPS)}; got {sweep!r}")
    _check_common(max_force_n, contact_span_mm, settle_s, max_settle_s)
    settings = _settings(
        "dynamic",
        noise,
        contact_threshold_n,
        max_force_n,
        contact_span_mm,
        settle_s,
        max_settle_s,
        control_period_s=control_period_s,
        initial_bends_deg=bends,
        bend_jitter_deg=float(bend_jitter_deg),
        min_force_n=float(min_force_n),
        sweep=sweep,
        device_seed=_check_device_seed(device_seed),
        in_situ=_check_in_situ(in_situ_calibration),
    )
    return _generate(
        settings,
        num_trajectories,
        seed,
        workers,
        progress,
        1,
        mp_context,
        "trajectory",
        backend,
        ray_address,
    )


def generate_kidney(
    num_trajectories: int = 8,
    seed: int = 2,
    workers: int | None = None,
    progress: bool = True,
    noise: Any = None,
    num_anatomies: int = 4,
    insertion_range_mm: tuple[float, float] | None = None,
    max_roll_deg: float | None = None,
    bend_speed_fraction: float = 0.5,
    turn_back_force_n: float = TaskConfig.force_limit_n,
    control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
    voxel_mm: float = 0.75,
    mesh_dir: str | os.PathLike[str] | None = None,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    mp_context: str = "spawn",
    device_seed: int | None = None,
    in_situ_calibration: bool = False,
    motion: str = "sweep",
    num_waypoints: int = 8,
    transfer_std_rel: float | None = None,
    angle_std_rad: float | None = None,
    backend: str = "local",
    ray_address: str | None = None,
) -> StrainDataset:
    """Trajectories in procedural kidneys: insert, sweep the bend out and back with some roll.

    ``num_anatomies`` kidneys are drawn from ``seed`` (anatomy i from ``default_rng([seed, 1,
    i])``); trajectory k runs in anatomy ``k % num_anatomies``. From the ureter it inserts to a
    depth uniform in ``insertion_range_mm`` (mm) at the rate limit, then bends toward +/-270 deg at
    ``bend_speed_fraction`` of the bend rate while rolling to a roll uniform in
    +/-``max_roll_deg`` (deg), turning back early once a wall contact exceeds
    ``turn_back_force_n`` (N, as a careful operator would), and bends back to straight. One row per
    ``control_period_s`` (s) step; a physics fault ends the trajectory (the faulted step is
    dropped). Defaults: ``insertion_range_mm`` 20-40 mm and ``max_roll_deg`` 60 deg for sweeps,
    the scope's whole insertion range and 180 deg for waypoints. ``device_seed``: one device for
    every trajectory (as :func:`generate_static`; default: a new device per trajectory);
    ``transfer_std_rel`` and ``angle_std_rad`` widen the device spread (as there).

    ``motion="waypoints"`` covers what the env produces instead (the kidney-domain training
    set): from the ureter the scope moves toward ``num_waypoints`` random actuator states
    (insertion uniform in ``insertion_range_mm``, roll in +/-``max_roll_deg``, bend in
    +/-270 deg), each at a speed uniform between ``bend_speed_fraction`` and 1 of the rate
    limits, and backs off (3-8 mm of insertion, the bend relaxed to 30-80 %) whenever a contact
    exceeds ``turn_back_force_n``: insertion through the sheath, roll, several contacts at once
    and contacts along the shaft, as in an episode.
    """
    if motion not in MOTIONS:
        raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
    checked_int(num_waypoints, "num_waypoints", minimum=1)
    if not 1 <= num_anatomies:
        raise ValueError(f"num_anatomies must be >= 1, got {num_anatomies}")
    sweep = motion == "sweep"
    if insertion_range_mm is None:  # sweeps start in the pelvis; waypoints roam the whole range
        insertion_range_mm = (20.0, 40.0) if sweep else ScopeConfig.insertion_range_mm
    if max_roll_deg is None:
        max_roll_deg = 60.0 if sweep else 180.0
    low, high = (float(v) for v in insertion_range_mm)
    if not 0.0 <= low <= high <= 60.0:
        raise ValueError(
            f"insertion_range_mm must satisfy 0 <= min <= max <= 60, got {(low, high)}"
        )
    if not 0.0 < bend_speed_fraction <= 1.0:
        raise ValueError(f"bend_speed_fraction must lie in (0, 1], got {bend_speed_fraction}")
    if not control_period_s > 0 or not turn_back_force_n > 0:
        raise ValueError("control_period_s and turn_back_force_n must be > 0")
    _check_device_spread(transfer_std_rel, angle_std_rad)
    anatomy_seeds = tuple((int(seed), 1, i) for i in range(num_anatomies))
    settings = _settings(
        "kidney",
        noise,
        contact_threshold_n,
        turn_back_force_n,
        contact_span_mm=90.0,
        settle_s=0.1,
        max_settle_s=0.1,
        control_period_s=control_period_s,
        anatomy_seeds=anatomy_seeds,
        voxel_mm=float(voxel_mm),
        mesh_dir=None if mesh_dir is None else str(mesh_dir),
        insertion_range_mm=(low, high),
        max_roll_rad=math.radians(max_roll_deg),
        bend_speed_fraction=float(bend_speed_fraction),
        turn_back_force_n=float(turn_back_force_n),
        device_seed=_check_device_seed(device_seed),
        in_situ=_check_in_situ(in_situ_calibration),
        motion=motion,
        num_waypoints=num_waypoints if motion == "waypoints" else 0,
        transfer_std_rel=transfer_std_rel,
        angle_std_rad=angle_std_rad,
    )
    # Build the distance grids once here, so parallel workers only read the cache (no racing
    # writers); the workers need no wall meshes (SDF contact, nothing rendered).
    scene = KidneyScene(
        build_anatomies(anatomy_seeds), voxel_mm=voxel_mm, mesh_dir=settings.mesh_dir
    )
    for anatomy in tqdm(scene.anatomies, desc="distance grids", disable=not progress):
        scene.distance_grid(anatomy)
    return _generate(
        settings,
        num_trajectories,
        seed,
        workers,
        progress,
        1,
        mp_context,
        "trajectory",
        backend,
        ray_address,
    )
