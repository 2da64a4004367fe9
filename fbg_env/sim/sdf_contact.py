"""Tissue contact from signed distance fields, evaluated in the same substep as the joint solve.

The tube is a swept sphere of radius ``r`` along its centreline. The centreline is cut into
elements of ``spacing_mm`` (1 mm by default; the tip adds one element of weight ``r`` for its
hemispherical cap). Each element's centre asks the scene's fields
(:mod:`fbg_env.sim.contact_fields`) how deep the tube reaches into them; an element in touch carries

    normal force   f = w * law.load(depth) - c * v_n        (>= 0; w the element length)
    friction       -friction * f * v_t / sqrt(|v_t|^2 + slip^2)

at the point of the tube surface facing the wall, with ``v`` the velocity of that point
relative to the wall (joint motion plus the base's insertion and roll). Their generalised
force ``J^T F`` and its derivatives -- the stiffness ``J_n^T diag(w load') J_n`` and the damping
of the normal and friction terms -- go into the chain's linearly implicit solve of the *same*
substep (:meth:`fbg_env.scope.ScopeChain.apply_torques`), which is what lets a substep be 25 ms
where the lagged pybullet contact needed 10 ms. A point field (the probe) gives one element at
the closest point of the tube's axis.

Everything is vectorised over the elements: one compiled forward-kinematics pass, one compiled
grid lookup per field, no Python loop over contacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fbg_env.anatomy.sdf_grid import SdfGrid
from fbg_env.sim.chain_kinematics import ChainKinematics, chain_frames
from fbg_env.sim.contact_fields import SheathField, WallField
from fbg_env.sim.contact_kernels import (
    contact_matrices,
    element_centres,
    element_forces,
    wall_and_sheath_contact,
    wall_and_sheath_depths,
)
from fbg_env.sim.contact_state import ContactState
from fbg_env.sim.readout_kernels import merged_wall_and_sheath_contacts
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.tissue import WALL_LAW, ContactLaw
from fbg_env.utils.rotations import rot_z

#: How far short of a wall an element may be to stiffen the coming substep's solve, mm.
SPECULATIVE_GAP_MM = 1.0
_ZERO3 = np.zeros(3)
_Z_AXIS = np.array([0.0, 0.0, 1.0])
#: Stand-ins for a missing wall or sheath in the kernel's arguments (never read).
_NO_WALL = WallField("", WALL_LAW, SdfGrid(np.zeros((2, 2, 2)), _ZERO3, 1.0), _ZERO3, _ZERO3,
                     _Z_AXIS, 0.0)  # fmt: skip
_NO_SHEATH = SheathField("", WALL_LAW, _ZERO3, _Z_AXIS, 1.0, 0.0)


class SdfContact:
    """The SDF contact model of a :class:`ScopeConfig` chain.

    Args:
        config: the scope's configuration (tube length and radius).
        spacing_mm: length of one contact element along the tube, mm.
    """

    name = "sdf"

    def __init__(self, config: ScopeConfig, spacing_mm: float = 1.0) -> None:
        if not spacing_mm > 0:
            raise ValueError(f"spacing_mm must be > 0, got {spacing_mm!r}")
        self.config = config
        self.kinematics = ChainKinematics(config)
        length, radius = config.tube_length_mm, config.tube_radius_mm
        count = max(1, round(length / spacing_mm))
        step = length / count
        self.element_arc_mm = np.append((np.arange(count) + 0.5) * step, length)
        #: Tube length each element stands for (the tip element: its cap), mm.
        self.element_weight_mm = np.append(np.full(count, step), radius)
        self._segment, self._along = self.kinematics.locate(self.element_arc_mm)
        self._dof = 2 * self.kinematics.num_joints
        self._last_plan: _Plan | None = None

    # ------------------------------------------------------------------ geometry
    def frames(
        self, q: np.ndarray, base_position: np.ndarray, base_rotation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World joint positions (N, 3), joint axes (2N, 3), segment z axes (N, 3) and element
        centres (E, 3), mm, for joint angles ``q``."""
        positions, axes, rotations = chain_frames(q, self.kinematics.joint_offsets_mm)
        centres = element_centres(
            positions, rotations, self._segment, self._along, self.element_arc_mm,
            base_position, base_rotation,
        )  # fmt: skip
        return (
            positions @ base_rotation.T + base_position,
            axes @ base_rotation.T,
            rotations[:, :, 2] @ base_rotation.T,
            centres,
        )

    def _plan(self, fields: Sequence) -> _Plan:
        """What the evaluation needs to know of ``fields`` (cached for the last tuple seen)."""
        if self._last_plan is not None and self._last_plan.fields is fields:
            return self._last_plan
        walls = [i for i, f in enumerate(fields) if isinstance(f, WallField)]
        sheaths = [i for i, f in enumerate(fields) if isinstance(f, SheathField)]
        points = [i for i, f in enumerate(fields) if f.point_contact]
        others = [i for i in range(len(fields)) if i not in walls + sheaths + points]
        wall = fields[walls[0]] if walls else None
        sheath = fields[sheaths[0]] if sheaths else None
        # What the compiled kernels read: stand-ins where a wall or sheath is missing.
        kernel_wall = wall if wall is not None else _NO_WALL
        kernel_sheath = sheath if sheath is not None else _NO_SHEATH
        plan = _Plan(
            fields=fields,
            names=tuple(f.name for f in fields),
            compiled=len(walls) <= 1 and len(sheaths) <= 1 and not others,
            wall=wall,
            sheath=sheath,
            field_of=np.array([sheaths[0] if sheaths else -1, walls[0] if walls else -1, -1]),
            points=points,
            laws=np.array([_law_row(f.law) for f in fields]),
            dead=np.array([_dead_load(f) for f in fields]),
            kernel_wall=kernel_wall,
            kernel_sheath=kernel_sheath,
            kernel_laws=np.array([_law_row(kernel_sheath.law), _law_row(kernel_wall.law)]),
        )
        self._last_plan = plan
        return plan

    def depths(
        self, fields: Sequence, centres: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indentation (E,) mm, normals (E, 3) and field index (E,) (-1: none) of the deepest
        distributed field at each element centre. One wall and one sheath go through the
        compiled kernel; any other mix asks each field in turn."""
        return self._depths(self._plan(fields), centres)

    def _depths(self, plan: _Plan, centres: np.ndarray):
        radius = self.config.tube_radius_mm
        if plan.compiled:
            wall, sheath = plan.kernel_wall, plan.kernel_sheath
            grid = wall.grid
            depth, normal, which = wall_and_sheath_depths(
                centres, radius,
                plan.wall is not None, grid.values, grid.origin_mm, 1.0 / grid.spacing_mm,
                wall.offset_mm, wall.entry_mm, wall.axis, wall.min_depth_mm,
                plan.sheath is not None, sheath.entry_mm, sheath.axis, sheath.radius_mm,
                sheath.end_depth_mm,
            )  # fmt: skip
            return depth, normal, plan.field_of[which]
        depth = np.full(centres.shape[0], -np.inf)
        normal = np.zeros_like(centres)
        body = np.full(centres.shape[0], -1)
        for index, field in enumerate(plan.fields):
            if field.point_contact:
                continue
            d, n = field.depth_normal(centres, radius)
            better = d > depth
            depth[better], normal[better], body[better] = d[better], n[better], index
        return depth, normal, body

    # ------------------------------------------------------------------ evaluation
    def evaluate(
        self,
        fields: Sequence,
        q: np.ndarray,
        qd: np.ndarray,
        base_position: np.ndarray,
        base_rotation: np.ndarray,
        base_speed: tuple[float, float] = (0.0, 0.0),
        lookahead_s: float = 0.0,
        matrices: bool = True,
    ) -> ContactState:
        """Contact of the chain at joint angles ``q`` (rad) and rates ``qd`` (rad/s) with
        ``fields``; ``base_speed`` is (insertion mm/s, roll rad/s) of the base along and about
        its z axis.

        With ``lookahead_s`` (the coming substep, s) elements up to :data:`SPECULATIVE_GAP_MM`
        short of a wall whose current motion brings them in within ``lookahead_s`` are included
        too: with no force, but with the wall's stiffness in the implicit solve (otherwise a
        tube moving onto a wall would only feel it a substep late, deep inside it).

        Without ``matrices`` (a read-out of the contact, not a solve) the state carries no
        stiffness and damping matrices (None)."""
        if not fields:
            return ContactState.empty(self._dof, ())
        plan = self._plan(fields)
        if plan.compiled and not plan.points:
            return self._evaluate_compiled(
                plan, q, qd, base_position, base_rotation, base_speed, lookahead_s, matrices
            )
        joints, axes, seg_z, centres = self.frames(q, base_position, base_rotation)
        depth, normal, body = self._depths(plan, centres)
        active = depth > 0.0
        if lookahead_s > 0.0:
            ahead = self._ahead(q, qd, base_position, base_rotation, base_speed, lookahead_s)
            centres_ahead = self.frames(*ahead)[3]
            depth_ahead = self._depths(plan, centres_ahead)[0]
            active |= (depth > -SPECULATIVE_GAP_MM) & (depth_ahead > 0.0)
        active = np.flatnonzero(active)
        segment = self._segment[active]
        arc = self.element_arc_mm[active]
        weight = self.element_weight_mm[active]
        depth, normal, body, centre = depth[active], normal[active], body[active], centres[active]
        for index in plan.points:
            extra = self._point_element(fields[index], joints, seg_z, base_position)
            if extra is not None:
                seg_k, arc_k, centre_k, depth_k, normal_k = extra
                segment = np.append(segment, seg_k)
                arc = np.append(arc, arc_k)
                weight = np.append(weight, 1.0)
                depth = np.append(depth, depth_k)
                normal = np.vstack([normal, normal_k])
                body = np.append(body, index)
                centre = np.vstack([centre, centre_k])
        if depth.shape[0] == 0:
            return ContactState.empty(self._dof, plan.names)
        surface = centre - self.config.tube_radius_mm * normal
        f_n, force, torque, j_n, jac, k_n, c_n, c_f = element_forces(
            joints, axes, segment, surface, normal, depth, weight, plan.laws[body],
            plan.dead[body], qd, base_position, base_rotation[:, 2], float(base_speed[0]),
            float(base_speed[1]), float(lookahead_s),
        )  # fmt: skip
        stiffness, damping = contact_matrices(j_n, jac, k_n, c_n, c_f, self._dof)
        return ContactState(
            plan.names, body, segment, arc, surface, normal, depth, f_n, force, torque,
            stiffness, damping,
        )  # fmt: skip

    def _kernel_arguments(
        self, plan, q, qd, base_position, base_rotation, base_speed, lookahead_s, matrices
    ) -> tuple:
        """The arguments of :func:`~fbg_env.sim.contact_kernels.wall_and_sheath_contact`."""
        wall, sheath = plan.kernel_wall, plan.kernel_sheath
        grid = wall.grid
        gap = SPECULATIVE_GAP_MM if lookahead_s > 0.0 else 0.0
        return (
            np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64),
            self.kinematics.joint_offsets_mm, self._segment, self._along,
            self.element_arc_mm, self.element_weight_mm, base_position, base_rotation,
            float(base_speed[0]), float(base_speed[1]), float(lookahead_s), gap,
            self.config.tube_radius_mm,
            plan.wall is not None, grid.values, grid.origin_mm, 1.0 / grid.spacing_mm,
            wall.offset_mm, wall.entry_mm, wall.axis, wall.min_depth_mm,
            plan.sheath is not None, sheath.entry_mm, sheath.axis, sheath.radius_mm,
            sheath.end_depth_mm, plan.kernel_laws, matrices,
        )  # fmt: skip

    def merged_contacts(
        self,
        fields: Sequence,
        q: np.ndarray,
        qd: np.ndarray,
        base_position: np.ndarray,
        base_rotation: np.ndarray,
        base_speed: tuple[float, float],
        merge_gap_mm: float,
    ) -> tuple[tuple[str, ...], np.ndarray, np.ndarray] | None:
        """``evaluate(..., matrices=False).contacts(merge_gap_mm)`` in one compiled call
        (:func:`~fbg_env.sim.readout_kernels.merged_wall_and_sheath_contacts`), as the rows
        :func:`~fbg_env.sim.contact_state.merged_contacts` returns with the body names; None
        where :meth:`evaluate` would not use the single compiled kernel (then call it)."""
        if not fields:
            return None
        plan = self._plan(fields)
        if not (plan.compiled and not plan.points):
            return None
        arguments = self._kernel_arguments(
            plan, q, qd, base_position, base_rotation, base_speed, 0.0, False
        )
        values, indices = merged_wall_and_sheath_contacts(
            plan.field_of, float(merge_gap_mm), *arguments
        )
        return plan.names, values, indices

    def _evaluate_compiled(
        self, plan, q, qd, base_position, base_rotation, base_speed, lookahead_s, matrices
    ) -> ContactState:
        """:meth:`evaluate` for one wall and one sheath in a single compiled call."""
        which, index, surface, normal, depth, f_n, force, torque, stiffness, damping = (
            wall_and_sheath_contact(
                *self._kernel_arguments(
                    plan, q, qd, base_position, base_rotation, base_speed, lookahead_s, matrices
                )
            )
        )
        if index.shape[0] == 0:
            return ContactState.empty(self._dof, plan.names)
        if not matrices:
            stiffness = damping = None
        return ContactState(
            plan.names, plan.field_of[which], self._segment[index], self.element_arc_mm[index],
            surface, normal, depth, f_n, force, torque, stiffness, damping,
        )  # fmt: skip

    @staticmethod
    def _ahead(q, qd, base_position, base_rotation, base_speed, lookahead_s):
        """Joint angles and base pose ``lookahead_s`` on at the current rates."""
        insertion, roll = base_speed
        axis = base_rotation[:, 2]
        return (
            np.asarray(q, dtype=np.float64) + lookahead_s * np.asarray(qd, dtype=np.float64),
            base_position + insertion * lookahead_s * axis,
            base_rotation @ rot_z(roll * lookahead_s),
        )

    def _point_element(self, field, joints, seg_z, base_position):
        """The one element of a point field at the closest point of the tube's axis."""
        n = self.kinematics.num_joints
        tip = joints[-1] + seg_z[-1] * self.kinematics.segment_length_mm[-1]
        starts = np.vstack([base_position, joints])
        ends = np.vstack([joints, tip])
        piece, t, point, depth, normal = field.closest(starts, ends, self.config.tube_radius_mm)
        if depth <= 0.0 and not (field.attached and field.force_n is not None):
            return None
        segment = piece - 1  # piece 0 is the stub before joint 0
        if segment < 0:
            arc = t * self.kinematics.joint_arc_mm[0]
        else:
            arc = (
                self.kinematics.joint_arc_mm[segment]
                + t * self.kinematics.segment_length_mm[min(segment, n - 1)]
            )
        return segment, arc, point, depth, normal


@dataclass(frozen=True)
class _Plan:
    """How one tuple of fields is evaluated (see :meth:`SdfContact._plan`)."""

    fields: Sequence
    names: tuple[str, ...]
    compiled: bool
    wall: WallField | None
    sheath: SheathField | None
    field_of: np.ndarray
    points: list[int]
    laws: np.ndarray
    dead: np.ndarray
    kernel_wall: WallField
    kernel_sheath: SheathField
    kernel_laws: np.ndarray


def _law_row(law: ContactLaw) -> tuple[float, float, float, float, float]:
    """A law as the row the force kernel reads."""
    return (law.stiffness, law.cubic, law.relaxation_time_s, law.friction, law.slip_speed_mm_s)


def _dead_load(field) -> float:
    """The force (N) a force-controlled field presses with, NaN for a field with a law."""
    force = getattr(field, "force_n", None)
    return np.nan if force is None else float(force)
