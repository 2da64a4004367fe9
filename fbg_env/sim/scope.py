"""The scope as a pybullet chain: capsule segments on spring-damper joints, driven by torques.

Integration scheme
------------------
Bending springs of a 4 mm tube on 4 mm segments are far too stiff for explicit spring torques at a
useful physics step (bullet3 #4484 also warns against POSITION_CONTROL "springs"). Each substep we
therefore compute the joint torques *linearly implicitly* (the stable-PD idea): with mass matrix
``M``, bias torques ``b``, stiffness ``K``, damping ``D = (relaxation_time + h) K + drag * M``, and
the contact at the start of the substep -- its generalised force ``t_c = J^T f``, stiffness
``K_c = -dt_c/dq`` and damping ``C_c = -dt_c/dqdot`` (:class:`~fbg_env.contact_state.ContactState`)
-- solve

    (M + h D + h^2 K_c + h C_c) v+ = M v - h K (q - q_rest) - h b + h t_c + h C_c v

and hand pybullet ``tau = -K (q - q_rest) - D v+ + t_c - C_c (v+ - v) - h K_c v+``, whose
semi-implicit Euler step then reproduces ``v+``: the contact force is that at the end of the
substep, linearised, not the last step's. At rest the torque is exactly the spring torque
``-K (q - q_rest)``, so contact forces at equilibrium are those of the elastic chain. (With the
pybullet-mesh reference contact bullet applies the contact forces itself and the solve only
predicts them from the last step's points.) Joints bent past the scope's minimum bend radius
stiffen (an implicit lock spring), and the tendon drive's net push is capped
(:meth:`ScopeChain.effective_rest_angles`).
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.sim.chain_dynamics import ChainModel, euler_step
from fbg_env.sim.chain_kinematics import ChainKinematics
from fbg_env.sim.contact_state import ContactState
from fbg_env.sim.physics_client import LinkSpec, PhysicsClient
from fbg_env.sim.scope_config import ScopeConfig

#: Stiffening of a joint bent past its mechanical limit (relative to its bending stiffness).
LOCK_STIFFNESS_FACTOR = 20.0

#: Who integrates the chain's dynamics: pybullet's ``stepSimulation`` (the default and the
#: reference) or the compiled reproduction of its step (:mod:`fbg_env.sim.chain_dynamics`).
DYNAMICS = ("pybullet", "compiled")

#: Largest joint speed (rad/s) bullet lets the chain reach (and the compiled step clips to).
MAX_JOINT_SPEED = 1e4

#: Colour of an unloaded tube segment.
TUBE_RGBA = (0.15, 0.35, 0.85, 1.0)


def chain_links(config: ScopeConfig, kinematics: ChainKinematics) -> list[LinkSpec]:
    """Link specs of the chain: per joint a massless-axis link (x) then the segment (y)."""
    links: list[LinkSpec] = []
    m, inertia = config.segment_mass_kg, config.segment_inertia_kg_mm2
    r = config.tube_radius_mm
    for j in range(kinematics.num_joints):
        offset = kinematics.joint_offsets_mm[j]
        length = float(kinematics.segment_length_mm[j])
        is_last = j == kinematics.num_joints - 1
        # The last capsule ends flush with the tip; the others overlap their neighbours.
        cylinder = max(length - r, 1e-3) if is_last else length
        links.append(
            LinkSpec(
                parent=2 * j - 1,
                joint_type="revolute",
                joint_axis=(1.0, 0.0, 0.0),
                joint_position_mm=(0.0, 0.0, float(offset)),
                mass_kg=m * 0.1,
                inertia_kg_mm2=(inertia * 0.1,) * 3,
            )
        )
        links.append(
            LinkSpec(
                parent=2 * j,
                joint_type="revolute",
                joint_axis=(0.0, 1.0, 0.0),
                joint_position_mm=(0.0, 0.0, 0.0),
                mass_kg=m,
                inertia_kg_mm2=(inertia,) * 3,
                com_mm=(0.0, 0.0, length / 2.0),
                capsule=(r, cylinder),
                rgba=TUBE_RGBA,
            )
        )
    return links


class ScopeChain:
    """The tube chain inside a :class:`PhysicsClient`; all torques in mN*mm, angles in rad.

    ``collide`` gives the capsules pybullet collision shapes (only the mesh reference contact
    needs them; the SDF contact applies its forces as joint torques). ``dynamics`` (one of
    :data:`DYNAMICS`) says who computes the mass matrix and bias torques and advances the joints:
    pybullet, or the compiled :class:`~fbg_env.sim.chain_dynamics.ChainModel` of the same links
    (then pybullet's joints are only set when someone reads them, :meth:`sync_engine_joints`).
    """

    def __init__(
        self,
        client: PhysicsClient,
        config: ScopeConfig,
        name: str = "scope",
        collide: bool = False,
        dynamics: str = "pybullet",
    ) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        self.client = client
        self.config = config
        self.name = name
        self.dynamics = dynamics
        self.kinematics = ChainKinematics(config)
        n = self.kinematics.num_joints
        links = chain_links(config, self.kinematics)
        client.add_multibody(name, links, max_joint_speed=MAX_JOINT_SPEED, collide=collide)
        #: The chain as arrays for the compiled dynamics (equal to pybullet's to rounding).
        self.model = ChainModel.from_links(links)
        self._torque = np.zeros(2 * n)
        self._bias_at: tuple = (None, None, None)
        self.joints = list(range(2 * n))
        self.segment_links = [2 * j + 1 for j in range(n)]
        per_joint = np.asarray(config.joint_stiffness_mn_mm())
        self.stiffness = np.repeat(per_joint, 2)  # (2N,)
        self.timestep_s = config.physics_timestep_s
        if collide:
            # The tube is the rigid, high-friction side of every pybullet contact (the mesh
            # reference; see set_contact_softness).
            client.set_contact_softness(name, self.segment_links, None, None, friction=1.0)
        self._bend_joints = np.arange(2 * (n - config.num_bending_segments) + 1, 2 * n, 2)
        self._push_limit_rad = config.max_push_moment_nm * 1e6 / self.stiffness[self._bend_joints]
        # Mechanical limit of each joint: the scope's minimum bend radius over its piece.
        pieces = np.repeat(self.kinematics.piece_length_mm, 2)
        self._angle_limit = pieces / config.min_bend_radius_mm
        self._mass = np.eye(2 * n)
        self._system = np.eye(2 * n)
        self._damping = np.zeros((2 * n, 2 * n))

    # ------------------------------------------------------------------ state
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.client.joint_states(self.name, self.joints)

    def set_base_pose(self, position_mm: np.ndarray, orientation_xyzw: np.ndarray) -> None:
        self.client.set_base_pose(self.name, position_mm, orientation_xyzw)

    def set_timestep(self, timestep_s: float, q: np.ndarray | None = None) -> None:
        """Use substeps of ``timestep_s`` (s) from now on (the client's step must match); the
        implicit system is rebuilt at joint angles ``q`` (default: pybullet's)."""
        self.timestep_s = float(timestep_s)
        self.update_mass_matrix(q)

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray]) -> None:
        """Reset the joints to a ``(q, qd)`` state, e.g. :meth:`joint_state`'s, to roll a step
        back."""
        q, qd = snapshot
        self.client.reset_joints(self.name, self.joints, q, qd)

    def rest_angles(self, bend_rad: float) -> np.ndarray:
        """Spring rest angles (2N,): the tendon bend spread uniformly over the bending section."""
        q_rest = np.zeros(len(self.joints))
        q_rest[self._bend_joints] = bend_rad / self.config.num_bending_segments
        return q_rest

    def effective_rest_angles(self, q: np.ndarray, bend_rad: float) -> np.ndarray:
        """Rest angles with the tendon drive's push limit: a bending joint held away from its
        commanded angle feels at most ``max_push_moment_nm`` of net actuation moment."""
        rest = self.rest_angles(bend_rad)
        joints = self._bend_joints
        reach = self._push_limit_rad
        rest[joints] = q[joints] + np.clip(rest[joints] - q[joints], -reach, reach)
        return rest

    # ------------------------------------------------------------------ dynamics
    def update_mass_matrix(self, q: np.ndarray | None = None) -> None:
        """Recompute M and the implicit system at joint angles ``q`` (default: the current
        pose)."""
        if q is None:
            q, _ = self.joint_state()
        h = self.timestep_s
        if self.dynamics == "compiled":
            self._mass = self.model.mass_matrix(q)
        else:
            self._mass = self.client.mass_matrix(self.name, q)
        self._damping, self._system = implicit_system(
            self._mass, self.stiffness, self.config.relaxation_time_s,
            self.config.drag_rate_per_s, h,
        )  # fmt: skip

    def apply_torques(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        bend_rad: float,
        contact: ContactState,
        load_torque: np.ndarray | None = None,
    ) -> np.ndarray:
        """Solve this substep's joint velocities implicitly and set the joint torques.

        ``contact`` is the contact at (q, qd) (its stiffness and damping enter the solve);
        ``load_torque`` (2N,) mN*mm is any other generalised load (a tip load). Returns the
        torques handed to pybullet (mN*mm).
        """
        bias = self.bias_torques(q, qd)
        rest = self.effective_rest_angles(q, bend_rad)
        has_contact = contact.stiffness is not None
        dof = len(self.joints)
        load = np.zeros(dof) if load_torque is None else load_torque
        torque = implicit_torques(
            self._mass, self._system, self._damping, self.stiffness, self._angle_limit,
            q, qd, rest, bias, contact.torque, load,
            contact.stiffness if has_contact else np.zeros((dof, dof)),
            contact.damping if has_contact else np.zeros((dof, dof)),
            has_contact, contact.engine_applies, self.timestep_s, LOCK_STIFFNESS_FACTOR,
        )  # fmt: skip
        self.set_torques(torque)
        return torque

    def bias_torques(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis and centrifugal joint torques (2N,) mN*mm at ``(q, qd)`` (rad, rad/s)."""
        if self.dynamics == "compiled":
            bias = self.model.bias_torques(q, qd)
            self._bias_at = (q, qd, bias)  # the next advance() from (q, qd) reuses it
            return bias
        return self.client.bias_forces(self.name, q, qd)

    def set_torques(self, torque: np.ndarray) -> None:
        """The joint torques (2N,) mN*mm of the next step (handed to pybullet if it steps)."""
        self._torque = torque
        if self.dynamics == "pybullet":
            self.client.set_joint_torques(self.name, self.joints, torque)

    def advance(
        self, q: np.ndarray, qd: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """With compiled dynamics, the joint state (q, qd) one substep of ``h`` (s) on from
        ``(q, qd)`` under the torques set (:func:`~fbg_env.sim.chain_dynamics.euler_step`);
        None with pybullet's (the caller steps the client)."""
        if self.dynamics != "compiled":
            return None
        known = self._bias_at
        bias = known[2] if known[0] is q and known[1] is qd else self.model.bias_torques(q, qd)
        return euler_step(q, qd, self._torque, bias, h, MAX_JOINT_SPEED, *self.model.arrays)

    def sync_engine_joints(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Set pybullet's joints to ``(q, qd)`` (with compiled dynamics, before drawing)."""
        self.client.reset_joints(self.name, self.joints, q, qd)


@numba.njit(cache=True)
def implicit_system(
    mass: np.ndarray,
    stiffness: np.ndarray,
    relaxation_time_s: float,
    drag_rate_per_s: float,
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The damping ``D = (relaxation_time + h) K + drag M`` (K the diagonal ``stiffness``,
    mN*mm/rad) and the implicit system ``M + h D`` of mass matrix ``mass`` at substep ``h`` (s):
    D holds h K, the implicit spring (module docstring). Element by element, as
    ``np.diag((relaxation_time + h) * stiffness) + drag * M`` and ``M + h * D`` compute them."""
    dof = mass.shape[0]
    spring = relaxation_time_s + h
    damping = np.empty((dof, dof))
    system = np.empty((dof, dof))
    for i in range(dof):
        for j in range(dof):
            diagonal = spring * stiffness[i] if i == j else 0.0
            damping[i, j] = diagonal + drag_rate_per_s * mass[i, j]
            system[i, j] = mass[i, j] + h * damping[i, j]
    return damping, system


@numba.njit(cache=True)
def implicit_torques(
    mass: np.ndarray,
    system: np.ndarray,
    damping: np.ndarray,
    stiffness: np.ndarray,
    angle_limit: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    rest: np.ndarray,
    bias: np.ndarray,
    contact_torque: np.ndarray,
    load: np.ndarray,
    contact_stiffness: np.ndarray,
    contact_damping: np.ndarray,
    has_contact: bool,
    engine_applies: bool,
    h: float,
    lock_factor: float,
) -> np.ndarray:
    """The joint torques (2N,) mN*mm of one linearly implicit substep (module docstring):
    spring toward ``rest`` (:meth:`ScopeChain.effective_rest_angles`, with the tendon's push
    limit), lock spring past the bend limit, the external
    generalised force ``load`` and the contact's force, stiffness and damping (which the
    solve only predicts where the engine applies the contact itself)."""
    dof = q.shape[0]
    elastic = -stiffness * (q - rest)
    lock = np.zeros(dof)
    stop = np.zeros(dof)
    for i in range(dof):
        excess = abs(q[i]) - angle_limit[i]
        if excess > 0:
            lock[i] = lock_factor * stiffness[i]
            stop[i] = -lock[i] * excess * np.sign(q[i])
    rhs = mass @ qd + h * (elastic + stop - bias + contact_torque + load)
    matrix = system.copy()
    if has_contact:
        matrix += h * h * contact_stiffness + h * contact_damping
        if not engine_applies:
            rhs += h * (contact_damping @ qd)
    for i in range(dof):
        matrix[i, i] += h * h * lock[i]
    velocity = np.linalg.solve(matrix, rhs)
    # The lock spring is implicit too: its torque uses the new velocity (q + h v).
    torque = elastic + stop - damping @ velocity - h * lock * velocity + load
    if not engine_applies:
        torque += contact_torque
        if has_contact:
            torque -= contact_damping @ (velocity - qd) + h * (contact_stiffness @ velocity)
    return torque


@numba.njit(cache=True)
def abs_max(values: np.ndarray) -> float:
    """``np.abs(values).max()`` of a non-empty (n,) array, compiled: NaN if any value is NaN
    (the largest joint speed or angle, read after every substep)."""
    largest = 0.0
    for i in range(values.shape[0]):
        a = abs(values[i])
        if a != a:
            return a
        if a > largest:
            largest = a
    return largest
