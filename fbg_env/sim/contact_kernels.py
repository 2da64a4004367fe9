"""Compiled kernels of the SDF contact (:mod:`fbg_env.sim.sdf_contact`): no Python loop per element.

``element_centres`` places the contact elements on the chain, ``wall_and_sheath_depths`` asks the
kidney's gridded wall and the analytic sheath how deep each element reaches, and
``element_forces`` evaluates the contact law, the friction and the rows of the contact
Jacobian of the elements in touch. numpy assembles the stiffness and damping matrices from those
rows (BLAS). Units: mm, s, N (forces), mN*mm (torques).
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.anatomy.sdf_grid import trilinear_point
from fbg_env.sim.chain_kinematics import chain_frames


@numba.njit(cache=True)
def element_centres(
    positions: np.ndarray,
    rotations: np.ndarray,
    segment: np.ndarray,
    along: np.ndarray,
    arc: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
) -> np.ndarray:
    """World centres (E, 3) of elements at ``along`` (mm) past the joint of their ``segment``
    (-1: the stub fixed to the base, at ``arc`` on the base z axis), base-frame chain frames."""
    count = segment.shape[0]
    out = np.empty((count, 3))
    local = np.empty(3)
    for e in range(count):
        s = segment[e]
        if s < 0:
            local[0] = 0.0
            local[1] = 0.0
            local[2] = arc[e]
        else:
            for i in range(3):
                local[i] = positions[s, i] + rotations[s, i, 2] * along[e]
        for i in range(3):
            out[e, i] = (
                base_rotation[i, 0] * local[0]
                + base_rotation[i, 1] * local[1]
                + base_rotation[i, 2] * local[2]
                + base_position[i]
            )
    return out


@numba.njit(cache=True)
def wall_and_sheath_depths(
    centres: np.ndarray,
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indentation (E,) mm, outward normals (E, 3) and which field (0 sheath, 1 wall, -1 none)
    of the deeper of a gridded wall (:class:`~fbg_env.contact_fields.WallField`) and an analytic
    sheath (:class:`~fbg_env.contact_fields.SheathField`)."""
    count = centres.shape[0]
    depth = np.full(count, -np.inf)
    normal = np.zeros((count, 3))
    which = np.full(count, -1, dtype=np.int64)
    for e in range(count):
        if has_sheath:
            axial = 0.0
            for i in range(3):
                axial += (centres[e, i] - sheath_entry[i]) * sheath_axis[i]
            if axial < sheath_end:
                # Scalars, not a per-element array: no allocation in this loop.
                rx = centres[e, 0] - sheath_entry[0] - axial * sheath_axis[0]
                ry = centres[e, 1] - sheath_entry[1] - axial * sheath_axis[1]
                rz = centres[e, 2] - sheath_entry[2] - axial * sheath_axis[2]
                rho2 = 0.0
                rho2 += rx * rx
                rho2 += ry * ry
                rho2 += rz * rz
                rho = np.sqrt(rho2)
                d = rho - sheath_radius + radius
                if d > depth[e]:
                    depth[e] = d
                    which[e] = 0
                    scale = max(rho, 1e-12)
                    normal[e, 0] = -rx / scale
                    normal[e, 1] = -ry / scale
                    normal[e, 2] = -rz / scale
        if has_wall:
            axial = 0.0
            for i in range(3):
                axial += (centres[e, i] - wall_entry[i]) * wall_axis[i]
            if axial >= wall_min_depth:
                distance, gx, gy, gz = trilinear_point(
                    values, origin, inv_h, centres[e, 0] - wall_offset[0],
                    centres[e, 1] - wall_offset[1], centres[e, 2] - wall_offset[2],
                )  # fmt: skip
                d = distance + radius
                if d > depth[e]:
                    norm = max(np.sqrt(gx * gx + gy * gy + gz * gz), 1e-12)
                    depth[e] = d
                    which[e] = 1
                    normal[e, 0] = -gx / norm
                    normal[e, 1] = -gy / norm
                    normal[e, 2] = -gz / norm
    return depth, normal, which


