"""Many scopes' control steps at once: the substeps of N :class:`ScopeSimulator` in lockstep.

Each simulator keeps its own pybullet client (DIRECT). One world holding all N chains would
need one ``stepSimulation`` per substep instead of N, but bullet's step grows faster than
linearly with the multibodies in a world (16 chains in one world took 2.3-2.8x the time of 16
one-chain worlds here, ``benchmarks/bench_vector_env.py --one-world``), so the chains stay
apart and what is batched is everything around pybullet: per substep, the SDF contact
(:func:`~fbg_env.sim.contact_kernels.wall_and_sheath_contact`), the insertion drive's axial
resistance, the tendon's push-limited rest angles and the linearly implicit solve
(:func:`~fbg_env.sim.scope.implicit_torques`) of every scope run in one compiled call, on the
same compiled functions the single simulator calls, so the physics is the single simulator's to
the last bit. The pybullet calls (mass matrix every ``mass_matrix_every`` substeps, bias forces,
torques, ``stepSimulation``, joint states) stay per scope: pybullet has no batched form of them.
With ``dynamics="compiled"`` simulators (:mod:`fbg_env.sim.chain_dynamics`) there are none, and
the whole control step goes into one compiled call (:func:`batched_control_step`): per scope
and substep the actuator increment and the insertion drive's slip, the base pose, the mass
matrix refresh, the bias torques, the substep's torques and the step of the joints, again on
the single simulator's compiled functions and in its order of operations (the base rotations,
numpy matrix products, are computed before the call), so the joint states equal the single
simulator's bit for bit; only what the substeps leave is handed back to each simulator
(:meth:`ScopeSimulator.end_control_substeps`).

A control step that faults or goes unsettled in any scope is redone for that scope alone by
its own simulator (:meth:`ScopeSimulator.finish_step`), exactly as a single step would be.

After the step, :meth:`BatchedPhysics.ground_truths` reads every scope's ground truth in one
more compiled call (:func:`~fbg_env.sim.readout_kernels.batched_readout`: the kinematic read-out
and the merged contacts of each scope, the single simulator's kernels in its order), and each
simulator builds its record from its rows (:meth:`ScopeSimulator.truth_of_readout`), so the
records equal :meth:`ScopeSimulator.ground_truth`'s bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from numba.typed import List as TypedList

from fbg_env.sim import simulator as simulator_module
from fbg_env.sim.chain_dynamics import (
    bias_torques_of_frames,
    euler_step_with_matrix,
    link_frames,
    mass_matrix_of_frames,
)
from fbg_env.sim.contact_state import contacts_from_rows
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.sim.readout_kernels import batched_readout
from fbg_env.sim.scenes import Scene
from fbg_env.sim.scope import LOCK_STIFFNESS_FACTOR, MAX_JOINT_SPEED, abs_max, implicit_system
from fbg_env.sim.sdf_contact import SPECULATIVE_GAP_MM, SdfContact
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator, StepPlan
from fbg_env.sim.substep_kernel import substep_torques
from fbg_env.utils.rotations import matrices_to_quaternions, rot_z


def batchable(sim: ScopeSimulator) -> bool:
    """Whether ``sim``'s substep is what :class:`BatchedPhysics` computes: SDF contact of at most
    one gridded wall and one sheath (no point field), no GUI, no tip load, a scene without
    actuated bodies."""
    if not isinstance(sim.contact_model, SdfContact) or not sim._engine_pose_lazy:
        return False
    if type(sim.scene).before_substep is not Scene.before_substep or sim.has_tip_load:
        return False
    plan = sim.contact_model._plan(sim.scene.contact_fields())
    return plan.compiled and not plan.points


class BatchedPhysics:
    """Steps the control steps of several simulators together (see the module docstring).

    Args:
        sims: the simulators, all of the same :class:`~fbg_env.sim.scope_config.ScopeConfig`
            (equal chain geometry, substep and mass-matrix period).
    """

    def __init__(self, sims: Sequence[ScopeSimulator]) -> None:
        self.sims = list(sims)
        if not self.sims:
            raise ValueError("BatchedPhysics needs at least one simulator")
        first = self.sims[0]
        for sim in self.sims[1:]:
            if sim.config != first.config or sim.mass_matrix_every != first.mass_matrix_every:
                raise ValueError("BatchedPhysics: every simulator needs the same ScopeConfig")
            if sim.dynamics != first.dynamics:
                raise ValueError("BatchedPhysics: every simulator needs the same dynamics")
        #: Whether the joints are stepped in the compiled call (no pybullet call per substep).
        self.compiled = first.dynamics == "compiled"
        self._model = first.scope.model.arrays
        count, dof = len(self.sims), 2 * first.kinematics.num_joints
        contact: SdfContact = first.contact_model  # type: ignore[assignment]
        scope = first.scope
        self._geometry = (
            first.kinematics.joint_offsets_mm,
            contact._segment,
            contact._along,
            contact.element_arc_mm,
            contact.element_weight_mm,
        )
        self._chain = (
            scope.stiffness,
            scope._angle_limit,
            np.ascontiguousarray(scope._bend_joints, dtype=np.int64),
            np.ascontiguousarray(scope._push_limit_rad),
        )
        self._bend_segments = first.config.num_bending_segments
        #: The compiled substep kernel (an attribute, so that a benchmark can time it).
        self.kernel = batched_control_step if self.compiled else batched_substep_torques
        self._q = np.zeros((count, dof))
        self._qd = np.zeros((count, dof))
        self._bias = np.zeros((count, dof))
        self._position = np.zeros((count, 3))
        self._rotation = np.zeros((count, 3, 3))
        self._speed = np.zeros((count, 2))
        self._bend = np.zeros(count)
        self._mass = np.zeros((count, dof, dof))
        self._system = np.zeros((count, dof, dof))
        self._damping = np.zeros((count, dof, dof))
        self._mass_source: list[object] = [None] * count
        # Per scope, the actuator state whose base pose ground_truths left in the pose rows.
        self._posed: dict[int, ActuatorState] = {}
        # Per scope, its scene's fields as the kernel reads them (refreshed when they change).
        self._field_plans: list[object] = [None] * count
        self._grids = TypedList()
        self._grids_loaded = False
        self._has_wall = np.zeros(count, dtype=np.bool_)
        self._has_sheath = np.zeros(count, dtype=np.bool_)
        self._origin = np.zeros((count, 3))
        self._inv_h = np.ones(count)
        self._wall = np.zeros((count, 3, 3))  # offset, entry, axis
        self._wall_min_depth = np.zeros(count)
        self._sheath = np.zeros((count, 2, 3))  # entry, axis
        self._sheath_size = np.zeros((count, 2))  # radius, end depth
        self._laws = np.zeros((count, 2, 5))
        self._field_of = np.zeros((count, 3), dtype=np.int64)
        self._entry_axis = np.zeros((count, 3))
        self._entry_rotation = np.zeros((count, 3, 3))
        # The compiled control step's per-scope inputs (actuators, increments, substep counts,
        # drive resistance, entry position; base rotations per substep).
        self._actuators = np.zeros((count, 3))
        self._increment = np.zeros((count, 3))
        self._counts = np.zeros(count, dtype=np.int64)
        self._resistance = np.zeros(count)
        self._entry_position = np.zeros((count, 3))
        self._rotations = np.zeros((count, 0, 3, 3))

    # ------------------------------------------------------------------ stepping
    def step(
        self,
        indices: Sequence[int],
        targets: Sequence[ActuatorState] | np.ndarray,
        duration_s: float,
    ) -> None:
        """Advance simulators ``indices`` by ``duration_s`` toward ``targets`` (one each: an
        :class:`ActuatorState`, or a row of a (len(indices), 3) array of insertion mm, roll rad,
        bend rad), as :meth:`ScopeSimulator.step` would one by one. A simulator whose substep
        this class does not compute (:func:`batchable`) steps on its own."""
        if len(indices) != len(targets):
            raise ValueError(f"{len(indices)} indices but {len(targets)} targets")
        goals = _target_rows(targets)
        for i in indices:  # their poses move: ground_truths reads them anew
            self._posed.pop(i, None)
        batch: list[int] = []
        picked: list[int] = []
        for k, i in enumerate(indices):
            if batchable(self.sims[i]):
                batch.append(i)
                picked.append(k)
            else:
                self.sims[i].step(ActuatorState(*goals[k].tolist()), duration_s)
        if not batch:
            return
        plans = self._begin_steps(batch, goals[picked], duration_s)
        self._refresh_fields(batch)
        h = plans[batch[0]].timestep_s
        substeps = plans[batch[0]].substeps
        if self.compiled:
            self._control_step(batch, plans, h, substeps)
            for i in batch:
                self.sims[i].finish_step(plans[i])
            return
        running = batch
        for _ in range(substeps):
            self._substep(running, plans, h)
            running = [i for i in running if self.sims[i].settled]
            if not running:
                break
        for i in batch:
            self.sims[i].finish_step(plans[i])

    def base_pose_rows(self, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """The tube base poses now of simulators ``indices``: positions (len, 3) mm and rotations
        (len, 3, 3), each :meth:`ScopeSimulator.base_pose`'s (those :meth:`ground_truths` read
        at the same actuator states, else each simulator's own)."""
        rows = np.asarray(indices, dtype=np.int64)
        if all(self._posed.get(i) is self.sims[i].actuators for i in indices):
            return self._position[rows], self._rotation[rows]
        poses = [self.sims[i].base_pose(self.sims[i].actuators) for i in indices]
        return np.stack([p for p, _ in poses]), np.stack([r for _, r in poses])

    def actuator_rows(self, indices: Sequence[int]) -> np.ndarray:
        """The actuator states now of simulators ``indices``, (len, 3): insertion mm, roll rad,
        bend rad."""
        out = np.empty((len(indices), 3))
        for row, i in enumerate(indices):
            a = self.sims[i].actuators
            out[row] = (a.insertion_mm, a.roll_rad, a.bend_rad)
        return out

    def _begin_steps(
        self, batch: list[int], targets: np.ndarray, duration_s: float
    ) -> dict[int, StepPlan]:
        """:meth:`ScopeSimulator.begin_step` of the simulators ``batch`` toward the rows of
        ``targets`` (len, 3), computed as arrays: the same clips, differences and quotients
        element by element, so the same goals and increments to the bit. The current actuators
        and increments are left in the compiled step's input rows."""
        config = self.sims[batch[0]].config
        h = config.physics_timestep_s
        n = max(1, round(duration_s / h))
        current = self.actuator_rows(batch)
        clamped = np.empty_like(targets)
        clamped[:, 0] = np.clip(targets[:, 0], *config.insertion_range_mm)
        clamped[:, 1] = np.clip(targets[:, 1], *config.roll_range_rad)
        clamped[:, 2] = np.clip(targets[:, 2], -config.max_bend_rad, config.max_bend_rad)
        limits = config.max_rates * (n * h)
        goals = current + np.clip(clamped - current, -limits, limits)
        increments = (goals - current) / n
        rows = np.asarray(batch, dtype=np.int64)
        self._actuators[rows] = current
        self._increment[rows] = increments
        return {
            i: StepPlan(ActuatorState(*goal), n, h, increment, self.sims[i]._snapshot())
            for i, goal, increment in zip(batch, goals.tolist(), increments, strict=True)
        }

    def _control_step(
        self, batch: list[int], plans: dict[int, StepPlan], h: float, substeps: int
    ) -> None:
        """All ``substeps`` substeps of the scopes ``batch`` with compiled dynamics in one
        compiled call (:func:`batched_control_step`), then each simulator's state after them,
        as its own substeps would leave it (a scope that faults or goes unsettled stops there,
        for :meth:`ScopeSimulator.finish_step` to redo). The actuator rows are
        :meth:`_begin_steps`'."""
        if self._rotations.shape[1] != substeps:
            self._rotations = np.zeros((len(self.sims), substeps, 3, 3))
        first = self.sims[batch[0]]
        for i in batch:
            sim = self.sims[i]
            self._q[i], self._qd[i] = sim.joint_state_now
            self._counts[i] = sim.substeps
            self._resistance[i] = sim._resistance_n
            self._entry_position[i] = sim.scene.entry_position_mm  # the scene's, not the plan's
            self._load_system(i)
        # The rolls the substeps reach, added one increment at a time as next_substep_state
        # does (a cumulative sum adds in that order), and their base rotations (the entry
        # rotation times rot_z of each roll: ScopeSimulator.base_rotation, whose stacked 3x3
        # products numpy computes matrix by matrix, the same bits for a batch).
        rows = np.asarray(batch, dtype=np.int64)
        rolls = np.empty((len(batch), substeps + 1))
        rolls[:, 0] = self._actuators[rows, 1]
        rolls[:, 1:] = self._increment[rows, 1][:, None]
        rolls = np.cumsum(rolls, axis=1)[:, 1:]
        self._rotations[rows] = np.matmul(self._entry_rotation[rows][:, None], rot_z(rolls))
        config = first.config
        q_next, qd_next, actuators, speed, resistance, torques, done, peak, fault, updated = (
            self.kernel(
                rows, substeps, first.mass_matrix_every,
                self._counts, h, self._q, self._qd, self._actuators, self._increment,
                self._resistance, config.max_insertion_force_n, self._rotations,
                self._entry_position, self._entry_axis, *self._geometry, SPECULATIVE_GAP_MM,
                config.tube_radius_mm, self._has_wall, self._grids, self._origin, self._inv_h,
                self._wall, self._wall_min_depth, self._has_sheath, self._sheath,
                self._sheath_size, self._laws, self._mass, self._system, self._damping,
                config.relaxation_time_s, config.drag_rate_per_s, *self._chain,
                self._bend_segments, LOCK_STIFFNESS_FACTOR, *self._model, MAX_JOINT_SPEED,
                *_step_limits(),
            )
        )  # fmt: skip
        reached = actuators.tolist()
        speeds = speed.tolist()
        drives = resistance.tolist()
        peaks = peak.tolist()
        for i in batch:
            sim, scope = self.sims[i], self.sims[i].scope
            if updated[i]:
                scope._mass = self._mass[i].copy()
                scope._system = self._system[i].copy()
                scope._damping = self._damping[i].copy()
                self._mass_source[i] = scope._mass
            sim.end_control_substeps(
                ActuatorState(*reached[i]), (q_next[i].copy(), qd_next[i].copy()),
                tuple(speeds[i]), drives[i], torques[i].copy(), int(done[i]), h, peaks[i],
                bool(fault[i]),
            )  # fmt: skip

    # ------------------------------------------------------------------ read-out
    def ground_truths(self, indices: Sequence[int]) -> dict[int, GroundTruth]:
        """The ground truth now of simulators ``indices``, as each one's
        :meth:`ScopeSimulator.ground_truth` gives it, bit for bit: the kinematics and the merged
        contacts of all of them in one compiled call
        (:func:`~fbg_env.sim.readout_kernels.batched_readout`). A simulator whose contacts that
        call does not compute (:func:`batchable`, or a contact state already held) reads its
        own."""
        batch = [i for i in indices if batchable(self.sims[i]) and self.sims[i]._contact is None]
        truths: dict[int, GroundTruth] = {}
        if batch:
            self._refresh_fields(batch)
            for i in batch:
                sim = self.sims[i]
                self._q[i], self._qd[i] = sim.joint_state_now
                self._speed[i] = sim._base_speed
                self._entry_position[i] = sim.scene.entry_position_mm
            # Each base pose as ScopeSimulator.base_pose computes it (element by element, and
            # numpy's 3x3 products matrix by matrix), for all scopes at once; each simulator
            # keeps its own (its env reads it next).
            rows = np.asarray(batch, dtype=np.int64)
            states = [self.sims[i].actuators for i in batch]
            insertion = np.array([[state.insertion_mm] for state in states])
            positions = self._entry_position[rows] + self._entry_axis[rows] * insertion
            rotations = np.matmul(
                self._entry_rotation[rows], rot_z(np.array([state.roll_rad for state in states]))
            )
            self._position[rows] = positions
            self._rotation[rows] = rotations
            # The records hold views of this call's arrays: frozen once here, not view by view.
            positions.setflags(write=False)
            rotations.setflags(write=False)
            poses = {
                i: self.sims[i].hold_base_pose(state, positions[k], rotations[k])
                for k, (i, state) in enumerate(zip(batch, states, strict=True))
            }
            self._posed.update(zip(batch, states, strict=True))
            first = self.sims[batch[0]]
            _, segment, along, arc, weight = self._geometry
            out = batched_readout(
                np.asarray(batch, dtype=np.int64), self._q, self._qd,
                *first.readout_arguments(), self._position, self._rotation, self._speed,
                segment, along, arc, weight, first.config.tube_radius_mm, self._has_wall,
                self._grids, self._origin, self._inv_h, self._wall, self._wall_min_depth,
                self._has_sheath, self._sheath, self._sheath_size, self._laws, self._field_of,
                first.contact_merge_gap_mm,
            )  # fmt: skip
            readouts, (values, index_rows, counts, contacts_finite) = out[:10], out[10:]
            # What each record derives from its rows, for all scopes at once (element by
            # element, and the quaternions by the same arithmetic compiled).
            curvature = readouts[5][rows]
            directions = np.arctan2(curvature[:, :, 1], curvature[:, :, 0])
            quaternions = matrices_to_quaternions(rotations)
            for array in (*readouts, directions, quaternions):
                array.setflags(write=False)
            for k, i in enumerate(batch):
                n = int(counts[i])
                names = self._field_plans[i].names
                contacts = contacts_from_rows(names, values[i, :n], index_rows[i, :n])
                readout = [array[i] for array in readouts]
                derived = (directions[k], quaternions[k], bool(contacts_finite[i]))
                truths[i] = self.sims[i].truth_of_readout(
                    readout, contacts, *poses[i], derived, frozen=True
                )
        for i in indices:
            if i not in truths:
                truths[i] = self.sims[i].ground_truth()
        return truths

    def _substep(self, running: list[int], plans: dict[int, StepPlan], h: float) -> None:
        """One substep of the scopes ``running`` with pybullet's dynamics: the compiled
        contact and solve for all, then each scope's pybullet step."""
        for i in running:
            sim = self.sims[i]
            state = sim.next_substep_state(plans[i].increment, h)
            position, rotation = sim.begin_substep(state)
            q, qd = sim.joint_state_now
            self._q[i] = q
            self._qd[i] = qd
            self._position[i] = position
            self._rotation[i] = rotation
            self._speed[i] = sim._base_speed
            self._bend[i] = state.bend_rad / self._bend_segments
            self._bias[i] = sim.client.bias_forces(sim.scope.name, q, qd)
            self._load_system(i)
        active = np.asarray(running, dtype=np.int64)
        arguments = (
            active, self._q, self._qd, *self._geometry, self._position, self._rotation,
            self._speed, h, SPECULATIVE_GAP_MM, self.sims[running[0]].config.tube_radius_mm,
            self._has_wall, self._grids, self._origin, self._inv_h, self._wall,
            self._wall_min_depth, self._has_sheath, self._sheath, self._sheath_size, self._laws,
            self._mass, self._system, self._damping, *self._chain, self._bend, self._bias,
            self._entry_axis, LOCK_STIFFNESS_FACTOR,
        )  # fmt: skip
        torques, resistance = self.kernel(*arguments)
        for i in running:
            sim = self.sims[i]
            sim.scope.set_torques(torques[i])
            sim.end_substep(h, float(resistance[i]))

    def _load_system(self, i: int) -> None:
        """Copy scope ``i``'s mass matrix and implicit system into the kernel's arrays when the
        scope has new ones (they change every ``mass_matrix_every`` substeps)."""
        scope = self.sims[i].scope
        if self._mass_source[i] is not scope._mass:
            self._mass[i] = scope._mass
            self._system[i] = scope._system
            self._damping[i] = scope._damping
            self._mass_source[i] = scope._mass

    def _refresh_fields(self, batch: list[int]) -> None:
        """Load each scope's wall and sheath into the kernel's arrays when they changed (an
        anatomy is selected at reset)."""
        changed = False
        for i in batch:
            sim = self.sims[i]
            plan = sim.contact_model._plan(sim.scene.contact_fields())
            if plan is self._field_plans[i]:
                continue
            changed = True
            self._field_plans[i] = plan
            wall, sheath = plan.kernel_wall, plan.kernel_sheath
            self._has_wall[i] = plan.wall is not None
            self._has_sheath[i] = plan.sheath is not None
            self._origin[i] = wall.grid.origin_mm
            self._inv_h[i] = 1.0 / wall.grid.spacing_mm
            self._wall[i] = (wall.offset_mm, wall.entry_mm, wall.axis)
            self._wall_min_depth[i] = wall.min_depth_mm
            self._sheath[i] = (sheath.entry_mm, sheath.axis)
            self._sheath_size[i] = (sheath.radius_mm, sheath.end_depth_mm)
            self._laws[i] = plan.kernel_laws
            self._field_of[i] = plan.field_of
            self._entry_axis[i] = sim.scene.entry_rotation[:, 2]
            self._entry_rotation[i] = sim.scene.entry_rotation
        if changed or not self._grids_loaded:
            grids = TypedList()
            for plan in self._field_plans:
                grid = plan.kernel_wall.grid if plan is not None else None
                grids.append(grid.values if grid is not None else _EMPTY_GRID)
            self._grids = grids
            self._grids_loaded = True  # (a typed list's len() costs a compiled call)


