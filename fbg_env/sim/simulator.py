"""The ureteroscope simulator: a scope chain in a scene, actuated, stepped, and read out.

This is the physics without Gym: tests, data generation and the environment all drive it through
:meth:`ScopeSimulator.step` and read :meth:`ScopeSimulator.ground_truth`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbg_env.sim.chain_kinematics import ChainKinematics
from fbg_env.sim.contact_state import ContactState, contacts_from_rows
from fbg_env.sim.ground_truth import Contact, GroundTruth, contacts_are_finite
from fbg_env.sim.mesh_contact import MeshContact
from fbg_env.sim.physics_client import PhysicsClient
from fbg_env.sim.readout_kernels import scope_readout
from fbg_env.sim.scenes import ProbeScene, Scene
from fbg_env.sim.scope import DYNAMICS, LOCK_STIFFNESS_FACTOR, ScopeChain, abs_max
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.sdf_contact import SPECULATIVE_GAP_MM, SdfContact
from fbg_env.sim.substep_kernel import substep_torques
from fbg_env.utils.rotations import matrix_to_quaternion, rot_z

#: Contact models: tissue from signed distance fields (default) or pybullet's mesh contact.
CONTACT_MODELS = ("sdf", "mesh")

#: Largest joint speed (rad/s) and angle (rad) a healthy chain ever reaches; beyond is a blow-up.
_FAULT_JOINT_SPEED = 1e3
_FAULT_JOINT_ANGLE = 1.5
#: Joint speed (rad/s) that triggers a refined redo of the control step: rate-limited actuation
#: moves a joint at ~0.2 rad/s and contact transients at a few rad/s.
_REFINE_JOINT_SPEED = 15.0
#: How many times shorter the substeps of a refined redo are.
REFINE = 4


@dataclass(frozen=True)
class ActuatorState:
    """Scope actuation: insertion (mm), roll about the entry axis (rad), tendon bend (rad)."""

    insertion_mm: float = 0.0
    roll_rad: float = 0.0
    bend_rad: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.insertion_mm, self.roll_rad, self.bend_rad])

    @classmethod
    def from_array(cls, values: np.ndarray) -> ActuatorState:
        v = np.asarray(values, dtype=np.float64)
        return cls(float(v[0]), float(v[1]), float(v[2]))


def clip_scalar(value: float, low: float, high: float) -> float:
    """``float(np.clip(value, low, high))`` of one number, to the bit, without numpy's
    overhead: NaN stays NaN, and a tie (e.g. -0.0 against a bound 0.0) keeps the value."""
    if value != value:
        return float(value)
    value = value if value >= low else low
    return float(value if value <= high else high)


def default_node_arcs(config: ScopeConfig, num_nodes: int = 40) -> np.ndarray:
    """Node arc positions (mm) of the default fiber layout (3.3 mm fiber spacing on the helix)."""
    from fbg_env.sensing.fiber_layout import FiberLayout

    layout = FiberLayout(num_samples=num_nodes, tube_length_mm=config.tube_length_mm)
    return np.asarray(layout.axial_positions_mm)


@dataclass(frozen=True)
class StepPlan:
    """One control step's plan (:meth:`ScopeSimulator.begin_step`): the rate-limited goal, the
    number of substeps of ``timestep_s`` (s), the per-substep actuator ``increment`` (mm, rad,
    rad) and the snapshot a refined redo restarts from."""

    goal: ActuatorState
    substeps: int
    timestep_s: float
    increment: np.ndarray
    snapshot: tuple


class ScopeSimulator:
    """A :class:`ScopeChain` in a :class:`Scene`, with rate-limited actuation.

    Args:
        config: the scope's :class:`ScopeConfig`.
        scene: what surrounds the scope (default: free space).
        node_arc_mm: arc positions of the sensing nodes where ground truth is sampled, mm
            (default: the default fiber layout's 40 nodes).
        gui: open the pybullet GUI instead of a headless client.
        mass_matrix_every: substeps between mass-matrix updates.
        contact: ``"sdf"`` (tissue contact from the scene's signed distance fields,
            :mod:`fbg_env.sim.sdf_contact`) or ``"mesh"`` (pybullet's contact with the wall meshes,
            the first version's, kept as a reference: use 10 ms substeps with it).
        dynamics: ``"pybullet"`` (pybullet's ``stepSimulation`` integrates the chain, the
            default) or ``"compiled"`` (the same step computed by
            :mod:`fbg_env.sim.chain_dynamics`, equal to pybullet's to rounding and about twice
            as fast in a batch; pybullet's joints are then set only to draw). The mesh contact
            needs pybullet's.
    """

    def __init__(
        self,
        config: ScopeConfig | None = None,
        scene: Scene | None = None,
        node_arc_mm: np.ndarray | None = None,
        gui: bool = False,
        mass_matrix_every: int = 4,
        contact: str = "sdf",
        dynamics: str = "pybullet",
    ) -> None:
        if contact not in CONTACT_MODELS:
            raise ValueError(f"contact must be one of {CONTACT_MODELS}, got {contact!r}")
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        if contact == "mesh" and dynamics != "pybullet":
            raise ValueError("contact='mesh' needs dynamics='pybullet' (bullet applies its forces)")
        self.dynamics = dynamics
        if config is not None and not isinstance(config, ScopeConfig):
            raise ValueError(f"config: expected a ScopeConfig, got {type(config).__name__}")
        if scene is not None and not isinstance(scene, Scene):
            raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
        self.config = config if config is not None else ScopeConfig()
        self.scene = scene if scene is not None else Scene()
        if mass_matrix_every < 1:
            raise ValueError(f"mass_matrix_every must be >= 1, got {mass_matrix_every}")
        self.mass_matrix_every = int(mass_matrix_every)
        arcs = default_node_arcs(self.config) if node_arc_mm is None else node_arc_mm
        # A copy, read-only (every ground-truth record holds it): the caller's array is untouched.
        self.node_arc_mm = np.array(arcs, dtype=np.float64)
        if (
            self.node_arc_mm.ndim != 1
            or np.any(self.node_arc_mm < 0)
            or np.any(self.node_arc_mm > self.config.tube_length_mm)
        ):
            raise ValueError(
                f"node_arc_mm must be a 1-D array within [0, {self.config.tube_length_mm}] mm"
            )
        self.node_arc_mm.setflags(write=False)
        # The records' axial strain (the chain's centreline does not stretch), shared read-only.
        self._zero_node_axial = np.zeros(len(self.node_arc_mm))
        self._zero_node_axial.setflags(write=False)
        self.kinematics = ChainKinematics(self.config)
        # Node values are averages over each node's cell (halfway to its neighbours, the first
        # from the base, the last to the tip): integrating them cell by cell keeps the tube's
        # total turning exact (see estimators.shape_integration).
        middles = 0.5 * (self.node_arc_mm[1:] + self.node_arc_mm[:-1])
        self._node_cells = (
            np.concatenate([[0.0], middles]),
            np.concatenate([middles, [self.config.tube_length_mm]]),
        )
        self._node_average = self._cell_average_matrix()
        point_arcs = np.append(self.node_arc_mm, self.config.tube_length_mm)
        self._point_layout = (*self.kinematics.locate(point_arcs), point_arcs)
        self._pose_cache: tuple | None = None
        self._base_quat: tuple | None = None
        self.client = PhysicsClient(self.config.physics_timestep_s, gui=gui)
        mesh = contact == "mesh"
        self.scope = ScopeChain(self.client, self.config, collide=mesh, dynamics=dynamics)
        # With compiled dynamics pybullet's joints lag behind until something draws.
        self._engine_joints_stale = False
        compliance = (self.config.contact_stiffness_n_m, self.config.contact_damping_ns_m)
        self.scene.build(self.client, mesh_contact=compliance if mesh else None)
        self.contact_model: SdfContact | MeshContact = (
            MeshContact(self.config, self.client, self.scope.name)
            if mesh
            else SdfContact(self.config)
        )
        # With the SDF contact pybullet needs the base pose only to draw (the chain is fixed-base
        # and weightless in the engine, its dynamics do not depend on where the base is), so
        # the pose is handed over lazily (sync_engine_pose); the mesh contact and the GUI need it
        # at every substep.
        self._engine_pose_lazy = not (mesh or gui)
        self._engine_pose: ActuatorState | None = None
        self.actuators = self.clamp(ActuatorState(insertion_mm=self.config.insertion_range_mm[0]))
        self.sync_engine_pose()
        self._initial_state = self.client.save_state()
        self.time_s = 0.0
        self.substeps = 0
        self.physics_fault = False
        self._max_joint_speed = 0.0
        self._state = self.scope.joint_state()
        self._base_speed = (0.0, 0.0)
        self._contact: ContactState | None = None
        self._resistance_n = 0.0
        #: Control steps that had to be redone with refined substeps (a robustness statistic).
        self.refined_steps = 0
        #: A constant world-frame load (N) applied at the tube tip every substep (tests, probes).
        self.tip_load_n = np.zeros(3)
        # The fused substep's fixed arguments, for the contact plan they were made from.
        self._fused: tuple | None = None

    def _cell_average_matrix(self) -> np.ndarray:
        """(M, N) map from the pieces' strains to the nodes' cell means: the profile is linear
        in the piece values, so averaging each piece's indicator profile gives the columns."""
        n = self.kinematics.num_joints
        columns = []
        for j in range(n):
            unit = np.zeros((n, 3))
            unit[j] = 1.0
            curvature, _, _ = self.kinematics.profile_of(unit).average(*self._node_cells)
            columns.append(curvature[:, 0])
        return np.column_stack(columns)

    # ------------------------------------------------------------------ actuation
    def clamp(self, state: ActuatorState) -> ActuatorState:
        """``state`` clipped to the insertion, roll and bend ranges."""
        c = self.config
        return ActuatorState(
            clip_scalar(state.insertion_mm, *c.insertion_range_mm),
            clip_scalar(state.roll_rad, *c.roll_range_rad),
            clip_scalar(state.bend_rad, -c.max_bend_rad, c.max_bend_rad),
        )

    def rate_limit(self, target: ActuatorState, duration_s: float) -> ActuatorState:
        """The state reachable from the current one toward ``target`` within ``duration_s``."""
        c = self.config
        limits = c.max_rates * duration_s
        current = self.actuators.as_array()
        delta = np.clip(self.clamp(target).as_array() - current, -limits, limits)
        return ActuatorState.from_array(current + delta)

    def base_pose(self, state: ActuatorState) -> tuple[np.ndarray, np.ndarray]:
        """Tube base position (mm) and rotation matrix in the world for ``state`` (exact)."""
        key = self._pose_key(state)
        if self._pose_cache is not None and self._pose_cache[0] == key:
            return self._pose_cache[1]
        return self.hold_base_pose(state, *self._base_pose(state), key)

    def _pose_key(self, state: ActuatorState) -> tuple:
        return (state, self.scene.entry_position_mm.tobytes(), self.scene.entry_rotation.tobytes())

    def hold_base_pose(
        self,
        state: ActuatorState,
        position: np.ndarray,
        rotation: np.ndarray,
        key: tuple | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Keep ``position`` (3,) mm and ``rotation`` (3, 3) as :meth:`base_pose` of ``state``
        (frozen in place; a batched caller that computed them as :meth:`base_pose` does,
        :meth:`BatchedPhysics.ground_truths <fbg_env.sim.batched.BatchedPhysics.ground_truths>`)
        and return them."""
        key = self._pose_key(state) if key is None else key
        pose = (position, rotation)
        for array in pose:
            array.setflags(write=False)
        self._pose_cache = (key, pose)
        return pose

    def _base_pose(self, state: ActuatorState) -> tuple[np.ndarray, np.ndarray]:
        rotation = self.base_rotation(state.roll_rad)
        position = (
            self.scene.entry_position_mm + self.scene.entry_rotation[:, 2] * state.insertion_mm
        )
        return position, rotation

    def base_rotation(self, roll_rad: float | np.ndarray) -> np.ndarray:
        """Rotation matrix (3, 3) of the tube base in the world at roll ``roll_rad`` (rad), or
        (..., 3, 3) for an array of rolls (each slice the same bits as for its roll alone)."""
        return self.scene.entry_rotation @ rot_z(roll_rad)

    def _place_base(self, state: ActuatorState) -> None:
        if self._engine_pose_lazy:
            self._engine_pose = None  # handed to pybullet when it is next drawn
        else:
            self._set_engine_pose(state)

    def _set_engine_pose(self, state: ActuatorState) -> None:
        position, rotation = self.base_pose(state)
        self.scope.set_base_pose(position, matrix_to_quaternion(rotation))
        self._engine_pose = state

    def sync_engine_pose(self) -> None:
        """Place pybullet's copy of the tube base at the current actuator state, and its joints
        at the current joint state with compiled dynamics (done lazily with the SDF contact:
        call before reading link poses from pybullet, e.g. to render)."""
        if self._engine_pose != self.actuators:
            self._set_engine_pose(self.actuators)
        if self._engine_joints_stale:
            self.scope.sync_engine_joints(*self._state)
            self._engine_joints_stale = False

    # ------------------------------------------------------------------ lifecycle
    def reset(self, actuators: ActuatorState | None = None, relaxed: bool = True) -> None:
        """Restore the initial world; optionally start from ``actuators``.

        With ``relaxed`` the chain starts in the free-space rest shape of the tendon bend (no
        transient); use it only where that shape does not intersect obstacles.
        """
        self.client.restore_state(self._initial_state)
        self._engine_joints_stale = False
        self.scene.reset()
        self.time_s = 0.0
        self.substeps = 0
        self.physics_fault = False
        self._max_joint_speed = 0.0
        self._base_speed = (0.0, 0.0)
        self._resistance_n = 0.0
        state = self.clamp(
            actuators
            if actuators is not None
            else ActuatorState(insertion_mm=self.config.insertion_range_mm[0])
        )
        self.actuators = state
        self._place_base(state)
        if relaxed:
            rest = self.scope.rest_angles(state.bend_rad)
            self.client.reset_joints(self.scope.name, self.scope.joints, rest, np.zeros_like(rest))
        # restoreState keeps pybullet's contact points (and forces) of the last step before the
        # restore; recompute them so nothing of the previous episode leaks into this one.
        self.client.refresh_contacts()
        self._state = self.scope.joint_state()
        self._contact = None

    def step(self, target: ActuatorState, duration_s: float) -> ActuatorState:
        """Advance ``duration_s`` (rounded to whole substeps) moving the actuators toward
        ``target`` at their rate limits, linearly within the interval. Returns the state reached.
        """
        plan = self.begin_step(target, duration_s)
        self._run_substeps(plan.goal, plan.substeps, plan.timestep_s)
        self.finish_step(plan)
        return self.actuators

    def begin_step(self, target: ActuatorState, duration_s: float) -> StepPlan:
        """The first part of :meth:`step`: the goal, substeps and a snapshot to redo from (the
        batched driver, :mod:`fbg_env.sim.batched`, runs the substeps of many simulators
        between this and :meth:`finish_step`)."""
        h = self.config.physics_timestep_s
        n = max(1, round(duration_s / h))
        goal = self.rate_limit(target, n * h)
        increment = (goal.as_array() - self.actuators.as_array()) / n
        return StepPlan(goal, n, h, increment, self._snapshot())

    def finish_step(self, plan: StepPlan) -> None:
        """The last part of :meth:`step`: if the substeps faulted or went unsettled, redo the
        control step from the plan's snapshot with :data:`REFINE` times shorter substeps."""
        if self.physics_fault or self._unsettled():
            # A contact-rich moment the default substep cannot resolve: redo this control step
            # with substeps REFINE times shorter (stable where the default is not).
            h = plan.timestep_s
            self._restore(plan.snapshot)
            self._set_timestep(h / REFINE)
            # The redo covers the whole control step; only a fault stops it.
            self._run_substeps(plan.goal, plan.substeps * REFINE, h / REFINE, stop_unsettled=False)
            self._set_timestep(h)
            self.refined_steps += 1

    def _run_substeps(
        self, goal: ActuatorState, n: int, h: float, stop_unsettled: bool = True
    ) -> None:
        start = self.actuators.as_array()
        increment = (goal.as_array() - start) / n
        for _ in range(n):
            self._substep(self.next_substep_state(increment, h), h)
            if self.physics_fault or (stop_unsettled and self._unsettled()):
                return

    def next_substep_state(self, increment: np.ndarray, h: float) -> ActuatorState:
        """The actuator state one substep of ``h`` (s) on, moving by ``increment`` (insertion mm,
        roll rad, bend rad) unless the insertion drive slips against the wall; sets the base
        speed the contact reads."""
        insertion, roll, bend = increment.tolist()  # float64 arithmetic either way
        if insertion > 0 and self._resistance_n > self.config.max_insertion_force_n:
            insertion = 0.0  # the insertion drive slips against the wall
        self._base_speed = (insertion / h, roll / h)
        now = self.actuators
        return ActuatorState(now.insertion_mm + insertion, now.roll_rad + roll, now.bend_rad + bend)

    @property
    def settled(self) -> bool:
        """No fault and no joint speed that calls for a refined redo (see :meth:`step`)."""
        return not (self.physics_fault or self._unsettled())

    def _unsettled(self) -> bool:
        """Joint speeds no rate-limited actuation produces: the start of a numerical blow-up."""
        return self._max_joint_speed > _REFINE_JOINT_SPEED

    def _set_timestep(self, h: float) -> None:
        self.client.set_timestep(h)
        self.scope.set_timestep(h, self._state[0])

    def _snapshot(self) -> tuple:
        return (
            self._state,
            self.scene.snapshot(),
            self.actuators,
            self.time_s,
            self.substeps,
            self._base_speed,
            self._resistance_n,
        )

    def _restore(self, snapshot: tuple) -> None:
        scope, scene, actuators, time_s, substeps, self._base_speed, self._resistance_n = snapshot
        self.scope.restore(scope)
        self._engine_joints_stale = False
        self.scene.restore(self.client, scene)
        self.actuators, self.time_s, self.substeps = actuators, time_s, substeps
        self._place_base(actuators)
        self.client.refresh_contacts()
        self.physics_fault = False
        self._max_joint_speed = 0.0
        self._state = scope
        self._contact = None

    def contact_state(self) -> ContactState:
        """The tube's contact now (evaluated once per state and cached; a read-out, without
        the solve's stiffness and damping matrices)."""
        if self._contact is None:
            q, qd = self._state
            position, rotation = self.base_pose(self.actuators)
            self._contact = self.contact_model.evaluate(
                self.scene.contact_fields(),
                q,
                qd,
                position,
                rotation,
                self._base_speed,
                matrices=False,
            )
        return self._contact

    def axial_resistance_n(self) -> float:
        """Force (N) with which the contacts push the tube back along the entry axis now."""
        return self.contact_state().axial_resistance_n(self.scene.entry_rotation[:, 2])

    def settle(self, duration_s: float) -> None:
        """Hold the actuators for ``duration_s`` (let the chain and probe reach equilibrium)."""
        self.step(self.actuators, duration_s)

    def _substep(self, state: ActuatorState, h: float) -> None:
        position, rotation = self.begin_substep(state)
        q, qd = self._state
        fields = self.scene.contact_fields()
        fused = self._fused_arguments(fields, h)
        if fused is not None:
            # Contact, resistance, rest angles and solve in one compiled call (the same
            # compiled functions as the separate calls below, so the same to the last bit).
            scope = self.scope
            geometry, contact, chain = fused
            torque, self._resistance_n = substep_torques(
                q, qd, *geometry, position, rotation, float(self._base_speed[0]),
                float(self._base_speed[1]), h, *contact, scope._mass, scope._system,
                scope._damping, *chain, state.bend_rad / self.config.num_bending_segments,
                scope.bias_torques(q, qd), self.scene.entry_rotation[:, 2],
                LOCK_STIFFNESS_FACTOR,
            )  # fmt: skip
            scope.set_torques(torque)
            self.end_substep(h)
            return
        contact = self.contact_model.evaluate(
            fields, q, qd, position, rotation, self._base_speed, h
        )
        # The insertion drive reads the resistance of the contact it pushes against (the next
        # substep's decision, as a slipping friction drive would).
        self._resistance_n = contact.axial_resistance_n(self.scene.entry_rotation[:, 2])
        self.scene.before_substep(self.client, h, contact)
        load = self._tip_load_torque(q) if self.has_tip_load else None
        self.scope.apply_torques(q, qd, state.bend_rad, contact, load)
        self.end_substep(h)

    def _fused_arguments(self, fields: tuple, h: float) -> tuple | None:
        """The fixed arguments of :func:`~fbg_env.sim.substep_kernel.substep_torques` for
        ``fields`` (geometry, contact fields, chain), or None where the substep is not what it
        computes: the SDF contact of at most one gridded wall and one sheath (no point field),
        a scene without actuated bodies, no tip load, the chain's solve at substep ``h``."""
        model = self.contact_model
        if (
            not isinstance(model, SdfContact)
            or type(self.scene).before_substep is not Scene.before_substep
            or self.has_tip_load
            or self.scope.timestep_s != h
        ):
            return None
        plan = model._plan(fields)
        if self._fused is not None and self._fused[0] is plan:
            return self._fused[1]
        arguments = None
        if plan.compiled and not plan.points:
            wall, sheath, scope = plan.kernel_wall, plan.kernel_sheath, self.scope
            grid = wall.grid
            arguments = (
                (
                    model.kinematics.joint_offsets_mm, model._segment, model._along,
                    model.element_arc_mm, model.element_weight_mm,
                ),
                (
                    SPECULATIVE_GAP_MM, self.config.tube_radius_mm, plan.wall is not None,
                    grid.values, grid.origin_mm, 1.0 / grid.spacing_mm, wall.offset_mm,
                    wall.entry_mm, wall.axis, wall.min_depth_mm, plan.sheath is not None,
                    sheath.entry_mm, sheath.axis, sheath.radius_mm, sheath.end_depth_mm,
                    plan.kernel_laws,
                ),
                (scope.stiffness, scope._angle_limit, scope._bend_joints, scope._push_limit_rad),
            )  # fmt: skip
        self._fused = (plan, arguments)
        return arguments

    def begin_substep(self, state: ActuatorState) -> tuple[np.ndarray, np.ndarray]:
        """Move the actuators to ``state`` for the coming substep (and refresh the mass matrix
        when due); returns the base position (mm) and rotation the substep's contact uses."""
        self.actuators = state
        self._place_base(state)
        if self.substeps % self.mass_matrix_every == 0:
            self.scope.update_mass_matrix(self._state[0])
        # The base moved: contact at the start of this substep, looking one substep ahead.
        return self.base_pose(state)

    def end_substep(
        self,
        h: float,
        resistance_n: float | None = None,
        state: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Step the chain once with the torques set (``h`` s: pybullet's step and its new joint
        state, or the compiled step) and flag a physics fault. ``resistance_n`` (N) and, with
        compiled dynamics, ``state`` (the joint state after the substep), when given, were
        computed by a batched caller."""
        if resistance_n is not None:
            self._resistance_n = resistance_n
        if state is not None and self.dynamics != "compiled":
            raise ValueError("end_substep: a state is only taken with compiled dynamics")
        advanced = state if state is not None else self.scope.advance(*self._state, h)
        if advanced is None:
            self.client.step()
            self._state = self.scope.joint_state()
        else:
            self._state = advanced
            self._engine_joints_stale = True
            if not self._engine_pose_lazy:  # the GUI draws every substep
                self.sync_engine_pose()
        self.end_substep_state(h)

    def end_control_substeps(
        self,
        actuators: ActuatorState,
        state: tuple[np.ndarray, np.ndarray],
        base_speed: tuple[float, float],
        resistance_n: float,
        torque: np.ndarray,
        substeps: int,
        h: float,
        max_joint_speed: float,
        fault: bool,
    ) -> None:
        """Take the state ``substeps`` compiled substeps of ``h`` (s) left (the batched control
        step, :func:`~fbg_env.sim.batched.batched_control_step`): the ``actuators`` and joint
        ``state`` reached, the last substep's base speed (mm/s, rad/s), drive resistance (N)
        and torques (mN*mm), its largest joint speed (rad/s) and whether it faulted: what
        :meth:`_substep` and :meth:`end_substep` would have left, substep by substep."""
        if self.dynamics != "compiled":
            raise ValueError("end_control_substeps: only with compiled dynamics")
        self.actuators = actuators
        self._place_base(actuators)
        self._base_speed = base_speed
        self._resistance_n = resistance_n
        self.scope.set_torques(torque)
        self._state = state
        self._engine_joints_stale = True
        self.substeps += substeps
        for _ in range(substeps):  # the same sum as substep by substep
            self.time_s += h
        self._contact = None
        self._max_joint_speed = max_joint_speed
        if fault:
            self.physics_fault = True

    def end_substep_state(self, h: float) -> None:
        """The bookkeeping after a substep of ``h`` (s) reached the joint state now held: time,
        the cached contact, the physics-fault check."""
        self.substeps += 1
        self.time_s += h
        q, qd = self._state
        self._contact = None
        self._max_joint_speed = abs_max(qd)
        # NaN and inf fail these comparisons too (the max of an array with a NaN is NaN).
        if not (self._max_joint_speed < _FAULT_JOINT_SPEED and abs_max(q) < _FAULT_JOINT_ANGLE):
            self.physics_fault = True

    @property
    def joint_state_now(self) -> tuple[np.ndarray, np.ndarray]:
        """The chain's joint angles (rad) and rates (rad/s) after the last substep (read-only
        use)."""
        return self._state

    def engage_probe(self, arc_mm: float, force_n: float, azimuth_rad: float = np.pi) -> None:
        """Press the :class:`ProbeScene` probe on the tube at ``arc_mm`` (mm from the proximal
        end) with ``force_n`` (N), approaching from angle ``azimuth_rad`` of the material frame
        there (pi: from -x, pushing toward +x, i.e. against a positive bend's outside).
        """
        if not isinstance(self.scene, ProbeScene):
            raise ValueError(
                f"engage_probe needs a ProbeScene, this simulator has {type(self.scene).__name__}"
            )
        if not 0.0 <= arc_mm <= self.config.tube_length_mm:
            raise ValueError(f"arc_mm must be in [0, {self.config.tube_length_mm}], got {arc_mm}")
        q, _ = self._state
        positions, rotations = self.kinematics.joint_frames(q)
        centre, frame = self.kinematics.points_at(np.array([arc_mm]), positions, rotations)
        base_position, base_rotation = self.base_pose(self.actuators)
        radial = base_rotation @ frame[0] @ np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0])
        surface = base_rotation @ centre[0] + base_position + radial * self.config.tube_radius_mm
        self.scene.engage(self.client, surface, -radial, force_n)

    @property
    def has_tip_load(self) -> bool:
        """Whether :attr:`tip_load_n` holds a load: ``tip_load_n.any()`` read on its Python
        floats (NaN counts as a load, -0.0 does not, as in numpy's), at a sixth of its time."""
        return any(self.tip_load_n.tolist())

    def _tip_load_torque(self, q: np.ndarray) -> np.ndarray:
        """Generalised force (2N,) mN*mm of :attr:`tip_load_n` (world, N) at the tube tip."""
        tip_arc = np.array([self.config.tube_length_mm])
        positions, rotations = self.kinematics.joint_frames(q)
        tip, _ = self.kinematics.points_at(tip_arc, positions, rotations)
        _, base_rotation = self.base_pose(self.actuators)
        force_base_mn = base_rotation.T @ (self.tip_load_n * 1000.0)
        segment = np.array([self.kinematics.num_joints - 1])
        return self.kinematics.generalized_forces(q, segment, tip, force_base_mn[None, :])

    def close(self) -> None:
        self.client.close()

    # ------------------------------------------------------------------ read-out
    def ground_truth(self) -> GroundTruth:
        """The scope's true state now, sampled at the sensing nodes."""
        base_position, base_rotation = self.base_pose(self.actuators)
        return self.truth_of_readout(
            self._readout(base_position, base_rotation), self.contacts(), base_position,
            base_rotation,
        )  # fmt: skip

    def truth_of_readout(
        self,
        readout: tuple,
        contacts: tuple[Contact, ...],
        base_position: np.ndarray,
        base_rotation: np.ndarray,
        derived: tuple[np.ndarray, np.ndarray, bool] | None = None,
        frozen: bool = False,
    ) -> GroundTruth:
        """The :class:`GroundTruth` of a :func:`~fbg_env.sim.readout_kernels.scope_readout`
        result (its arrays are frozen in place), ``contacts`` and the base pose it was read at
        (ValueError, as :meth:`ChainKinematics.profile_of` raises it, if the strains are not
        finite). ``derived``: the record's values computed from those, when a batched caller
        computed them for many scopes at once: the bend directions (M,) rad (``arctan2`` of
        the curvature components), the base quaternion (4,) (``matrix_to_quaternion``) and
        whether every contact is finite (``contacts_are_finite``). ``frozen``: every array of
        ``readout``, ``base_position``, ``base_rotation`` and ``derived`` is read-only already (a
        batched caller froze the arrays they view), so the record does not freeze them again."""
        points, world, strains, knot_curvature, knot_twist, curvature, magnitude = readout[:7]
        twist, tip_orientation, finite = readout[7:]
        if not finite and not np.isfinite(strains).all():
            self.kinematics.profile_of(strains)  # raises its ValueError
        if derived is None:
            direction = np.arctan2(curvature[:, 1], curvature[:, 0])
            quaternion = self._base_quaternion(base_rotation)
            contacts_finite = contacts_are_finite(contacts)
        else:
            direction, quaternion, contacts_finite = derived
        finite = finite and contacts_finite
        # The record's other values are finite by construction: the node arcs are checked at
        # construction, the base pose comes from finite actuators, directions from finite
        # curvature.
        return GroundTruth.trusted(
            known_finite=bool(finite),
            frozen=frozen,
            node_arc_mm=self.node_arc_mm,
            node_positions_base_mm=points[:-1],
            node_positions_world_mm=world[:-1],
            curvature_vector_per_m=curvature,
            curvature_per_m=magnitude,
            bend_direction_rad=direction,
            twist_rate_rad_per_m=twist,
            axial_strain=self._zero_node_axial,
            tip_position_world_mm=world[-1],
            tip_position_base_mm=points[-1],
            tip_orientation_world=tip_orientation,
            base_position_world_mm=base_position,
            base_orientation_world=quaternion,
            contacts=contacts,
            profile=self.kinematics.profile_of_knots(knot_curvature, knot_twist, frozen=frozen),
            time_s=self.time_s,
        )

    def readout_arguments(self) -> tuple:
        """The chain's arguments of :func:`~fbg_env.sim.readout_kernels.scope_readout` after
        the joint angles: joint offsets, piece lengths, the node and tip points' layout and the
        nodes' cell-average map."""
        k = self.kinematics
        return (k.joint_offsets_mm, k.piece_length_mm, *self._point_layout, self._node_average)

    def _readout(self, base_position: np.ndarray, base_rotation: np.ndarray) -> tuple:
        """:func:`~fbg_env.sim.readout_kernels.scope_readout` of the joint angles now."""
        q = self._state[0]
        if q.shape != (2 * self.kinematics.num_joints,):
            raise ValueError(
                f"q: expected shape ({2 * self.kinematics.num_joints},), got {q.shape}"
            )
        return scope_readout(q, *self.readout_arguments(), base_position, base_rotation)

    def _base_quaternion(self, rotation: np.ndarray) -> np.ndarray:
        """Quaternion (x, y, z, w) of the base rotation, kept with it (it changes with roll)."""
        if self._base_quat is None or self._base_quat[0] is not rotation:
            self._base_quat = (rotation, matrix_to_quaternion(rotation))
        return self._base_quat[1].copy()

    @property
    def contact_merge_gap_mm(self) -> float:
        """Contact elements closer than this along the tube (mm, one tube diameter) are one
        contact in the ground truth."""
        return 2 * self.config.tube_radius_mm

    def contacts(self) -> tuple[Contact, ...]:
        """Contacts on the tube now, merged per touching body and run along the tube (elements
        closer than one tube diameter are one contact), largest first."""
        gap = self.contact_merge_gap_mm
        if self._contact is None and isinstance(self.contact_model, SdfContact):
            # Not evaluated yet at this state: the merged contacts in one compiled call.
            q, qd = self._state
            position, rotation = self.base_pose(self.actuators)
            rows = self.contact_model.merged_contacts(
                self.scene.contact_fields(), q, qd, position, rotation, self._base_speed, gap
            )
            if rows is not None:
                return contacts_from_rows(*rows)
        return self.contact_state().contacts(gap)
