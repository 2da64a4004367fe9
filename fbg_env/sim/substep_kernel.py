"""One scope's substep in one compiled call: the SDF contact, the axial resistance, the rest
angles and the implicit solve, as :meth:`ScopeSimulator._substep
<fbg_env.sim.simulator.ScopeSimulator._substep>` computes them from separate calls.

The single simulator calls :func:`substep_torques` for its substep where it can (SDF contact of
at most one gridded wall and one sheath, a scene without actuated bodies, no tip load), and the
batched driver (:func:`fbg_env.sim.batched.batched_substep_torques` and
:func:`~fbg_env.sim.batched.batched_control_step`) calls it per scope: both run
the same compiled functions, so the physics is the same to the last bit.
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.sim.contact_kernels import wall_and_sheath_contact
from fbg_env.sim.contact_state import axial_resistance
from fbg_env.sim.scope import implicit_torques


@numba.njit(cache=True)
def substep_torques(
    q: np.ndarray,
    qd: np.ndarray,
    offsets: np.ndarray,
    segment_all: np.ndarray,
    along_all: np.ndarray,
    arc_all: np.ndarray,
    weight_all: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    insertion_speed: float,
    roll_rate: float,
    h: float,
    gap: float,
    radius: float,
    has_wall: bool,
    values: np.ndarray,
    origin: np.ndarray,
    inv_h: float,
    wall_offset: np.ndarray,
    wall_entry: np.ndarray,
    wall_axis: np.ndarray,
    wall_min_depth: float,
    has_sheath: bool,
    sheath_entry: np.ndarray,
    sheath_axis: np.ndarray,
    sheath_radius: float,
    sheath_end: float,
    laws: np.ndarray,
    mass: np.ndarray,
    system: np.ndarray,
    damping: np.ndarray,
    stiffness: np.ndarray,
    angle_limit: np.ndarray,
    bend_joints: np.ndarray,
    push_limit: np.ndarray,
    bend_per_joint: float,
    bias: np.ndarray,
    entry_axis: np.ndarray,
    lock_factor: float,
) -> tuple[np.ndarray, float]:
    """One substep's joint torques (2N,) mN*mm and axial resistance (N) of one scope: the SDF
    contact with look-ahead ``h`` (``wall_and_sheath_contact``, with stiffness and damping),
    its resistance along ``entry_axis`` (0 without contact), the tendon's push-limited rest
    angles (``ScopeChain.effective_rest_angles``, ``bend_per_joint`` rad on each of
    ``bend_joints``) and the implicit solve (``implicit_torques``, no load, the contact applied
    as joint torques)."""
    dof = q.shape[0]
    _, index, _, _, _, _, force, contact_torque, k_c, c_c = wall_and_sheath_contact(
        q, qd, offsets, segment_all, along_all, arc_all, weight_all, base_position,
        base_rotation, insertion_speed, roll_rate, h, gap, radius, has_wall, values, origin,
        inv_h, wall_offset, wall_entry, wall_axis, wall_min_depth, has_sheath, sheath_entry,
        sheath_axis, sheath_radius, sheath_end, laws, True,
    )  # fmt: skip
    load = np.zeros(dof)
    has_contact = index.shape[0] > 0
    resistance = 0.0
    if has_contact:
        resistance = axial_resistance(force, entry_axis)
    else:
        contact_torque = load
        k_c = np.zeros((dof, dof))
        c_c = k_c
    rest = np.zeros(dof)
    for m in range(bend_joints.shape[0]):
        j = bend_joints[m]
        reach = push_limit[m]
        rest[j] = q[j] + _clip(bend_per_joint - q[j], -reach, reach)
    torque = implicit_torques(
        mass, system, damping, stiffness, angle_limit, q, qd, rest, bias, contact_torque, load,
        k_c, c_c, has_contact, False, h, lock_factor,
    )  # fmt: skip
    return torque, resistance


@numba.njit(cache=True)
def _clip(x: float, low: float, high: float) -> float:
    """``np.clip`` of a scalar, to the bit: a NaN stays NaN, and a tie keeps the value."""
    if np.isnan(x):
        return x
    y = x if x >= low else low
    return y if y <= high else high
