"""The scope chain's multibody dynamics, compiled: what pybullet's ``stepSimulation`` does to it.

The scope is a fixed-base serial chain of revolute joints in a world without gravity, driven by
joint torques only (:mod:`fbg_env.sim.scope`). Bullet's Featherstone step of such a chain is the
semi-implicit Euler step

    qdd = M(q)^-1 (tau - b(q, qd)),   qd+ = qd + h qdd,   q+ = q + h qd+

with ``M`` the joint-space mass matrix (pybullet's ``calculateMassMatrix``) and ``b`` the
Coriolis and centrifugal torques (``calculateInverseDynamics`` at zero acceleration). This module
computes the same three things in compiled code from the chain's link specs
(:class:`~fbg_env.sim.physics_client.LinkSpec`): :func:`mass_matrix` by the composite rigid body
algorithm, :func:`bias_torques` by the recursive Newton-Euler algorithm, and :func:`euler_step`.
A substep then needs no pybullet call at all, and a batch of scopes steps in one compiled call
(:mod:`fbg_env.sim.batched`). ``tests/fbg_env/test_chain_dynamics.py`` holds all three to
pybullet's own numbers (``ScopeSimulator(dynamics="pybullet")`` keeps pybullet's step as the
reference); the simulator's default stays pybullet.

Conventions (pybullet's ``createMultiBody``): link ``i`` hangs from link ``i - 1`` (the fixed
base for ``i = 0``); its joint sits at ``joint_position_mm`` in the parent's link frame, its
frame is the parent's rotated by ``q_i`` about ``joint_axis``, and its centre of mass is at
``com_mm`` in its own frame with a diagonal inertia there. Units: mm, kg, s (so torques in
mN*mm, as everywhere in the package).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from fbg_env.sim.physics_client import LinkSpec


@dataclass(frozen=True)
class ChainModel:
    """A serial revolute chain as arrays (the compiled functions' inputs).

    Attributes:
        axis: (n, 3) unit joint axes in each link's frame.
        joint_position_mm: (n, 3) joint positions in the parent's link frame, mm.
        mass_kg: (n,) link masses, kg.
        inertia_kg_mm2: (n, 3) principal inertias about each centre of mass, kg*mm^2.
        com_mm: (n, 3) centres of mass in each link's frame, mm.
    """

    axis: np.ndarray
    joint_position_mm: np.ndarray
    mass_kg: np.ndarray
    inertia_kg_mm2: np.ndarray
    com_mm: np.ndarray

    @classmethod
    def from_links(cls, links: Sequence[LinkSpec]) -> ChainModel:
        """The model of ``links``; they must form one serial chain of revolute joints."""
        for i, link in enumerate(links):
            if link.parent != i - 1:
                raise ValueError(f"link {i}: expected parent {i - 1} (a serial chain)")
            if link.joint_type != "revolute":
                raise ValueError(f"link {i}: expected a revolute joint, got {link.joint_type!r}")
        axis = np.array([link.joint_axis for link in links], dtype=np.float64)
        norms = np.linalg.norm(axis, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-12):
            raise ValueError("every joint axis must be a unit vector")
        arrays = (
            axis,
            np.array([link.joint_position_mm for link in links], dtype=np.float64),
            np.array([link.mass_kg for link in links], dtype=np.float64),
            np.array([link.inertia_kg_mm2 for link in links], dtype=np.float64),
            np.array([link.com_mm for link in links], dtype=np.float64),
        )
        for array in arrays:
            array.setflags(write=False)
        return cls(*arrays)

    @property
    def dof(self) -> int:
        return int(self.mass_kg.shape[0])

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix (n, n) at ``q`` (rad), kg*mm^2."""
        return mass_matrix(self._q(q), *self.arrays)

    def bias_torques(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis and centrifugal joint torques (n,) mN*mm at ``q`` (rad), ``qd`` (rad/s)."""
        return bias_torques(self._q(q), self._q(qd), *self.arrays)

    def step(
        self, q: np.ndarray, qd: np.ndarray, torque: np.ndarray, h: float, max_speed: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The state ``(q+, qd+)`` one semi-implicit Euler step of ``h`` (s) on under joint
        ``torque`` (n,) mN*mm, joint speeds clipped to ``max_speed`` (rad/s)."""
        q, qd = self._q(q), self._q(qd)
        bias = bias_torques(q, qd, *self.arrays)
        return euler_step(q, qd, self._q(torque), bias, float(h), float(max_speed), *self.arrays)

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """The model's arrays in the compiled functions' argument order (axis, joint position,
        mass, inertia, centre of mass)."""
        return (self.axis, self.joint_position_mm, self.mass_kg, self.inertia_kg_mm2, self.com_mm)

    def _q(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (self.dof,):
            raise ValueError(f"expected shape ({self.dof},), got {v.shape}")
        return v


@numba.njit(cache=True)
def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    out = np.empty((3, 3))
    out[0, 0] = c + x * x * t
    out[0, 1] = x * y * t - z * s
    out[0, 2] = x * z * t + y * s
    out[1, 0] = y * x * t + z * s
    out[1, 1] = c + y * y * t
    out[1, 2] = y * z * t - x * s
    out[2, 0] = z * x * t - y * s
    out[2, 1] = z * y * t + x * s
    out[2, 2] = c + z * z * t
    return out


@numba.njit(cache=True)
def link_frames(
    q: np.ndarray,
    axis: np.ndarray,
    joint_position: np.ndarray,
    inertia: np.ndarray,
    com: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per link, in the base frame: joint position p (n, 3), joint axis z (n, 3), centre of mass
    c (n, 3) and inertia about it (n, 3, 3)."""
    n = q.shape[0]
    p = np.empty((n, 3))
    z = np.empty((n, 3))
    c = np.empty((n, 3))
    inertia_world = np.empty((n, 3, 3))
    rotation = np.eye(3)
    turned = np.empty((3, 3))
    origin = np.zeros(3)
    for i in range(n):
        for a in range(3):
            origin[a] += (
                rotation[a, 0] * joint_position[i, 0]
                + rotation[a, 1] * joint_position[i, 1]
                + rotation[a, 2] * joint_position[i, 2]
            )
        step = _rotation(axis[i], q[i])
        for a in range(3):
            for b in range(3):
                turned[a, b] = (
                    rotation[a, 0] * step[0, b]
                    + rotation[a, 1] * step[1, b]
                    + rotation[a, 2] * step[2, b]
                )
        rotation[:, :] = turned
        for a in range(3):
            p[i, a] = origin[a]
            z[i, a] = (
                rotation[a, 0] * axis[i, 0]
                + rotation[a, 1] * axis[i, 1]
                + rotation[a, 2] * axis[i, 2]
            )
            c[i, a] = origin[a] + (
                rotation[a, 0] * com[i, 0] + rotation[a, 1] * com[i, 1] + rotation[a, 2] * com[i, 2]
            )
        for a in range(3):
            for b in range(3):
                inertia_world[i, a, b] = (
                    rotation[a, 0] * inertia[i, 0] * rotation[b, 0]
                    + rotation[a, 1] * inertia[i, 1] * rotation[b, 1]
                    + rotation[a, 2] * inertia[i, 2] * rotation[b, 2]
                )
    return p, z, c, inertia_world


@numba.njit(cache=True)
def mass_matrix(
    q: np.ndarray,
    axis: np.ndarray,
    joint_position: np.ndarray,
    mass: np.ndarray,
    inertia: np.ndarray,
    com: np.ndarray,
) -> np.ndarray:
    """Joint-space mass matrix (n, n) kg*mm^2 of the serial chain at ``q`` (composite rigid
    bodies: joint k moving at unit rate carries links k..n-1 as one body; its momentum's moment
    about joint j, along j's axis, is M[j, k])."""
    p, z, c, inertia_world = link_frames(q, axis, joint_position, inertia, com)
    return mass_matrix_of_frames(p, z, c, inertia_world, mass)


@numba.njit(cache=True)
def mass_matrix_of_frames(
    p: np.ndarray, z: np.ndarray, c: np.ndarray, inertia_world: np.ndarray, mass: np.ndarray
) -> np.ndarray:
    """:func:`mass_matrix` from the link frames ``link_frames`` gives at ``q`` (joint positions,
    axes and centres of mass (n, 3) mm, inertias (n, 3, 3) kg*mm^2, all in the base frame): a
    substep that also needs :func:`bias_torques_of_frames` at the same ``q`` computes the
    frames once."""
    n = p.shape[0]
    out = np.empty((n, n))
    # Composite bodies k..n-1, from the tip: mass, first moment, inertia about the base origin.
    total_mass = 0.0
    first = np.zeros(3)
    about_origin = np.zeros((3, 3))
    centre = np.empty(3)
    linear = np.empty(3)
    angular = np.empty(3)
    about_centre = np.empty((3, 3))
    for k in range(n - 1, -1, -1):
        m = mass[k]
        total_mass += m
        squared = c[k, 0] * c[k, 0] + c[k, 1] * c[k, 1] + c[k, 2] * c[k, 2]
        for a in range(3):
            first[a] += m * c[k, a]
            for b in range(3):
                about_origin[a, b] += inertia_world[k, a, b] - m * c[k, a] * c[k, b]
            about_origin[a, a] += m * squared
        for a in range(3):
            centre[a] = first[a] / total_mass
        squared = centre[0] * centre[0] + centre[1] * centre[1] + centre[2] * centre[2]
        for a in range(3):
            for b in range(3):
                about_centre[a, b] = about_origin[a, b] + total_mass * centre[a] * centre[b]
            about_centre[a, a] -= total_mass * squared
        # Momentum of the composite turning at unit rate about joint k.
        d0, d1, d2 = centre[0] - p[k, 0], centre[1] - p[k, 1], centre[2] - p[k, 2]
        z0, z1, z2 = z[k, 0], z[k, 1], z[k, 2]
        linear[0] = total_mass * (z1 * d2 - z2 * d1)
        linear[1] = total_mass * (z2 * d0 - z0 * d2)
        linear[2] = total_mass * (z0 * d1 - z1 * d0)
        for a in range(3):
            angular[a] = about_centre[a, 0] * z0 + about_centre[a, 1] * z1 + about_centre[a, 2] * z2
        for j in range(k + 1):
            r0, r1, r2 = centre[0] - p[j, 0], centre[1] - p[j, 1], centre[2] - p[j, 2]
            m0 = angular[0] + r1 * linear[2] - r2 * linear[1]
            m1 = angular[1] + r2 * linear[0] - r0 * linear[2]
            m2 = angular[2] + r0 * linear[1] - r1 * linear[0]
            value = z[j, 0] * m0 + z[j, 1] * m1 + z[j, 2] * m2
            out[j, k] = value
            out[k, j] = value
    return out


@numba.njit(cache=True)
def _cross_into(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@numba.njit(cache=True)
def bias_torques(
    q: np.ndarray,
    qd: np.ndarray,
    axis: np.ndarray,
    joint_position: np.ndarray,
    mass: np.ndarray,
    inertia: np.ndarray,
    com: np.ndarray,
) -> np.ndarray:
    """Joint torques (n,) mN*mm that hold the chain at zero joint acceleration at ``(q, qd)``
    with no gravity: the Coriolis and centrifugal terms (recursive Newton-Euler)."""
    p, z, c, inertia_world = link_frames(q, axis, joint_position, inertia, com)
    return bias_torques_of_frames(qd, p, z, c, inertia_world, mass)


@numba.njit(cache=True)
def bias_torques_of_frames(
    qd: np.ndarray,
    p: np.ndarray,
    z: np.ndarray,
    c: np.ndarray,
    inertia_world: np.ndarray,
    mass: np.ndarray,
) -> np.ndarray:
    """:func:`bias_torques` at joint rates ``qd`` (rad/s) from the link frames at ``q`` (as
    :func:`mass_matrix_of_frames` takes them)."""
    n = qd.shape[0]
    omega = np.zeros(3)
    alpha = np.zeros(3)
    accel = np.zeros(3)  # acceleration of the current joint's origin
    arm = np.empty(3)
    t1 = np.empty(3)
    t2 = np.empty(3)
    spin = np.empty(3)
    forces = np.empty((n, 3))
    moments = np.empty((n, 3))
    for i in range(n):
        if i > 0:
            for a in range(3):
                arm[a] = p[i, a] - p[i - 1, a]
            _cross_into(t1, alpha, arm)
            _cross_into(t2, omega, arm)
            accel += t1
            _cross_into(t1, omega, t2)
            accel += t1
        for a in range(3):
            spin[a] = z[i, a] * qd[i]
        _cross_into(t1, omega, spin)
        alpha += t1
        omega += spin
        for a in range(3):
            arm[a] = c[i, a] - p[i, a]
        _cross_into(t1, alpha, arm)
        _cross_into(t2, omega, arm)
        for a in range(3):
            forces[i, a] = mass[i] * (accel[a] + t1[a])
        _cross_into(t1, omega, t2)
        for a in range(3):
            forces[i, a] += mass[i] * t1[a]
        inertia_i = inertia_world[i]
        for a in range(3):
            t2[a] = (
                inertia_i[a, 0] * omega[0] + inertia_i[a, 1] * omega[1] + inertia_i[a, 2] * omega[2]
            )
        _cross_into(t1, omega, t2)
        for a in range(3):
            moments[i, a] = (
                inertia_i[a, 0] * alpha[0]
                + inertia_i[a, 1] * alpha[1]
                + inertia_i[a, 2] * alpha[2]
                + t1[a]
            )
    torque = np.empty(n)
    force_out = np.zeros(3)
    moment_out = np.zeros(3)  # about joint i
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            for a in range(3):
                arm[a] = p[i + 1, a] - p[i, a]
            _cross_into(t1, arm, force_out)
            moment_out += t1
        for a in range(3):
            arm[a] = c[i, a] - p[i, a]
            t2[a] = forces[i, a]
        _cross_into(t1, arm, t2)
        for a in range(3):
            moment_out[a] += moments[i, a] + t1[a]
            force_out[a] += forces[i, a]
        torque[i] = z[i, 0] * moment_out[0] + z[i, 1] * moment_out[1] + z[i, 2] * moment_out[2]
    return torque


@numba.njit(cache=True)
def euler_step(
    q: np.ndarray,
    qd: np.ndarray,
    torque: np.ndarray,
    bias: np.ndarray,
    h: float,
    max_speed: float,
    axis: np.ndarray,
    joint_position: np.ndarray,
    mass: np.ndarray,
    inertia: np.ndarray,
    com: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(q+, qd+)``: qdd = M^-1 (torque - bias), qd+ = qd + h qdd (clipped to
    +-``max_speed``), q+ = q + h qd+; ``bias`` is :func:`bias_torques` at ``(q, qd)`` (the
    substep computed it already for its torques)."""
    matrix = mass_matrix(q, axis, joint_position, mass, inertia, com)
    return euler_step_with_matrix(q, qd, torque, bias, matrix, h, max_speed)


@numba.njit(cache=True)
def euler_step_with_matrix(
    q: np.ndarray,
    qd: np.ndarray,
    torque: np.ndarray,
    bias: np.ndarray,
    matrix: np.ndarray,
    h: float,
    max_speed: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`euler_step` with the mass ``matrix`` (n, n) kg*mm^2 at ``q`` already computed
    (:func:`mass_matrix_of_frames`)."""
    acceleration = np.linalg.solve(matrix, torque - bias)
    velocity = qd + h * acceleration
    for i in range(velocity.shape[0]):
        if velocity[i] > max_speed:
            velocity[i] = max_speed
        elif velocity[i] < -max_speed:
            velocity[i] = -max_speed
    return q + h * velocity, velocity
