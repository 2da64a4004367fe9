"""How well can *any* estimator place a probe contact from these strains? The Cramér-Rao bound.

For a static probe-bench sample the strains are ``e = f(a, F, b) + T u + n``: the noise-free
gauge-averaged strains ``f`` (µε) of the tube bent by the tendon (bend ``b``, rad) and pressed
by the probe (arc ``a``, mm; force ``F``, N), a common-mode temperature strain ``T u`` (``u``
the apparent strain per °C, ``T`` drawn with the sensor's offset spread) and the sensor's white
noise ``n`` (std ``sigma_s = hypot(white, growth * |kappa_s|)`` µε per grating, the sensor's own
model). No unbiased estimator of ``a`` has a standard deviation below the bound

* ``known_nuisance_mm = 1 / sqrt(sum_s (df_s/da / sigma_s)^2)``: bend, force and temperature
  known (a genie; nothing does better);
* ``unknown_nuisance_mm = sqrt([I^-1]_aa)`` with the Fisher information ``I = J^T S^-1 J + P`` of
  the Jacobian ``J = [df/da, df/dF, df/db, u]``, ``S = diag(sigma_s^2)`` and ``P`` the
  temperature prior's information ``1 / std_T^2`` (bend and force: no prior information; the
  device calibration is taken as known, which can only lower the bound).

The noise std grows with the curvature, so the state moves the covariance too; the information
that carries (``2 (dsigma/da)^2 / sigma^2`` per grating) is left out: the std changes by under
0.05 µε per 1/m of curvature, against the strain's change of up to 34 µε per 1/m (the nominal
device), a factor of about 1e-5 in information.

The Jacobian comes from central differences of the simulator itself: each sample is replayed
from its seed (the generator's draws in order), then simulated again with the arc, the force and
the bend moved by a small step each (7 settled simulations a sample, about 0.15 s). The arc step
is small (0.25 mm) because the chain is made of segments: the strains' slope along the arc is
piecewise, and the one-sided slopes differ by up to about 15 % across a segment joint.

Reading: where the bound is a few millimetres the strains place the contact and an estimator's
larger error is the estimator's; where it is tens of millimetres (light contacts near the base,
where the stiff shaft barely bends) no estimator can place it, whatever it is trained on. The
bound is local (it needs a signal above the noise, a high-SNR statement); where it exceeds the
contact span the useful statement is only that the strains do not place the contact.

Units: mm, N, rad, µε.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from estimators.data.pool import task_seeds
from estimators.data.protocols import GeneratorSettings, SimulationProtocol
from fbg_env.sim.simulator import ActuatorState

#: Central-difference steps: arc (mm), force (relative, with a floor in N) and bend (rad).
ARC_STEP_MM = 0.25
FORCE_STEP_REL = 0.1
MIN_FORCE_STEP_N = 0.002
BEND_STEP_RAD = math.radians(1.0)


@dataclass(frozen=True)
class LocationBound:
    """Per analysed row: the data set row, its true force (N) and location (mm), and the two
    Cramér-Rao bounds (mm) of the module docstring."""

    rows: np.ndarray
    true_force_n: np.ndarray
    true_location_mm: np.ndarray
    known_nuisance_mm: np.ndarray
    unknown_nuisance_mm: np.ndarray


def _replay_draws(protocol: SimulationProtocol, seed: np.random.SeedSequence) -> dict:
    """The static protocol's first-attempt draws for a sample, in its order (see
    ``SimulationProtocol._static``), and the sensor reset that follows them."""
    rng = np.random.default_rng(seed)
    max_bend = protocol.sim.config.max_bend_rad
    bend = float(rng.uniform(-max_bend, max_bend))
    with_contact = bool(rng.random() < protocol.settings.contact_probability)
    arc, force, azimuth = protocol._probe_draw(rng, 0.0)
    protocol.sensor.reset(rng)
    return {"bend": bend, "with_contact": with_contact, "arc": arc, "force": force, "az": azimuth}


def _ideal(
    protocol: SimulationProtocol, bend: float, arc: float, force: float, azimuth: float
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free strains (M,) µε and the noise std (M,) µε of one settled probe sample."""
    protocol._start(ActuatorState(bend_rad=bend))
    protocol.sim.engage_probe(arc, force, azimuth)
    protocol._settle()
    truth = protocol.sim.ground_truth()
    sensor = protocol.sensor
    strains, kappa = sensor.model.evaluate(truth.profile, sensor.calibration)
    noise = sensor.noise
    std = np.hypot(noise.white_noise_ue, noise.curvature_noise_ue_per_inv_m * np.abs(kappa))
    return np.asarray(strains, dtype=np.float64), np.asarray(std, dtype=np.float64)


