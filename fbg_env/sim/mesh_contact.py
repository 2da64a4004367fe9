"""The reference contact model (``contact="mesh"``): pybullet's capsule-against-mesh contact.

This is how the first version of the simulator touched the kidney: the walls are static concave
meshes, bullet's solver computes the contact forces during ``stepSimulation``, and the chain's
implicit solve sees them one substep late (their generalised force ``J^T f`` from the points
bullet reported on the previous step, plus a linearised normal stiffness so that the lagged
force falls as the tube moves off a wall). It needs 10 ms substeps and is ~10x slower than the
SDF contact (:mod:`fbg_env.sim.sdf_contact`); it stays as a reference that a test compares force
traces against.
"""

from __future__ import annotations

import numpy as np

from fbg_env.sim.chain_kinematics import ChainKinematics, chain_frames, point_jacobians
from fbg_env.sim.contact_state import ContactState
from fbg_env.sim.physics_client import PhysicsClient
from fbg_env.sim.scope_config import ScopeConfig


class MeshContact:
    """Contact from the points pybullet reported after the last ``stepSimulation``.

    Args:
        config: the scope's configuration (its ``contact_stiffness_n_m`` and
            ``contact_damping_ns_m`` are the meshes' compliance).
        client: the physics client holding the chain and the collidable meshes.
        body: the chain's name in ``client``.
    """

    name = "mesh"

    def __init__(self, config: ScopeConfig, client: PhysicsClient, body: str) -> None:
        self.config = config
        self.client = client
        self.body = body
        self.kinematics = ChainKinematics(config)
        self._dof = 2 * self.kinematics.num_joints

    def evaluate(
        self,
        fields,
        q: np.ndarray,
        qd: np.ndarray,
        base_position: np.ndarray,
        base_rotation: np.ndarray,
        base_speed: tuple[float, float] = (0.0, 0.0),
        lookahead_s: float = 0.0,
        matrices: bool = True,
    ) -> ContactState:
        """The contact pybullet computed on its last step (``fields``, ``base_speed``,
        ``lookahead_s`` and ``matrices`` are unused: the meshes are bodies of the client, which
        finds the contacts itself)."""
        points = [p for p in self.client.contact_points(self.body) if p.normal_force_mn > 0]
        names = tuple(self.client.bodies)
        if not points:
            return ContactState.empty(self._dof, names, engine_applies=True)
        positions, axes, rotations = chain_frames(q, self.kinematics.joint_offsets_mm)
        joints = positions @ base_rotation.T + base_position
        axes_w = axes @ base_rotation.T
        seg_z = rotations[:, :, 2] @ base_rotation.T
        segment = np.array([(p.link_a - 1) // 2 for p in points])
        point = np.array([p.point_on_a_mm for p in points])
        normal = np.array([p.normal_on_b for p in points])
        normal_mn = np.array([p.normal_force_mn for p in points])
        force_mn = normal * normal_mn[:, None] + np.array(
            [p.friction_force_on_a_mn for p in points]
        )
        along = np.einsum("kd,kd->k", point - joints[segment], seg_z[segment])
        arc = np.clip(
            self.kinematics.joint_arc_mm[segment] + along, 0.0, self.config.tube_length_mm
        )
        body = np.array([names.index(self.client.body_name(p.body_b)) for p in points])
        jac = point_jacobians(np.repeat(joints, 2, axis=0), axes_w, segment, point)
        j_n = np.einsum("kdi,kd->ki", jac, normal)
        gram = j_n.T @ j_n
        return ContactState(
            body_names=names,
            body=body,
            segment=segment,
            arc_mm=arc,
            point_world_mm=point,
            normal_world=normal,
            depth_mm=np.array([-p.distance_mm for p in points]),
            normal_force_n=normal_mn / 1000.0,
            force_world_n=force_mn / 1000.0,
            torque=np.einsum("kdi,kd->i", jac, force_mn),
            stiffness=self.config.contact_stiffness_n_m * gram,
            damping=self.config.contact_damping_ns_m * gram,
            engine_applies=True,
        )
