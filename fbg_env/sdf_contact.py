"""Tissue contact from signed distance fields, evaluated in the same substep as the joint solve.

The tube is a swept sphere of radius ``r`` along its centreline. The centreline is cut into
elements of ``spacing_mm`` (1 mm by default; the tip adds one element of weight ``r`` for its
hemispherical cap). Each element's centre asks the scene's fields (:mod:`fbg_env.contact_fields`)
how deep the tube reaches into them; an element in touch carries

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

import numpy as np

from fbg_env.chain_kinematics import ChainKinematics, chain_frames, point_jacobians
from fbg_env.contact_state import ContactState
from fbg_env.scope_config import ScopeConfig

_N_PER_MN = 1e-3  # internal forces are mN (kg mm / s^2)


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
        joint_arc = self.kinematics.joint_arc_mm
        self._segment = np.searchsorted(joint_arc, self.element_arc_mm, side="right") - 1
        self._along = self.element_arc_mm - np.where(
            self._segment >= 0, joint_arc[np.clip(self._segment, 0, None)], 0.0
        )
        self._dof = 2 * self.kinematics.num_joints

    # ------------------------------------------------------------------ geometry
    def frames(
        self, q: np.ndarray, base_position: np.ndarray, base_rotation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World joint positions (N, 3), joint axes (2N, 3), segment z axes (N, 3) and element
        centres (E, 3), mm, for joint angles ``q``."""
        positions, axes, rotations = chain_frames(q, self.kinematics.joint_offsets_mm)
        seg = np.clip(self._segment, 0, None)
        centres = positions[seg] + rotations[seg, :, 2] * self._along[:, None]
        stub = self._segment < 0
        centres[stub] = 0.0
        centres[stub, 2] = self.element_arc_mm[stub]
        return (
            positions @ base_rotation.T + base_position,
            axes @ base_rotation.T,
            rotations[:, :, 2] @ base_rotation.T,
            centres @ base_rotation.T + base_position,
        )

    # ------------------------------------------------------------------ evaluation
    def evaluate(
        self,
        fields: Sequence,
        q: np.ndarray,
        qd: np.ndarray,
        base_position: np.ndarray,
        base_rotation: np.ndarray,
        base_speed: tuple[float, float] = (0.0, 0.0),
    ) -> ContactState:
        """Contact of the chain at joint angles ``q`` (rad) and rates ``qd`` (rad/s) with
        ``fields``; ``base_speed`` is (insertion mm/s, roll rad/s) of the base along and about
        its z axis."""
        names = tuple(f.name for f in fields)
        if not fields:
            return ContactState.empty(self._dof, names)
        radius = self.config.tube_radius_mm
        joints, axes, seg_z, centres = self.frames(q, base_position, base_rotation)
        depth = np.full(centres.shape[0], -np.inf)
        normal = np.zeros_like(centres)
        body = np.full(centres.shape[0], -1)
        point_fields = []
        for index, field in enumerate(fields):
            if field.point_contact:
                point_fields.append(index)
                continue
            d, n = field.depth_normal(centres, radius)
            better = d > depth
            depth[better], normal[better], body[better] = d[better], n[better], index
        active = np.flatnonzero(depth > 0.0)
        segment = self._segment[active]
        arc = self.element_arc_mm[active]
        weight = self.element_weight_mm[active]
        depth, normal, body, centre = depth[active], normal[active], body[active], centres[active]
        for index in point_fields:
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
            return ContactState.empty(self._dof, names)
        law_of = [fields[b].law for b in body]
        dead = np.array([_dead_load(fields[b]) for b in body])
        return self._forces(
            names, body, segment, arc, weight, depth, normal, centre, law_of, dead,
            joints, axes, q, qd, base_position, base_rotation, base_speed,
        )  # fmt: skip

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

    def _forces(
        self, names, body, segment, arc, weight, depth, normal, centre, laws, dead,
        joints, axes, q, qd, base_position, base_rotation, base_speed,
    ) -> ContactState:  # fmt: skip
        stiffness = np.array([law.stiffness for law in laws])
        cubic = np.array([law.cubic for law in laws])
        relax = np.array([law.relaxation_time_s for law in laws])
        mu = np.array([law.friction for law in laws])
        slip = np.array([law.slip_speed_mm_s for law in laws])
        elastic = weight * stiffness * depth * (1.0 + cubic * depth * depth)  # N
        k_n = weight * stiffness * (1.0 + 3.0 * cubic * depth * depth)  # N/mm
        c_n = relax * k_n  # N s/mm
        # Force-controlled elements (a probe's ideal force loop) press with a dead load.
        controlled = np.isfinite(dead)
        if np.any(controlled):
            elastic = np.where(controlled, dead, elastic)
            k_n = np.where(controlled, 0.0, k_n)
            c_n = np.where(controlled, 0.0, c_n)
        surface = centre - self.config.tube_radius_mm * normal
        jac = point_jacobians(np.repeat(joints, 2, axis=0), axes, segment, surface)  # (A,3,2N)
        axis = base_rotation[:, 2]
        insertion, roll = base_speed
        velocity = np.einsum("kdi,i->kd", jac, qd) + insertion * axis
        velocity += roll * np.cross(axis, surface - base_position)
        v_n = np.einsum("kd,kd->k", velocity, normal)
        v_t = velocity - v_n[:, None] * normal
        f_n = np.maximum(elastic - c_n * v_n, 0.0)
        c_f = mu * f_n / np.sqrt(np.einsum("kd,kd->k", v_t, v_t) + slip * slip)  # N s/mm
        force = f_n[:, None] * normal - c_f[:, None] * v_t  # N
        to_mn = 1.0 / _N_PER_MN
        torque = np.einsum("kdi,kd->i", jac, force) * to_mn
        j_n = np.einsum("kdi,kd->ki", jac, normal)  # (A, 2N)
        stiff = (j_n.T * (k_n * to_mn)) @ j_n
        flat = jac.reshape(-1, jac.shape[2])  # (3A, 2N)
        damp = (flat.T * np.repeat(c_f * to_mn, 3)) @ flat + (j_n.T * ((c_n - c_f) * to_mn)) @ j_n
        return ContactState(
            body_names=names,
            body=body,
            segment=segment,
            arc_mm=arc,
            point_world_mm=surface,
            normal_world=normal,
            depth_mm=depth,
            normal_force_n=f_n,
            force_world_n=force,
            torque=torque,
            stiffness=stiff,
            damping=damp,
        )


def _dead_load(field) -> float:
    """The force (N) a force-controlled field presses with, NaN for a field with a law."""
    force = getattr(field, "force_n", None)
    return np.nan if force is None else float(force)
