"""What surrounds the scope: free space, the paper's probe platform, or a kidney.

A scene places the tube base (``entry_position_mm``, ``entry_rotation``: the tube base frame at
zero insertion and roll; insertion moves along its z axis) and adds its bodies to the physics
client. Scenes never import pybullet; they talk to :class:`~fbg_env.physics_client.PhysicsClient`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from fbg_env.anatomy.sdf_grid import SdfGrid
from fbg_env.sim.contact_fields import SheathField, SphereField, WallField
from fbg_env.sim.contact_state import ContactState
from fbg_env.sim.physics_client import PhysicsClient
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.tissue import PROBE_LAW, SHEATH_LAW, WALL_LAW, ContactLaw
from fbg_env.utils.rotations import frame_with_z

#: (stiffness N/m, damping N*s/m) of pybullet contact with the scene's bodies (mesh reference).
MeshCompliance = tuple[float, float]

#: Colour of the target marker.
TARGET_RGBA = (0.1, 0.8, 0.2, 0.9)

#: Bumped whenever the wall meshes are generated differently (invalidates cached OBJ files).
MESH_FORMAT_VERSION = 2


class Scene:
    """Free space: no obstacles; the tube base at the origin, inserted along +z."""

    name = "free"

    def __init__(self) -> None:
        self.entry_position_mm = np.zeros(3)
        self.entry_rotation = np.eye(3)

    def build(self, client: PhysicsClient, mesh_contact: MeshCompliance | None = None) -> None:
        """Add this scene's bodies to ``client`` (called once per simulator). With
        ``mesh_contact`` they collide in pybullet with that compliance (the mesh reference
        contact); without, they are visual only and touch the tube through
        :meth:`contact_fields`."""

    def contact_fields(self) -> tuple:
        """What the tube can touch now, as :mod:`fbg_env.sim.contact_fields` fields."""
        return ()

    def reset(self) -> None:
        """Return the scene's own moving parts to their initial state."""

    def before_substep(
        self, client: PhysicsClient, timestep_s: float, contact: ContactState
    ) -> None:
        """Drive the scene's actuated bodies for one physics substep (``contact``: the tube's
        contact at its start)."""

    def snapshot(self) -> object:
        """The scene's own moving state (to roll a step back)."""
        return None

    def restore(self, client: PhysicsClient, snapshot: object) -> None:
        """Undo to a :meth:`snapshot`."""


#: Alias: the base scene is free space.
FreeSpaceScene = Scene