def _jacobian(protocol: SimulationProtocol, draw: dict) -> tuple[np.ndarray, np.ndarray]:
    """The (M, 4) derivatives of the strains (µε) by arc (mm), force (N), bend (rad) and
    temperature (°C) at one replayed sample, and the (M,) noise std (µε) there.

    Each derivative is a central difference whose stencil is clipped to the parameter's range
    (arc within the tube, force above 0, bend within the tendon's limit, which the simulator
    clips to), so a sample at a limit gets a one-sided difference rather than a halved one.
    """
    config = protocol.sim.config
    point = {"bend": draw["bend"], "arc": draw["arc"], "force": draw["force"]}
    steps = {
        "arc": (ARC_STEP_MM, 0.0, config.tube_length_mm),
        "force": (max(FORCE_STEP_REL * draw["force"], MIN_FORCE_STEP_N), 0.0, math.inf),
        "bend": (BEND_STEP_RAD, -config.max_bend_rad, config.max_bend_rad),
    }
    _, std = _ideal(protocol, azimuth=draw["az"], **point)
    columns = []
    for key, (step, low, high) in steps.items():
        plus = {**point, key: min(point[key] + step, high)}
        minus = {**point, key: max(point[key] - step, low)}
        span = plus[key] - minus[key]
        strains_plus = _ideal(protocol, azimuth=draw["az"], **plus)[0]
        strains_minus = _ideal(protocol, azimuth=draw["az"], **minus)[0]
        columns.append((strains_plus - strains_minus) / span)
    columns.append(np.full(std.shape, protocol.sensor.noise.apparent_strain_ue_per_c))
    return np.stack(columns, axis=1), std


def _bounds(protocol: SimulationProtocol, draw: dict) -> tuple[float, float]:
    """(known-nuisance, unknown-nuisance) bound on the arc, mm, of one replayed sample."""
    derivatives, std = _jacobian(protocol, draw)
    noise = protocol.sensor.noise
    jacobian = derivatives / std[:, None]
    information = jacobian.T @ jacobian
    if noise.temperature_enabled and noise.temperature_offset_std_c > 0:
        information[3, 3] += 1.0 / noise.temperature_offset_std_c**2
    else:  # no temperature strain: the column is known to be zero
        information[3, :] = information[:, 3] = 0.0
        information[3, 3] = 1.0
    known = 1.0 / math.sqrt(max(information[0, 0], 1e-300))
    try:
        unknown = math.sqrt(max(np.linalg.inv(information)[0, 0], 0.0))
    except np.linalg.LinAlgError:
        unknown = math.inf
    return known, max(unknown, known)


def static_location_bound(
    dataset: Any, rows: np.ndarray | None = None, progress: bool = True
) -> LocationBound:
    """The Cramér-Rao bounds of the contact location (mm) of a static data set's contact rows.

    Args:
        dataset: a :class:`~estimators.data.StrainDataset` made by ``fbg dataset static`` (its
            metadata holds the generator settings and seed the rows are replayed from).
        rows: indices of the rows to analyse (default all); rows without a true contact, and the
            rows whose sample needed a retry after a physics fault, are left out.
        progress: show a progress bar (tqdm).

    Returns:
        a :class:`LocationBound` over the analysed rows.
    """
    if dataset.metadata.get("kind") != "static":
        raise ValueError(
            "static_location_bound: expected a static data set (fbg dataset static), got kind "
            f"{dataset.metadata.get('kind')!r}"
        )
    count = int(dataset.metadata["generator"]["num_samples"])
    seeds = task_seeds(int(dataset.metadata["seed"]), count)
    rows = np.arange(len(dataset)) if rows is None else np.asarray(rows, dtype=np.int64)
    if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= len(dataset))):
        raise ValueError(f"static_location_bound: rows must index the {len(dataset)} rows")
    rows = rows[np.asarray(dataset.contact, dtype=bool)[rows]]
    protocol = SimulationProtocol(GeneratorSettings.from_metadata(dataset.metadata))
    kept, known, unknown = [], [], []
    try:
        for row in tqdm(rows, desc="location bound", unit="sample", disable=not progress):
            draw = _replay_draws(protocol, seeds[int(dataset.sequence_id[row])])
            replayed = (
                draw["with_contact"]
                and abs(draw["bend"] - float(dataset.actuators[row, -1])) < 1e-9
                and abs(draw["arc"] - float(dataset.commanded_arc_mm[row])) < 1e-9
            )
            if not replayed:
                continue
            k, u = _bounds(protocol, draw)
            kept.append(int(row))
            known.append(k)
            unknown.append(u)
    finally:
        protocol.close()
    kept_rows = np.asarray(kept, dtype=np.int64)
    return LocationBound(
        rows=kept_rows,
        true_force_n=np.asarray(dataset.force_n, dtype=np.float64)[kept_rows],
        true_location_mm=np.asarray(dataset.force_location_mm, dtype=np.float64)[kept_rows],
        known_nuisance_mm=np.asarray(known, dtype=np.float64),
        unknown_nuisance_mm=np.asarray(unknown, dtype=np.float64),
    )