_EMPTY_GRID = np.zeros((2, 2, 2), dtype=np.float32)


def _target_rows(targets: Sequence[ActuatorState] | np.ndarray) -> np.ndarray:
    """Actuator targets as a float64 (len, 3) array (insertion mm, roll rad, bend rad)."""
    if isinstance(targets, np.ndarray):
        rows = np.asarray(targets, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(f"targets must have shape (len(indices), 3), got {rows.shape}")
        return rows
    rows = np.empty((len(targets), 3))
    for k, target in enumerate(targets):
        if not isinstance(target, ActuatorState):
            raise TypeError(f"targets must be ActuatorStates, got {type(target).__name__}")
        rows[k] = (target.insertion_mm, target.roll_rad, target.bend_rad)
    return rows


def _step_limits() -> tuple[float, float, float]:
    """The simulator's fault joint speed (rad/s), fault joint angle (rad) and refine joint speed
    (rad/s), read when used (a test may lower the refine threshold to force redos)."""
    m = simulator_module
    return m._FAULT_JOINT_SPEED, m._FAULT_JOINT_ANGLE, m._REFINE_JOINT_SPEED


@numba.njit(cache=True)
def batched_substep_torques(
    active: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    offsets: np.ndarray,
    segment_all: np.ndarray,
    along_all: np.ndarray,
    arc_all: np.ndarray,
    weight_all: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    base_speed: np.ndarray,
    h: float,
    gap: float,
    radius: float,
    has_wall: np.ndarray,
    grids,
    origin: np.ndarray,
    inv_h: np.ndarray,
    wall: np.ndarray,
    wall_min_depth: np.ndarray,
    has_sheath: np.ndarray,
    sheath: np.ndarray,
    sheath_size: np.ndarray,
    laws: np.ndarray,
    mass: np.ndarray,
    system: np.ndarray,
    damping: np.ndarray,
    stiffness: np.ndarray,
    angle_limit: np.ndarray,
    bend_joints: np.ndarray,
    push_limit: np.ndarray,
    bend_per_joint: np.ndarray,
    bias: np.ndarray,
    entry_axis: np.ndarray,
    lock_factor: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One substep's joint torques (B, 2N) mN*mm and axial resistances (B,) N of the scopes
    ``active`` (rows of the (B, ...) arrays): per scope, the SDF contact with look-ahead
    (``wall_and_sheath_contact``), its resistance along the entry axis, the tendon's
    push-limited rest angles (``ScopeChain.effective_rest_angles``) and the implicit solve
    (``implicit_torques``), as :meth:`ScopeSimulator._substep` computes them. ``wall`` rows are
    (offset, entry, axis) of each scope's wall, ``sheath`` rows (entry, axis), ``sheath_size``
    (radius mm, end depth mm); ``base_speed`` (insertion mm/s, roll rad/s)."""
    count, dof = q.shape
    torques = np.zeros((count, dof))
    resistance = np.zeros(count)
    for k in range(active.shape[0]):
        b = active[k]
        torques[b], resistance[b] = substep_torques(
            q[b], qd[b], offsets, segment_all, along_all, arc_all, weight_all,
            base_position[b], base_rotation[b], base_speed[b, 0], base_speed[b, 1], h, gap,
            radius, has_wall[b], grids[b], origin[b], inv_h[b], wall[b, 0], wall[b, 1],
            wall[b, 2], wall_min_depth[b], has_sheath[b], sheath[b, 0], sheath[b, 1],
            sheath_size[b, 0], sheath_size[b, 1], laws[b], mass[b], system[b], damping[b],
            stiffness, angle_limit, bend_joints, push_limit, bend_per_joint[b], bias[b],
            entry_axis[b], lock_factor,
        )  # fmt: skip
    return torques, resistance


@numba.njit(cache=True)
def batched_control_step(
    active: np.ndarray,
    substeps: int,
    mass_every: int,
    counts: np.ndarray,
    h: float,
    q: np.ndarray,
    qd: np.ndarray,
    actuators: np.ndarray,
    increment: np.ndarray,
    resistance: np.ndarray,
    max_insertion_force: float,
    rotations: np.ndarray,
    entry_position: np.ndarray,
    entry_axis: np.ndarray,
    offsets: np.ndarray,
    segment_all: np.ndarray,
    along_all: np.ndarray,
    arc_all: np.ndarray,
    weight_all: np.ndarray,
    gap: float,
    radius: float,
    has_wall: np.ndarray,
    grids,
    origin: np.ndarray,
    inv_h: np.ndarray,
    wall: np.ndarray,
    wall_min_depth: np.ndarray,
    has_sheath: np.ndarray,
    sheath: np.ndarray,
    sheath_size: np.ndarray,
    laws: np.ndarray,
    mass: np.ndarray,
    system: np.ndarray,
    damping: np.ndarray,
    relaxation_time_s: float,
    drag: float,
    stiffness: np.ndarray,
    angle_limit: np.ndarray,
    bend_joints: np.ndarray,
    push_limit: np.ndarray,
    bend_segments: int,
    lock_factor: float,
    axis: np.ndarray,
    joint_position: np.ndarray,
    link_mass: np.ndarray,
    link_inertia: np.ndarray,
    link_com: np.ndarray,
    max_speed: float,
    fault_speed: float,
    fault_angle: float,
    refine_speed: float,
) -> tuple:
    """A whole control step of ``substeps`` substeps of ``h`` (s) for each scope of ``active``
    with compiled dynamics, as :meth:`ScopeSimulator.step` runs them one by one: per substep the
    actuators move by ``increment`` (insertion mm, roll rad, bend rad; the insertion held while
    the drive's ``resistance`` (N) exceeds ``max_insertion_force``), the mass matrix and the
    implicit system (``scope.implicit_system``: ``relaxation_time_s`` s, ``drag`` 1/s) are
    refreshed every ``mass_every`` substeps (``counts``: substeps so far; ``mass``, ``system``,
    ``damping`` updated in place), then the bias torques, the substep's
    torques (``substep_torques``) and the step of the joints (``euler_step``). The base pose of
    substep k is ``entry_position + entry_axis * insertion`` and ``rotations[b, k]``. A scope
    stops after a substep that faults (joint speed >= ``fault_speed`` rad/s or angle >=
    ``fault_angle`` rad, or not finite) or goes unsettled (speed > ``refine_speed``).

    Returns per scope (rows of ``active``; others zero): q, qd (B, 2N) after; actuators (B, 3)
    reached; base speed (B, 2) (mm/s, rad/s) and drive resistance (B,) N of the last substep;
    its torques (B, 2N) mN*mm; substeps done (B,); the largest joint speed (B,) rad/s after
    the last one; fault (B,); whether the mass matrix was refreshed (B,).
    """
    count, dof = q.shape
    q_out = np.zeros((count, dof))
    qd_out = np.zeros((count, dof))
    reached = np.zeros((count, 3))
    speed = np.zeros((count, 2))
    drive = np.zeros(count)
    torques = np.zeros((count, dof))
    done = np.zeros(count, dtype=np.int64)
    peak = np.zeros(count)
    fault = np.zeros(count, dtype=np.bool_)
    updated = np.zeros(count, dtype=np.bool_)
    for k in range(active.shape[0]):
        b = active[k]
        qb = q[b].copy()
        qdb = qd[b].copy()
        insertion, roll, bend = actuators[b, 0], actuators[b, 1], actuators[b, 2]
        res = resistance[b]
        for s in range(substeps):
            step_in = increment[b, 0]
            if step_in > 0 and res > max_insertion_force:
                step_in = 0.0  # the insertion drive slips against the wall
            speed[b, 0] = step_in / h
            speed[b, 1] = increment[b, 1] / h
            insertion = insertion + step_in
            roll = roll + increment[b, 1]
            bend = bend + increment[b, 2]
            # The link frames at qb, once for the substep's mass matrix (the step's, and the
            # implicit system's when it is refreshed: the same q) and its bias torques.
            p, z, c, inertia_world = link_frames(qb, axis, joint_position, link_inertia, link_com)
            matrix = mass_matrix_of_frames(p, z, c, inertia_world, link_mass)
            if (counts[b] + s) % mass_every == 0:
                # ScopeChain.update_mass_matrix with compiled dynamics, into the rows.
                damping_b, system_b = implicit_system(matrix, stiffness, relaxation_time_s, drag, h)
                mass[b] = matrix
                damping[b] = damping_b
                system[b] = system_b
                updated[b] = True
            position = entry_position[b] + entry_axis[b] * insertion
            bias = bias_torques_of_frames(qdb, p, z, c, inertia_world, link_mass)
            torque, res = substep_torques(
                qb, qdb, offsets, segment_all, along_all, arc_all, weight_all, position,
                rotations[b, s], speed[b, 0], speed[b, 1], h, gap, radius, has_wall[b], grids[b],
                origin[b], inv_h[b], wall[b, 0], wall[b, 1], wall[b, 2], wall_min_depth[b],
                has_sheath[b], sheath[b, 0], sheath[b, 1], sheath_size[b, 0], sheath_size[b, 1],
                laws[b], mass[b], system[b], damping[b], stiffness, angle_limit, bend_joints,
                push_limit, bend / bend_segments, bias, entry_axis[b], lock_factor,
            )  # fmt: skip
            qb, qdb = euler_step_with_matrix(qb, qdb, torque, bias, matrix, h, max_speed)
            torques[b] = torque
            done[b] = s + 1
            fastest = abs_max(qdb)
            peak[b] = fastest
            if not (fastest < fault_speed and abs_max(qb) < fault_angle):
                fault[b] = True
            if fault[b] or fastest > refine_speed:
                break
        q_out[b] = qb
        qd_out[b] = qdb
        reached[b, 0], reached[b, 1], reached[b, 2] = insertion, roll, bend
        drive[b] = res
    return q_out, qd_out, reached, speed, drive, torques, done, peak, fault, updated