class ProbeScene(Scene):
    """The paper's data-collection platform: a spherical probe presses on the tube.

    While it presses (:meth:`engage`) the probe is force-controlled, like the robot arm and force
    sensor of the paper's platform, and taken as an ideal force loop: once it touches the tube
    it presses with exactly the commanded force, a dead load at the closest point of the tube's
    axis (:class:`~fbg_env.contact_fields.SphereField` with ``force_n``). The probe body follows
    the tube each substep so that its indentation is the one ``law`` gives for that force (at
    most ``max_speed_mm_s``), so that :meth:`hold` turns it into a fixed fixture without a jump in
    force: from then on it is a rigid sphere with ``law`` (the paper's dynamic tests), which the
    tube may press into or leave. The elastic chain balances the contact (the simulator tests
    check the force and the moment balance).

    Args:
        probe_radius_mm: radius of the spherical probe tip, mm.
        friction: Coulomb friction of the probe tip (a textured fixture holds its contact point).
        max_travel_mm: the probe never advances further than this from where it engaged, mm.
        max_speed_mm_s: fastest probe motion, mm/s.
        law: the probe's point-contact law (its friction is replaced by ``friction``).
    """

    name = "probe"

    def __init__(
        self,
        probe_radius_mm: float = 1.5,
        friction: float = 1.0,
        max_travel_mm: float = 40.0,
        max_speed_mm_s: float = 10.0,
        law: ContactLaw = PROBE_LAW,
    ):
        super().__init__()
        if friction < 0 or max_travel_mm <= 0 or not max_speed_mm_s > 0:
            raise ValueError("friction must be >= 0, max_travel_mm and max_speed_mm_s > 0")
        if probe_radius_mm <= 0:
            raise ValueError(f"probe_radius_mm must be > 0, got {probe_radius_mm}")
        if not isinstance(law, ContactLaw):
            raise ValueError(f"law: expected a ContactLaw, got {type(law).__name__}")
        self.friction = float(friction)
        self.max_travel_mm = float(max_travel_mm)
        self.max_speed_mm_s = float(max_speed_mm_s)
        self.probe_radius_mm = float(probe_radius_mm)
        self.law = ContactLaw(**{**vars(law), "friction": self.friction})
        self._start = np.zeros(3)
        self._active = False
        self._holding = False
        self._force_n = 0.0
        self._position = np.zeros(3)
        self._direction = np.array([1.0, 0.0, 0.0])
        self._measured_force_n = 0.0
        self._attached = False
        self._parked = np.array([0.0, 500.0, 0.0])

    def build(self, client: PhysicsClient, mesh_contact: MeshCompliance | None = None) -> None:
        if mesh_contact is not None:
            raise ValueError("ProbeScene supports the SDF contact only (contact='sdf')")
        client.add_sphere_body("probe", self.probe_radius_mm, (0.9, 0.7, 0.1, 1.0), collide=False)
        self.reset()
        client.set_body_pose("probe", self._parked)

    def contact_fields(self) -> tuple:
        if not self._active:
            return ()
        force = None if self._holding else self._force_n
        field = SphereField(
            "probe", self.law, self._position, self.probe_radius_mm, force, self._attached
        )
        return (field,)

    def reset(self) -> None:
        self._active = False
        self._attached = False
        self._holding = False
        self._force_n = 0.0
        self._measured_force_n = 0.0

    def engage(
        self,
        client: PhysicsClient,
        surface_point_mm: np.ndarray,
        direction: np.ndarray,
        force_n: float,
        standoff_mm: float = 0.2,
    ) -> None:
        """Start pressing with ``force_n`` (N) along unit ``direction`` onto ``surface_point_mm``
        (the point of the tube surface the probe aims at, world, mm)."""
        if not 0.0 <= force_n <= 5.0:
            raise ValueError(f"force_n must be in [0, 5] N, got {force_n}")
        d = np.asarray(direction, dtype=np.float64)
        norm = np.linalg.norm(d)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError("direction must be a finite non-zero 3-vector")
        self._direction = d / norm
        self._position = np.asarray(surface_point_mm, dtype=np.float64) - self._direction * (
            self.probe_radius_mm + standoff_mm
        )
        self._start = self._position.copy()
        self._force_n = float(force_n)
        self._active = True
        self._attached = False
        self._holding = False
        client.set_body_pose("probe", self._position)

    def hold(self) -> None:
        """Stop the force loop: the probe stays where it is (a fixture the tube may press into
        or leave, as in the paper's dynamic tests); its contact force is still measured."""
        self._holding = True

    def snapshot(self) -> object:
        return (
            self._position.copy(),
            self._start.copy(),
            self._direction.copy(),
            self._active,
            self._force_n,
            self._measured_force_n,
            self._holding,
            self._attached,
        )

    def restore(self, client: PhysicsClient, snapshot: object) -> None:
        (
            position,
            start,
            direction,
            self._active,
            self._force_n,
            self._measured_force_n,
            self._holding,
            self._attached,
        ) = snapshot  # type: ignore[misc]
        self._position, self._start, self._direction = position.copy(), start.copy(), direction
        client.set_body_pose("probe", self._position if self._active else self._parked)

    def release(self, client: PhysicsClient) -> None:
        self._active = False
        client.set_body_pose("probe", self._parked)

    @property
    def commanded_force_n(self) -> float:
        return self._force_n if self._active else 0.0

    @property
    def measured_force_n(self) -> float:
        return self._measured_force_n

    def before_substep(
        self, client: PhysicsClient, timestep_s: float, contact: ContactState
    ) -> None:
        if not self._active:
            return
        self._measured_force_n = contact.force_on("probe")
        if self._holding:
            return
        # Follow the tube: keep the indentation the law gives for the commanded force.
        depth = contact.depth_on("probe")
        self._attached = self._attached or depth is not None
        max_step = self.max_speed_mm_s * timestep_s
        wanted = self.law.depth_for_load(self._force_n)
        step = max_step if depth is None else float(np.clip(wanted - depth, -max_step, max_step))
        travel = (self._position - self._start) @ self._direction
        step = float(np.clip(step, -travel, self.max_travel_mm - travel))
        self._position = self._position + self._direction * step
        client.set_body_pose("probe", self._position)