@numba.njit(cache=True)
def element_forces(
    joints: np.ndarray,
    axes: np.ndarray,
    segment: np.ndarray,
    surface: np.ndarray,
    normal: np.ndarray,
    depth: np.ndarray,
    weight: np.ndarray,
    law: np.ndarray,
    dead: np.ndarray,
    qd: np.ndarray,
    base_position: np.ndarray,
    base_axis: np.ndarray,
    insertion_speed: float,
    roll_rate: float,
    lookahead_s: float,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]:
    """Forces of the elements in touch at points ``surface`` (A, 3), world frame.

    ``law`` rows are (stiffness, cubic 1/mm^2, relaxation s, friction, slip mm/s); ``dead`` a
    force-controlled element's load (N) or NaN. Elements not yet touching (``depth`` <= 0)
    carry no force; they stiffen the solve if their normal speed closes the gap within
    ``lookahead_s``. Returns (elastic normal force (A,) N: the
    tissue's reaction at that indentation, what ground truth reports; force (A, 3) N, normal
    plus damping plus friction, what acts on the chain; its generalised force (2N,) mN*mm,
    normal Jacobian rows (A, 2N) mm/rad, Jacobian rows
    (3A, 2N), load stiffness (A,) N/mm, normal damping (A,) N*s/mm, friction damping (A,))."""
    count = segment.shape[0]
    dof = axes.shape[0]
    f_el = np.empty(count)
    force = np.empty((count, 3))
    torque = np.zeros(dof)
    j_n = np.zeros((count, dof))
    jac = np.zeros((3 * count, dof))
    k_n = np.empty(count)
    c_n = np.empty(count)
    c_f = np.empty(count)
    v = np.empty(3)
    for e in range(count):
        last = min(2 * segment[e] + 2, dof)
        for i in range(last):
            joint = i // 2
            lx = surface[e, 0] - joints[joint, 0]
            ly = surface[e, 1] - joints[joint, 1]
            lz = surface[e, 2] - joints[joint, 2]
            ax, ay, az = axes[i, 0], axes[i, 1], axes[i, 2]
            jac[3 * e, i] = ay * lz - az * ly
            jac[3 * e + 1, i] = az * lx - ax * lz
            jac[3 * e + 2, i] = ax * ly - ay * lx
        # Velocity of the surface point relative to the wall: joints, insertion and roll.
        rx = surface[e, 0] - base_position[0]
        ry = surface[e, 1] - base_position[1]
        rz = surface[e, 2] - base_position[2]
        v[0] = insertion_speed * base_axis[0] + roll_rate * (base_axis[1] * rz - base_axis[2] * ry)
        v[1] = insertion_speed * base_axis[1] + roll_rate * (base_axis[2] * rx - base_axis[0] * rz)
        v[2] = insertion_speed * base_axis[2] + roll_rate * (base_axis[0] * ry - base_axis[1] * rx)
        for d in range(3):
            for i in range(last):
                v[d] += jac[3 * e + d, i] * qd[i]
        v_n = v[0] * normal[e, 0] + v[1] * normal[e, 1] + v[2] * normal[e, 2]
        vt2 = 0.0
        for d in range(3):
            vt2 += (v[d] - v_n * normal[e, d]) ** 2
        stiffness, cubic, relax, mu, slip = law[e, 0], law[e, 1], law[e, 2], law[e, 3], law[e, 4]
        dd = depth[e]
        if not np.isnan(dead[e]):
            elastic = dead[e]
            k_n[e] = 0.0
            c_n[e] = 0.0
        elif dd <= 0.0:
            # Not yet touching (a speculative element, see SdfContact.evaluate): no force now,
            # but the wall's initial stiffness in the solve if this substep brings it in.
            elastic = 0.0
            k_n[e] = weight[e] * stiffness if dd - v_n * lookahead_s > 0.0 else 0.0
            c_n[e] = 0.0
        else:
            elastic = weight[e] * stiffness * dd * (1.0 + cubic * dd * dd)
            k_n[e] = weight[e] * stiffness * (1.0 + 3.0 * cubic * dd * dd)
            c_n[e] = relax * k_n[e]
        f_el[e] = elastic
        f_n = max(elastic - c_n[e] * v_n, 0.0)
        c_f[e] = mu * f_n / np.sqrt(vt2 + slip * slip)
        for d in range(3):
            force[e, d] = f_n * normal[e, d] - c_f[e] * (v[d] - v_n * normal[e, d])
        for i in range(last):
            row = 0.0
            tq = 0.0
            for d in range(3):
                row += jac[3 * e + d, i] * normal[e, d]
                tq += jac[3 * e + d, i] * force[e, d]
            j_n[e, i] = row
            torque[i] += 1000.0 * tq
    return f_el, force, torque, j_n, jac, k_n, c_n, c_f


