"""The one module that imports pybullet: a facade owning a physics client and its bodies by name.

World units inside this facade are those of the rest of the package: lengths in mm, masses in kg,
time in s, so forces come out in kg*mm/s^2 = mN and torques in mN*mm. The facade converts nothing;
callers convert to N at their boundary (see :mod:`fbg_env.sim.scope`).
"""

from __future__ import annotations

import itertools
import operator
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb

_JOINT_TYPES = {
    "revolute": pb.JOINT_REVOLUTE,
    "prismatic": pb.JOINT_PRISMATIC,
    "fixed": pb.JOINT_FIXED,
}
_POSITION = operator.itemgetter(0)
_VELOCITY = operator.itemgetter(1)


@dataclass(frozen=True)
class LinkSpec:
    """One link of a multibody, attached to its parent by one joint.

    Attributes:
        parent: index of the parent link (-1 for the base).
        joint_type: "revolute", "prismatic" or "fixed".
        joint_axis: (3,) joint axis in the link frame.
        joint_position_mm: (3,) joint (link frame origin) in the parent's link frame, mm.
        mass_kg: link mass, kg.
        inertia_kg_mm2: (3,) principal inertia about the centre of mass, kg*mm^2.
        com_mm: (3,) centre of mass in the link frame, mm.
        capsule: (radius_mm, cylinder_length_mm) of a z-aligned collision capsule starting at the
            link origin, or None for a link without collision.
        rgba: visual colour, or None for an invisible link.
    """

    parent: int
    joint_type: str
    joint_axis: tuple[float, float, float]
    joint_position_mm: tuple[float, float, float]
    mass_kg: float
    inertia_kg_mm2: tuple[float, float, float]
    com_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    capsule: tuple[float, float] | None = None
    rgba: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class ContactPoint:
    """One pybullet contact point between body A and body B (forces on A, in mN)."""

    link_a: int
    body_b: int
    link_b: int
    point_on_a_mm: np.ndarray
    normal_on_b: np.ndarray
    distance_mm: float
    normal_force_mn: float
    friction_force_on_a_mn: np.ndarray  # (3,) world-frame friction force on body A, mN