class KidneyScene(Scene):
    """Procedural kidney collecting systems (see :mod:`fbg_env.anatomy`).

    The tube touches each anatomy's wall through its signed distance, sampled on a grid of
    ``sdf_spacing_mm`` (:class:`~fbg_env.contact_fields.WallField`, law ``wall_law``), and the
    access sheath as an analytic tube (``sheath_law``); the wall meshes are for pictures (and
    for the pybullet-mesh reference contact). One or more anatomies are built into the world
    once, side by side ``spacing_mm`` apart along x; :meth:`select` puts the scope at the entry
    of one of them (so an environment can randomise the anatomy per episode without rebuilding
    the world). The tube starts in the ureter with its tip ``tip_start_mm`` before the
    ureteropelvic junction; insertion pushes it along the ureter.

    Args:
        anatomies: one :class:`~fbg_env.anatomy.KidneyAnatomy` or a sequence of them.
        voxel_mm: resolution of the wall mesh, mm.
        tube_length_mm: length of the tube, to place its base, mm.
        tip_start_mm: distance of the tip behind the ureteropelvic junction at zero insertion, mm.
        sheath_end_mm: the ureteral access sheath ends this far before the junction, mm. Its
            tip sits in the proximal ureter (15 mm below the UPJ by default), so the bending
            section deflects in the compliant ureter and pelvis, not inside the rigid sheath.
        spacing_mm: distance between the anatomies' origins in the world, mm.
        mesh_dir: where meshes and distance grids are cached (default: a folder in the system
            temp dir).
        wall_law: contact law of the collecting-system wall (:data:`fbg_env.tissue.WALL_LAW`).
        sheath_law: contact law of the access sheath (:data:`fbg_env.tissue.SHEATH_LAW`).
        sdf_spacing_mm: node spacing of the wall's distance grid, mm.
        visual_meshes: load the wall and sheath meshes into the world (for rendering, and
            needed by ``contact="mesh"``). Without them (data generation with SDF contact) a
            new anatomy costs its distance grid only, not its surface mesh as well.
    """

    name = "kidney"

    def __init__(
        self,
        anatomies,
        voxel_mm: float = 0.75,
        tube_length_mm: float = ScopeConfig.tube_length_mm,
        tip_start_mm: float = 5.0,
        sheath_end_mm: float = 15.0,
        spacing_mm: float = 300.0,
        mesh_dir: str | os.PathLike | None = None,
        wall_law: ContactLaw = WALL_LAW,
        sheath_law: ContactLaw = SHEATH_LAW,
        sdf_spacing_mm: float = 0.5,
        visual_meshes: bool = True,
    ) -> None:
        super().__init__()
        self.visual_meshes = bool(visual_meshes)
        if voxel_mm <= 0:
            raise ValueError(f"voxel_mm must be > 0, got {voxel_mm}")
        if sheath_end_mm < 0 or spacing_mm <= 0 or not sdf_spacing_mm > 0:
            raise ValueError("sheath_end_mm must be >= 0, spacing_mm and sdf_spacing_mm > 0")
        for name, law in (("wall_law", wall_law), ("sheath_law", sheath_law)):
            if not isinstance(law, ContactLaw):
                raise ValueError(f"{name}: expected a ContactLaw, got {type(law).__name__}")
        self.wall_law = wall_law
        self.sheath_law = sheath_law
        self.sdf_spacing_mm = float(sdf_spacing_mm)
        self._grids: list[SdfGrid] = []
        self._fields: dict[int, tuple] = {}
        self.anatomies = tuple(anatomies) if isinstance(anatomies, (list, tuple)) else (anatomies,)
        if not self.anatomies:
            raise ValueError("KidneyScene needs at least one anatomy")
        self.voxel_mm = float(voxel_mm)
        self.tube_length_mm = float(tube_length_mm)
        self.tip_start_mm = float(tip_start_mm)
        self.sheath_end_mm = float(sheath_end_mm)
        self.offsets_mm = np.array([[i * spacing_mm, 0.0, 0.0] for i in range(len(self.anatomies))])
        self.mesh_dir = (
            Path(mesh_dir) if mesh_dir else Path(tempfile.gettempdir()) / "fbg_env_meshes"
        )
        self.anatomy_index = 0
        self.target_index = 0
        self._target_cache: tuple[tuple[int, int], np.ndarray] | None = None
        self._client: PhysicsClient | None = None
        self._place_entry()

    # ------------------------------------------------------------------ selection
    @property
    def anatomy(self):
        """The active anatomy (in its own frame; add :attr:`offset_mm` for the world)."""
        return self.anatomies[self.anatomy_index]

    @property
    def offset_mm(self) -> np.ndarray:
        return self.offsets_mm[self.anatomy_index]

    @property
    def targets_mm(self) -> np.ndarray:
        """Targets of the active anatomy, world frame, mm."""
        return np.asarray(self.anatomy.targets_mm) + self.offset_mm

    @property
    def target_mm(self) -> np.ndarray:
        """The active target, world frame, mm (read-only)."""
        key = (self.anatomy_index, self.target_index)
        if self._target_cache is None or self._target_cache[0] != key:
            target = self.targets_mm[self.target_index]
            target.setflags(write=False)
            self._target_cache = (key, target)
        return self._target_cache[1]

    def signed_distance(self, points_world_mm: np.ndarray) -> np.ndarray:
        """Distance (mm) of world points to the active anatomy's wall, negative in the lumen."""
        return self.anatomy.signed_distance(np.asarray(points_world_mm) - self.offset_mm)

    def reset(self) -> None:
        """After the world's state is restored: put the target marker back on the active
        target (the restored state holds the marker where the world was saved)."""
        if self._client is not None:
            self._client.set_body_pose("target", self.target_mm)

    def select(self, anatomy_index: int, target_index: int) -> None:
        """Make anatomy ``anatomy_index`` and its target ``target_index`` the active ones."""
        if not 0 <= anatomy_index < len(self.anatomies):
            raise ValueError(
                f"anatomy index must be in [0, {len(self.anatomies)}), got {anatomy_index}"
            )
        count = len(self.anatomies[anatomy_index].targets_mm)
        if not 0 <= target_index < count:
            raise ValueError(f"target index must be in [0, {count}), got {target_index}")
        self.anatomy_index = int(anatomy_index)
        self.target_index = int(target_index)
        self._place_entry()
        if self._client is not None:
            self._client.set_body_pose("target", self.target_mm)

    def _place_entry(self) -> None:
        axis = np.asarray(self.anatomy.entry_axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        self.entry_rotation = frame_with_z(axis)
        entry = np.asarray(self.anatomy.entry_point_mm, dtype=np.float64) + self.offset_mm
        self.entry_position_mm = entry - axis * (self.tube_length_mm + self.tip_start_mm)

    # ------------------------------------------------------------------ building
    def mesh_paths(self, anatomy) -> tuple[Path, Path]:
        """The wall of ``anatomy`` as two OBJ files (sheath, kidney), in the anatomy's frame,
        generated once per anatomy and voxel size (cached on disk).

        The ureter up to ``sheath_end_mm`` before the ureteropelvic junction is lined by a
        ureteral access sheath: a polygonal tube of the ureter's radius, which collides far more
        cheaply than a fine mesh of the same tube; the rest is the collecting system, meshed from
        the anatomy's signed distance.
        """
        from fbg_env.anatomy.meshing import mesh_cache_path, surface_mesh, tube_mesh, write_obj

        key = {
            "anatomy": anatomy.to_dict(),
            "sheath_end_mm": self.sheath_end_mm,
            "mesh_format": MESH_FORMAT_VERSION,
        }
        base = mesh_cache_path(key, self.voxel_mm, self.mesh_dir)
        sheath_path = base.with_name(base.stem + "_sheath.obj")
        kidney_path = base.with_name(base.stem + "_kidney.obj")
        if not (sheath_path.exists() and kidney_path.exists()):
            lower, upper = anatomy.bounds_mm()
            vertices, faces = surface_mesh(anatomy.signed_distance, lower, upper, self.voxel_mm)
            axis = np.asarray(anatomy.entry_axis, dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            entry = np.asarray(anatomy.entry_point_mm, dtype=np.float64)
            depth = (vertices - entry) @ axis  # mm past the ureteropelvic junction
            in_sheath = depth[faces].max(axis=1) < -self.sheath_end_mm
            sheath = tube_mesh(
                entry - axis * (anatomy.ureter_length_mm + 5.0),
                entry - axis * self.sheath_end_mm,
                anatomy.ureter_radius_mm,
            )
            self.mesh_dir.mkdir(parents=True, exist_ok=True)
            write_obj(sheath_path, *sheath)
            write_obj(kidney_path, vertices, faces[~in_sheath])
        return sheath_path, kidney_path

    def distance_grid(self, anatomy) -> SdfGrid:
        """The signed distance of ``anatomy``'s collecting system (anatomy frame), sampled from
        just before the sheath's end on (the sheath lines the ureter below), cached on disk."""
        lower, upper = anatomy.bounds_mm()
        axis = np.asarray(anatomy.entry_axis, dtype=np.float64)
        if not np.allclose(axis, [0.0, 0.0, 1.0]):
            raise ValueError("KidneyScene expects anatomies entered along +z")
        lower = lower.copy()
        lower[2] = max(lower[2], float(anatomy.entry_point_mm[2]) - self.sheath_end_mm - 3.0)
        key = {"anatomy": anatomy.to_dict(), "lower": lower.tolist(), "upper": upper.tolist()}
        return SdfGrid.cached(
            key, anatomy.signed_distance, lower, upper, self.sdf_spacing_mm, self.mesh_dir
        )

    def contact_fields(self) -> tuple:
        cached = self._fields.get(self.anatomy_index)
        if cached is None:
            cached = self._fields[self.anatomy_index] = self._make_fields(self.anatomy_index)
        return cached

    def _make_fields(self, i: int) -> tuple:
        anatomy = self.anatomies[i]
        axis = np.asarray(anatomy.entry_axis, dtype=np.float64)
        entry = np.asarray(anatomy.entry_point_mm, dtype=np.float64) + self.offsets_mm[i]
        sheath = SheathField(
            f"sheath{i}", self.sheath_law, entry, axis, anatomy.ureter_radius_mm,
            -self.sheath_end_mm,
        )  # fmt: skip
        wall = WallField(
            f"kidney{i}", self.wall_law, self._grids[i], self.offsets_mm[i], entry, axis,
            -self.sheath_end_mm,
        )  # fmt: skip
        return (sheath, wall)

    def build(self, client: PhysicsClient, mesh_contact: MeshCompliance | None = None) -> None:
        self._grids = [self.distance_grid(anatomy) for anatomy in self.anatomies]
        if mesh_contact is not None and not self.visual_meshes:
            raise ValueError("mesh contact needs the wall meshes: KidneyScene(visual_meshes=True)")
        meshed = self.anatomies if self.visual_meshes else ()
        for i, (anatomy, offset) in enumerate(zip(meshed, self.offsets_mm, strict=False)):
            sheath_path, kidney_path = self.mesh_paths(anatomy)
            for name, path, rgba in (
                (f"sheath{i}", sheath_path, (0.6, 0.6, 0.65, 0.3)),
                (f"kidney{i}", kidney_path, (0.85, 0.55, 0.55, 0.35)),
            ):
                collide = mesh_contact is not None
                client.add_static_mesh(name, path, rgba=rgba, position_mm=offset, collide=collide)
                if mesh_contact is not None:
                    stiffness, damping = mesh_contact
                    friction = self.wall_law.friction  # as the first version: one friction
                    client.set_contact_softness(name, [-1], stiffness, damping, friction)
        client.add_marker("target", 1.5, TARGET_RGBA)
        client.set_body_pose("target", self.target_mm)
        self._client = client