@numba.njit(cache=True)
def wall_and_sheath_contact(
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
    lookahead_s: float,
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
    matrices: bool,
):
    """The whole SDF contact of a chain with one gridded wall and one sheath in one call:
    frames, element centres, depths, the elements in touch or within ``gap`` of a wall and
    brought in within ``lookahead_s`` by the current motion (joint rates, insertion and roll at
    ``insertion_speed`` mm/s and ``roll_rate`` rad/s), their forces, and
    the contact stiffness and damping matrices (mN*mm/rad, mN*mm*s/rad). ``laws`` rows are the
    sheath's and the wall's (see :func:`element_forces`). Returns (which field per element
    (A,): 0 sheath, 1 wall; element indices (A,); surface points (A, 3); normals (A, 3);
    depths (A,); elastic forces (A,) N; forces (A, 3) N; generalised force (2N,) mN*mm;
    stiffness (2N, 2N); damping (2N, 2N)). Without ``matrices`` (a read-out, no solve) the two
    matrices are empty (0, 0)."""
    positions, axes, rotations = chain_frames(q, offsets)
    centres = element_centres(
        positions, rotations, segment_all, along_all, arc_all, base_position, base_rotation
    )
    depth, normal, which = wall_and_sheath_depths(
        centres, radius, has_wall, values, origin, inv_h, wall_offset, wall_entry, wall_axis,
        wall_min_depth, has_sheath, sheath_entry, sheath_axis, sheath_radius, sheath_end,
    )  # fmt: skip
    if gap > 0.0:
        # Elements short of a wall are candidates only if the chain's current motion (joints
        # and base, over the lookahead) brings them in; element_forces then decides exactly.
        # Only the elements within the gap need the look-ahead pose.
        near = np.flatnonzero((depth > -gap) & (depth <= 0.0))
        brought_in = np.zeros(depth.shape[0], dtype=np.bool_)
        if near.shape[0] > 0:
            q_ahead = q + lookahead_s * qd
            axis = base_rotation[:, 2]
            position_ahead = base_position + (insertion_speed * lookahead_s) * axis
            angle = roll_rate * lookahead_s
            turn = np.eye(3)
            turn[0, 0] = turn[1, 1] = np.cos(angle)
            turn[1, 0] = np.sin(angle)
            turn[0, 1] = -turn[1, 0]
            rotation_ahead = base_rotation @ turn  # the roll is about the base's own z axis
            p_ahead, _, r_ahead = chain_frames(q_ahead, offsets)
            centres_ahead = element_centres(
                p_ahead, r_ahead, segment_all[near], along_all[near], arc_all[near],
                position_ahead, rotation_ahead,
            )  # fmt: skip
            depth_ahead, _, _ = wall_and_sheath_depths(
                centres_ahead, radius, has_wall, values, origin, inv_h, wall_offset, wall_entry,
                wall_axis, wall_min_depth, has_sheath, sheath_entry, sheath_axis, sheath_radius,
                sheath_end,
            )  # fmt: skip
            for k in range(near.shape[0]):
                brought_in[near[k]] = depth_ahead[k] > 0.0
        active = np.flatnonzero((depth > 0.0) | brought_in)
    else:
        active = np.flatnonzero(depth > 0.0)
    count = active.shape[0]
    dof = axes.shape[0]
    joints = positions @ base_rotation.T + base_position
    axes_w = axes @ base_rotation.T
    surface = np.empty((count, 3))
    for k in range(count):
        e = active[k]
        for i in range(3):
            surface[k, i] = centres[e, i] - radius * normal[e, i]
    law = np.empty((count, 5))
    for k in range(count):
        law[k] = laws[which[active[k]]]
    f_el, force, torque, j_n, jac, k_n, c_n, c_f = element_forces(
        joints, axes_w, segment_all[active], surface, normal[active], depth[active],
        weight_all[active], law, np.full(count, np.nan), qd, base_position,
        np.ascontiguousarray(base_rotation[:, 2]), insertion_speed, roll_rate, lookahead_s,
    )  # fmt: skip
    if matrices:
        stiffness, damping = contact_matrices(j_n, jac, k_n, c_n, c_f, dof)
    else:
        stiffness, damping = np.zeros((0, 0)), np.zeros((0, 0))
    return (
        which[active], active, surface, normal[active], depth[active], f_el, force, torque,
        stiffness, damping,
    )  # fmt: skip


@numba.njit(cache=True)
def contact_matrices(
    j_n: np.ndarray, jac: np.ndarray, k_n: np.ndarray, c_n: np.ndarray, c_f: np.ndarray, dof: int
) -> tuple[np.ndarray, np.ndarray]:
    """Contact stiffness ``J_n^T diag(k) J_n`` (mN*mm/rad) and damping
    ``J^T diag(c_f) J + J_n^T diag(c_n - c_f) J_n`` (mN*mm*s/rad) of the elements' normal rows
    ``j_n`` (A, 2N) and Jacobian rows ``jac`` (3A, 2N), from the load stiffness ``k_n`` (N/mm),
    normal damping ``c_n`` and friction damping ``c_f`` (N*s/mm) of :func:`element_forces`:
    the normal direction has its own damping, the tangential ones friction's."""
    count = k_n.shape[0]
    if count == 0:
        return np.zeros((dof, dof)), np.zeros((dof, dof))
    stiffness = (j_n.T * (1000.0 * k_n)) @ j_n
    friction = np.empty(3 * count)
    for k in range(count):
        for d in range(3):
            friction[3 * k + d] = 1000.0 * c_f[k]
    damping = (jac.T * friction) @ jac + (j_n.T * (1000.0 * (c_n - c_f))) @ j_n
    return stiffness, damping
