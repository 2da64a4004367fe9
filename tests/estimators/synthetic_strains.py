"""A small, fast StrainDataset for the learned-estimator tests (no physics engine).

Constant bends (kappa uniform in [0, 60] 1/m, phi_b in a +/-0.6 rad band around 0 or pi, like
the paper's in-plane tendon bend) measured by the FBG sensor model with noise and many devices; the
shape is integrated from the true node values; a fake probe adds a local strain bump of
200 µε/N at the contact arc so that force and location are learnable.
"""

from __future__ import annotations

import numpy as np

from estimators.data import FORMAT_VERSION, StrainDataset
from estimators.shape_integration import integrate_shape
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sim.ground_truth import CurvatureProfile

LAYOUT = FiberLayout()


def make_dataset(num_samples: int = 400, seed: int = 0, contact_probability: float = 0.7):
    """``num_samples`` static rows (one sequence each); metadata carries the default layout."""
    rng = np.random.default_rng(seed)
    sensor = FBGSensor(LAYOUT, randomize_calibration=True)
    arcs = np.asarray(LAYOUT.axial_positions_mm)
    m = arcs.size
    kappa = rng.uniform(0.0, 60.0, num_samples)
    phi = rng.uniform(-0.6, 0.6, num_samples) + np.pi * (rng.random(num_samples) < 0.5)
    phi = np.angle(np.exp(1j * phi))
    contact = rng.random(num_samples) < contact_probability
    force = np.where(contact, rng.uniform(0.05, 0.5, num_samples), 0.0)
    location = np.where(contact, rng.uniform(arcs[10], arcs[-1], num_samples), 0.0)
    strains = np.empty((num_samples, m))
    for i in range(num_samples):
        sensor.reset(rng)
        profile = CurvatureProfile.constant(LAYOUT.tube_length_mm, kappa[i], phi[i])
        strains[i] = sensor.measure(profile, 0.0, rng)
    strains += 200.0 * force[:, None] * np.exp(-((arcs - location[:, None]) ** 2) / (2 * 5.0**2))
    kappa_nodes = np.repeat(kappa[:, None], m, axis=1)
    phi_nodes = np.repeat(phi[:, None], m, axis=1)
    nodes, tip = integrate_shape(
        kappa_nodes, phi_nodes, np.zeros_like(kappa_nodes), arcs, LAYOUT.tube_length_mm
    )
    vector = np.stack([kappa_nodes * np.cos(phi_nodes), kappa_nodes * np.sin(phi_nodes)], -1)
    n = num_samples
    return StrainDataset(
        strains_ue=strains.astype(np.float32),
        curvature_per_m=kappa_nodes,
        bend_direction_rad=phi_nodes,
        twist_rate_rad_per_m=np.zeros((n, m)),
        curvature_vector_per_m=vector,
        node_positions_mm=nodes,
        tip_mm=tip,
        force_n=force,
        force_location_mm=location,
        contact=contact,
        sequence_id=np.arange(n),
        time_index=np.zeros(n, dtype=np.int64),
        actuators=np.zeros((n, 3)),
        commanded_force_n=force,
        commanded_arc_mm=location,
        temperature_c=np.zeros(n),
        node_arc_mm=arcs,
        metadata={"format_version": FORMAT_VERSION, "kind": "static", "layout": LAYOUT.to_dict()},
    )