def display_available() -> bool:
    """Whether a GUI window can be opened (an X11/Wayland display on Linux)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class PhysicsClient:
    """A pybullet client (DIRECT, or GUI for ``render_mode="human"``) with bodies by name."""

    def __init__(self, timestep_s: float, gui: bool = False, solver_iterations: int = 10) -> None:
        if timestep_s <= 0:
            raise ValueError(f"timestep_s must be > 0, got {timestep_s}")
        self.gui = gui
        if gui and not display_available():
            # pybullet's GUI exits the whole process when it cannot open a window.
            raise RuntimeError(
                "the pybullet GUI (render_mode='human') needs a display; none found (DISPLAY is "
                "unset). Use render_mode='rgb_array' on headless machines."
            )
        self._id = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._id < 0:
            raise RuntimeError("could not connect to a pybullet physics server")
        self.bodies: dict[str, int] = {}
        self.timestep_s = float(timestep_s)
        pb.setGravity(0.0, 0.0, 0.0, physicsClientId=self._id)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.timestep_s,
            numSolverIterations=solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=self._id,
        )
        if gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=self._id)

    # ------------------------------------------------------------------ lifecycle
    @property
    def connected(self) -> bool:
        return self._id >= 0 and pb.isConnected(physicsClientId=self._id)

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        if self._id >= 0:
            if pb.isConnected(physicsClientId=self._id):
                pb.disconnect(physicsClientId=self._id)
            self._id = -1
            self.bodies.clear()

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self._id)

    def set_timestep(self, timestep_s: float) -> None:
        """Change the physics substep (s)."""
        self.timestep_s = float(timestep_s)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.timestep_s, physicsClientId=self._id)

    def refresh_contacts(self) -> None:
        """Recompute contact points without stepping (after a restore or teleport); their
        forces read zero until the next step."""
        pb.performCollisionDetection(physicsClientId=self._id)

    def save_state(self) -> int:
        return pb.saveState(physicsClientId=self._id)

    def restore_state(self, state_id: int) -> None:
        pb.restoreState(stateId=state_id, physicsClientId=self._id)

    # ------------------------------------------------------------------ building
    def add_multibody(
        self,
        name: str,
        links: Sequence[LinkSpec],
        base_position_mm: Sequence[float] = (0.0, 0.0, 0.0),
        base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        max_joint_speed: float = 1e4,
        collide: bool = True,
    ) -> int:
        """Create a fixed-base multibody from ``links`` (torque-driven: default motors disabled).

        ``max_joint_speed`` (rad/s or mm/s) is enforced by bullet on every joint; without
        ``collide`` the capsules are visual only."""
        shapes: dict[tuple[float, float], int] = {}
        visuals: dict[tuple, int] = {}
        collision_ids, visual_ids = [], []
        for link in links:
            if link.capsule is None or not collide:
                collision_ids.append(-1)
            else:
                if link.capsule not in shapes:
                    radius, length = link.capsule
                    shapes[link.capsule] = pb.createCollisionShape(
                        pb.GEOM_CAPSULE,
                        radius=radius,
                        height=length,
                        collisionFramePosition=[0.0, 0.0, length / 2.0],
                        physicsClientId=self._id,
                    )
                collision_ids.append(shapes[link.capsule])
            if link.rgba is None or link.capsule is None:
                visual_ids.append(-1)
            else:
                key = (link.capsule, link.rgba)
                if key not in visuals:
                    radius, length = link.capsule
                    visuals[key] = pb.createVisualShape(
                        pb.GEOM_CAPSULE,
                        radius=radius,
                        length=length,
                        visualFramePosition=[0.0, 0.0, length / 2.0],
                        rgbaColor=list(link.rgba),
                        physicsClientId=self._id,
                    )
                visual_ids.append(visuals[key])
        identity = [0.0, 0.0, 0.0, 1.0]
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=list(base_position_mm),
            baseOrientation=list(base_orientation),
            linkMasses=[link.mass_kg for link in links],
            linkCollisionShapeIndices=collision_ids,
            linkVisualShapeIndices=visual_ids,
            linkPositions=[list(link.joint_position_mm) for link in links],
            linkOrientations=[identity] * len(links),
            linkInertialFramePositions=[list(link.com_mm) for link in links],
            linkInertialFrameOrientations=[identity] * len(links),
            linkParentIndices=[link.parent + 1 for link in links],
            linkJointTypes=[_JOINT_TYPES[link.joint_type] for link in links],
            linkJointAxis=[list(link.joint_axis) for link in links],
            physicsClientId=self._id,
        )
        for index, link in enumerate(links):
            # Damping must be passed all together or not at all (bullet3 #3314); inertia separately.
            pb.changeDynamics(
                body,
                index,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                maxJointVelocity=max_joint_speed,
                physicsClientId=self._id,
            )
            pb.changeDynamics(
                body,
                index,
                localInertiaDiagonal=list(link.inertia_kg_mm2),
                physicsClientId=self._id,
            )
            pb.setJointMotorControl2(
                body, index, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=self._id
            )
        self.bodies[name] = body
        return body

    def add_static_mesh(
        self,
        name: str,
        obj_path: str | os.PathLike,
        rgba: tuple[float, float, float, float] = (0.85, 0.55, 0.55, 0.35),
        position_mm: Sequence[float] = (0.0, 0.0, 0.0),
        collide: bool = True,
    ) -> int:
        """A static concave triangle mesh (e.g. the kidney wall) from a Wavefront OBJ in mm,
        placed at ``position_mm`` (visual only without ``collide``)."""
        path = os.fspath(obj_path)
        collision = (
            pb.createCollisionShape(
                pb.GEOM_MESH,
                fileName=path,
                flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=self._id,
            )
            if collide
            else -1
        )
        visual = pb.createVisualShape(
            pb.GEOM_MESH, fileName=path, rgbaColor=list(rgba), physicsClientId=self._id
        )
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=list(position_mm),
            physicsClientId=self._id,
        )
        self.bodies[name] = body
        return body

    def add_sphere_body(
        self, name: str, radius_mm: float, rgba: Sequence[float], collide: bool = True
    ) -> int:
        """A static (kinematically moved) sphere, e.g. a probe tip (visual only without
        ``collide``)."""
        collision = (
            pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius_mm, physicsClientId=self._id)
            if collide
            else -1
        )
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=radius_mm, rgbaColor=list(rgba), physicsClientId=self._id
        )
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            physicsClientId=self._id,
        )
        self.bodies[name] = body
        return body

    def add_marker(self, name: str, radius_mm: float, rgba: Sequence[float]) -> int:
        """A visual-only sphere (no collision), e.g. the target."""
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=radius_mm, rgbaColor=list(rgba), physicsClientId=self._id
        )
        body = pb.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=visual, physicsClientId=self._id
        )
        self.bodies[name] = body
        return body

    def set_contact_softness(
        self,
        body: str,
        links: Sequence[int],
        stiffness: float | None,
        damping: float | None,
        friction: float = 0.5,
    ) -> None:
        """Contact of ``links`` of ``body``: stiffness mN/mm (= N/m) and damping mN*s/mm make it
        compliant (None: rigid). Bullet combines two bodies' stiffnesses in series and multiplies
        their frictions, so the tube itself is rigid with friction 1 and the surroundings carry
        the tissue's compliance and friction."""
        for link in links:
            kwargs = {"lateralFriction": friction}
            if stiffness is not None:
                kwargs.update(contactStiffness=stiffness, contactDamping=damping or 0.0)
            pb.changeDynamics(self.bodies[body], link, physicsClientId=self._id, **kwargs)

    def disable_collision(self, body_a: str, link_a: int, body_b: str, link_b: int) -> None:
        pb.setCollisionFilterPair(
            self.bodies[body_a], self.bodies[body_b], link_a, link_b, 0, physicsClientId=self._id
        )

    # ------------------------------------------------------------------ state
    def joint_states(self, body: str, joints: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (rad or mm) and velocities of ``joints``."""
        states = pb.getJointStates(self.bodies[body], joints, physicsClientId=self._id)
        count = len(states)
        q = np.fromiter(map(_POSITION, states), dtype=np.float64, count=count)
        qd = np.fromiter(map(_VELOCITY, states), dtype=np.float64, count=count)
        return q, qd

    def reset_joints(self, body: str, joints: Sequence[int], q: np.ndarray, qd: np.ndarray) -> None:
        uid = self.bodies[body]
        for joint, position, velocity in zip(joints, q, qd, strict=True):
            pb.resetJointState(
                uid, joint, float(position), float(velocity), physicsClientId=self._id
            )

    def set_joint_torques(self, body: str, joints: Sequence[int], torques: np.ndarray) -> None:
        """Torques (mN*mm) or forces (mN) applied during the next step only."""
        pb.setJointMotorControlArray(
            self.bodies[body],
            joints,
            pb.TORQUE_CONTROL,
            forces=torques.tolist(),
            physicsClientId=self._id,
        )

    def mass_matrix(self, body: str, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix at ``q`` (kg*mm^2 for revolute joints)."""
        rows = pb.calculateMassMatrix(self.bodies[body], q.tolist(), physicsClientId=self._id)
        n = len(rows)  # nested tuples: flattening them is ~1.5x faster than np.asarray
        return np.fromiter(itertools.chain.from_iterable(rows), np.float64, n * n).reshape(n, n)

    def bias_forces(self, body: str, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal joint torques at (q, qd) with zero acceleration."""
        n = len(q)
        forces = pb.calculateInverseDynamics(
            self.bodies[body], q.tolist(), qd.tolist(), [0.0] * n, physicsClientId=self._id
        )
        return np.fromiter(forces, dtype=np.float64, count=len(forces))

    def set_base_pose(
        self, body: str, position_mm: Sequence[float], orientation: Sequence[float]
    ) -> None:
        pb.resetBasePositionAndOrientation(
            self.bodies[body], list(position_mm), list(orientation), physicsClientId=self._id
        )

    def base_pose(self, body: str) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = pb.getBasePositionAndOrientation(self.bodies[body], physicsClientId=self._id)
        return np.asarray(pos), np.asarray(orn)

    def contact_points(self, body: str) -> list[ContactPoint]:
        """Every contact point with ``body`` as body A (after the last step)."""
        points = pb.getContactPoints(bodyA=self.bodies[body], physicsClientId=self._id)
        return [
            ContactPoint(
                link_a=int(c[3]),
                body_b=int(c[2]),
                link_b=int(c[4]),
                point_on_a_mm=np.asarray(c[5], dtype=np.float64),
                normal_on_b=np.asarray(c[7], dtype=np.float64),
                distance_mm=float(c[8]),
                normal_force_mn=float(c[9]),
                friction_force_on_a_mn=float(c[10]) * np.asarray(c[11], dtype=np.float64)
                + float(c[12]) * np.asarray(c[13], dtype=np.float64),
            )
            for c in points
        ]

    def body_name(self, uid: int) -> str:
        for name, body in self.bodies.items():
            if body == uid:
                return name
        return f"body{uid}"

    # ------------------------------------------------------------------ appearance / rendering
    def set_link_color(self, body: str, link: int, rgba: Sequence[float]) -> None:
        pb.changeVisualShape(
            self.bodies[body], link, rgbaColor=list(rgba), physicsClientId=self._id
        )

    def set_body_pose(self, body: str, position_mm: Sequence[float]) -> None:
        pb.resetBasePositionAndOrientation(
            self.bodies[body], list(position_mm), [0.0, 0.0, 0.0, 1.0], physicsClientId=self._id
        )

    def render(
        self,
        width: int,
        height: int,
        eye_mm: Sequence[float],
        target_mm: Sequence[float],
        up: Sequence[float] = (0.0, 0.0, 1.0),
        fov_deg: float = 50.0,
        near_mm: float = 1.0,
        far_mm: float = 1000.0,
        light_direction: Sequence[float] = (0.3, -0.5, 1.0),
    ) -> np.ndarray:
        """An (H, W, 3) uint8 image from TinyRenderer (headless) or the GUI's OpenGL renderer.

        ``light_direction`` points from the scene toward the (directional) light."""
        view = pb.computeViewMatrix(
            list(eye_mm), list(target_mm), list(up), physicsClientId=self._id
        )
        proj = pb.computeProjectionMatrixFOV(
            fov_deg, width / height, near_mm, far_mm, physicsClientId=self._id
        )
        renderer = pb.ER_BULLET_HARDWARE_OPENGL if self.gui else pb.ER_TINY_RENDERER
        _, _, rgba, _, _ = pb.getCameraImage(
            width,
            height,
            view,
            proj,
            renderer=renderer,
            shadow=0,
            lightDirection=list(light_direction),
            physicsClientId=self._id,
        )
        image = np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))
        return np.ascontiguousarray(image[:, :, :3])

    def __getstate__(self) -> None:
        """Refused: the client is a connection id of this process's pybullet. A copy in another
        process would name (and on garbage collection disconnect) whatever client holds that
        id there."""
        raise TypeError(
            "a PhysicsClient holds a live pybullet connection and cannot be pickled or copied; "
            "pass what it simulates (configs, seeds), not the simulator"
        )

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        try:
            self.close()
        except Exception:
            pass
