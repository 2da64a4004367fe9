"""Ground-truth records of the scope's state: what the simulator knows and the sensor measures.

Everything here is plain numpy and immutable; nothing imports pybullet. Conventions:

* Arc length ``arc_mm`` is measured along the sensing tube from its proximal end (mm).
* The *material frame* of the tube has its z axis along the tube; x and y are fixed to the tube
  wall, so an angle around the tube (the fiber's ``theta``) is measured from x toward y.
* The *curvature vector* ``(c_x, c_y)`` (1/m) points from the tube axis toward the centre of
  curvature, in the material frame. Its norm is the curvature ``kappa`` and its direction
  ``atan2(c_y, c_x)`` the bending-plane angle ``phi_b`` (rad). A fiber at angle ``theta`` and radius
  ``r`` is then stretched by ``-kappa * r * cos(theta - phi_b)``.
* Twist rate (rad/m) is the rotation rate of the material frame about the tube axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _frozen_array(
    values: np.ndarray | list | tuple, shape_tail: tuple[int, ...], name: str
) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.shape[1:] != shape_tail and not (shape_tail == () and array.ndim == 1):
        raise ValueError(f"{name}: expected shape (N, {shape_tail}), got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class CurvatureProfile:
    """Piecewise-linear strain state of the tube along its arc length.

    Attributes:
        arc_mm: (J,) strictly increasing arc positions of the knots, mm from the proximal end.
        curvature_vector_per_m: (J, 2) curvature vector (c_x, c_y) in the material frame, 1/m.
        twist_rate_rad_per_m: (J,) rate of material twist about the tube axis, rad/m.
        axial_strain: (J,) axial (stretch) strain of the tube centreline, dimensionless.
    """

    arc_mm: np.ndarray
    curvature_vector_per_m: np.ndarray
    twist_rate_rad_per_m: np.ndarray
    axial_strain: np.ndarray

    def __post_init__(self) -> None:
        arc = _frozen_array(self.arc_mm, (), "arc_mm")
        curv = _frozen_array(self.curvature_vector_per_m, (2,), "curvature_vector_per_m")
        twist = _frozen_array(self.twist_rate_rad_per_m, (), "twist_rate_rad_per_m")
        axial = _frozen_array(self.axial_strain, (), "axial_strain")
        n = arc.shape[0]
        if n < 1 or curv.shape[0] != n or twist.shape[0] != n or axial.shape[0] != n:
            raise ValueError(
                "CurvatureProfile: arc_mm, curvature_vector_per_m, twist_rate_rad_per_m and "
                f"axial_strain need the same length >= 1, got {arc.shape}, {curv.shape}, "
                f"{twist.shape}, {axial.shape}"
            )
        if n > 1 and np.any(np.diff(arc) <= 0):
            raise ValueError("CurvatureProfile: arc_mm must be strictly increasing")
        for name, value in (
            ("arc_mm", arc),
            ("curvature_vector_per_m", curv),
            ("twist_rate_rad_per_m", twist),
            ("axial_strain", axial),
        ):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"CurvatureProfile: {name} must be finite")
        object.__setattr__(self, "arc_mm", arc)
        object.__setattr__(self, "curvature_vector_per_m", curv)
        object.__setattr__(self, "twist_rate_rad_per_m", twist)
        object.__setattr__(self, "axial_strain", axial)

    @classmethod
    def trusted(
        cls,
        arc_mm: np.ndarray,
        curvature_vector_per_m: np.ndarray,
        twist_rate_rad_per_m: np.ndarray,
        axial_strain: np.ndarray,
        frozen: bool = False,
    ) -> CurvatureProfile:
        """A profile from float64 arrays a producer has already made valid (the simulator's, every
        step), without the checks of the constructor; the arrays are frozen, not copied.
        ``frozen``: the producer has made every array read-only already (a batched producer
        freezes the arrays they are views of), so they are not touched."""
        profile = object.__new__(cls)
        fields = {
            "arc_mm": arc_mm,
            "curvature_vector_per_m": curvature_vector_per_m,
            "twist_rate_rad_per_m": twist_rate_rad_per_m,
            "axial_strain": axial_strain,
        }
        if not frozen:
            for value in fields.values():
                value.setflags(write=False)
        profile.__dict__.update(fields)  # what the frozen __setattr__ would store
        return profile

    @classmethod
    def constant(
        cls,
        length_mm: float,
        curvature_per_m: float = 0.0,
        bend_direction_rad: float = 0.0,
        twist_rate_rad_per_m: float = 0.0,
        axial_strain: float = 0.0,
    ) -> CurvatureProfile:
        """A tube of ``length_mm`` with the same strain state everywhere (a helix or an arc)."""
        c = curvature_per_m * np.array([np.cos(bend_direction_rad), np.sin(bend_direction_rad)])
        return cls.uniform(length_mm, c, twist_rate_rad_per_m, axial_strain)

    @classmethod
    def uniform(
        cls,
        length_mm: float,
        curvature_vector_per_m: np.ndarray,
        twist_rate_rad_per_m: float = 0.0,
        axial_strain: float = 0.0,
    ) -> CurvatureProfile:
        """:meth:`constant` given the curvature vector (2,) 1/m (material frame) itself."""
        c = np.asarray(curvature_vector_per_m, dtype=np.float64).reshape(2)
        return cls(
            arc_mm=np.array([0.0, float(length_mm)]),
            curvature_vector_per_m=np.stack([c, c]),
            twist_rate_rad_per_m=np.full(2, float(twist_rate_rad_per_m)),
            axial_strain=np.full(2, float(axial_strain)),
        )

    def average(
        self, lower_mm: np.ndarray, upper_mm: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean of the profile over each interval ``[lower_mm, upper_mm]`` (K,) (exact for the
        piecewise-linear profile; constant extension beyond the end knots).

        Returns ``(curvature_vector_per_m (K, 2), twist_rate_rad_per_m (K,), axial_strain (K,))``.
        """
        lower = np.asarray(lower_mm, dtype=np.float64)
        upper = np.asarray(upper_mm, dtype=np.float64)
        if lower.shape != upper.shape or np.any(upper <= lower):
            raise ValueError("average: need matching intervals with upper_mm > lower_mm")
        values = np.column_stack(
            [self.curvature_vector_per_m, self.twist_rate_rad_per_m, self.axial_strain]
        )  # (J, 4)
        # Knots extended by constant ends far outside, then the cumulative trapezoid integral.
        span = max(float(np.max(np.abs(np.concatenate([lower, upper])))), 1.0) * 2 + 1.0
        arcs = np.concatenate([[self.arc_mm[0] - span], self.arc_mm, [self.arc_mm[-1] + span]])
        vals = np.vstack([values[:1], values, values[-1:]])
        cumulative = np.concatenate(
            [np.zeros((1, 4)), np.cumsum(0.5 * (vals[1:] + vals[:-1]) * np.diff(arcs)[:, None], 0)]
        )

        def integral(x: np.ndarray) -> np.ndarray:
            index = np.clip(np.searchsorted(arcs, x, side="right") - 1, 0, len(arcs) - 2)
            dx = x - arcs[index]
            slope = (vals[index + 1] - vals[index]) / np.diff(arcs)[index][:, None]
            return cumulative[index] + vals[index] * dx[:, None] + 0.5 * slope * dx[:, None] ** 2

        mean = (integral(upper) - integral(lower)) / (upper - lower)[:, None]
        return mean[:, :2], mean[:, 2], mean[:, 3]

    def sample(self, arc_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearly interpolate the profile at ``arc_mm`` (any shape; clamped at both ends).

        Returns ``(curvature_vector_per_m (..., 2), twist_rate_rad_per_m, axial_strain)``.
        """
        query = np.asarray(arc_mm, dtype=np.float64)
        flat = query.reshape(-1)
        cx = np.interp(flat, self.arc_mm, self.curvature_vector_per_m[:, 0])
        cy = np.interp(flat, self.arc_mm, self.curvature_vector_per_m[:, 1])
        twist = np.interp(flat, self.arc_mm, self.twist_rate_rad_per_m)
        axial = np.interp(flat, self.arc_mm, self.axial_strain)
        curv = np.stack([cx, cy], axis=-1).reshape((*query.shape, 2))
        return curv, twist.reshape(query.shape), axial.reshape(query.shape)


@dataclass(frozen=True)
class Contact:
    """One contact between the tube and another body (a wall, a probe).

    Several pybullet contact points on the same link and body are merged into one contact whose
    force is their sum and whose point is their force-weighted mean.

    Attributes:
        force_n: normal contact force magnitude, N.
        point_world_mm: (3,) contact point on the tube surface, world frame, mm.
        normal_world: (3,) unit normal, pointing from the other body toward the tube.
        force_world_n: (3,) total force on the tube, normal plus friction, world frame, N.
        arc_mm: location of the contact along the tube, mm from its proximal end.
        link_index: index of the tube segment touched (0 = most proximal).
        body: name of the other body.
    """

    force_n: float
    point_world_mm: np.ndarray
    normal_world: np.ndarray
    arc_mm: float
    link_index: int
    body: str
    force_world_n: np.ndarray


@dataclass(frozen=True)
class GroundTruth:
    """The scope's true state, sampled at the fiber's sensing nodes.

    Attributes:
        node_arc_mm: (M,) arc positions of the sensing nodes along the tube, mm.
        node_positions_base_mm: (M, 3) node positions in the tube base frame, mm.
        node_positions_world_mm: (M, 3) node positions in the world frame, mm.
        curvature_vector_per_m: (M, 2) curvature vector in the material frame, 1/m: the mean over
            each node's cell (from halfway to the previous node to halfway to the next; the
            first from the base, the last to the tip), so that integrating the node values cell
            by cell reproduces the tube's total turning.
        curvature_per_m: (M,) curvature magnitude, 1/m.
        bend_direction_rad: (M,) bending-plane angle phi_b in the material frame, rad.
        twist_rate_rad_per_m: (M,) material twist rate, rad/m.
        axial_strain: (M,) axial strain of the centreline, dimensionless.
        tip_position_world_mm: (3,) distal end of the tube, world frame, mm.
        tip_position_base_mm: (3,) distal end of the tube, tube base frame, mm.
        tip_orientation_world: (4,) quaternion (x, y, z, w) of the tip's material frame, world.
        base_position_world_mm: (3,) proximal end of the tube, world frame, mm.
        base_orientation_world: (4,) quaternion (x, y, z, w) of the tube base frame in the world.
        contacts: every contact on the tube, largest force first.
        profile: the full piecewise strain state the node values were sampled from.
        time_s: simulated time, s.
    """

    node_arc_mm: np.ndarray
    node_positions_base_mm: np.ndarray
    node_positions_world_mm: np.ndarray
    curvature_vector_per_m: np.ndarray
    curvature_per_m: np.ndarray
    bend_direction_rad: np.ndarray
    twist_rate_rad_per_m: np.ndarray
    axial_strain: np.ndarray
    tip_position_world_mm: np.ndarray
    tip_position_base_mm: np.ndarray
    tip_orientation_world: np.ndarray
    base_position_world_mm: np.ndarray
    base_orientation_world: np.ndarray
    contacts: tuple[Contact, ...]
    profile: CurvatureProfile
    time_s: float

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                frozen = np.array(value, dtype=np.float64)
                frozen.setflags(write=False)
                object.__setattr__(self, name, frozen)

    @classmethod
    def trusted(
        cls, known_finite: bool | None = None, frozen: bool = False, **fields
    ) -> GroundTruth:
        """A record from float64 arrays its producer made (the simulator's, every step): frozen
        in place, not copied. ``known_finite``: whether every value is finite, when the
        producer has checked it (what :meth:`is_finite` then returns). ``frozen``: the producer
        has made every array read-only already (a batched producer freezes the arrays they are
        views of), so they are not touched."""
        truth = object.__new__(cls)
        fields.pop("_known_finite", None)  # a record rebuilt from another's vars() checks anew
        if known_finite is not None:
            truth.__dict__["_known_finite"] = bool(known_finite)
        if not frozen:
            for value in fields.values():
                if isinstance(value, np.ndarray):
                    value.setflags(write=False)
        truth.__dict__.update(fields)  # what the frozen __setattr__ would store, field by field
        return truth

    @property
    def num_nodes(self) -> int:
        return int(self.node_arc_mm.shape[0])

    @property
    def dominant_contact(self) -> Contact | None:
        """The contact with the largest normal force, or None without contact."""
        return self.contacts[0] if self.contacts else None

    @property
    def total_contact_force_n(self) -> float:
        return float(sum(c.force_n for c in self.contacts))

    @property
    def max_contact_force_n(self) -> float:
        return float(self.contacts[0].force_n) if self.contacts else 0.0

    def is_finite(self) -> bool:
        """True when every array and every contact force is finite."""
        known = self.__dict__.get("_known_finite")
        if known is not None:
            return known
        arrays = [v.ravel() for v in vars(self).values() if isinstance(v, np.ndarray)]
        return bool(np.isfinite(np.concatenate(arrays)).all()) and contacts_are_finite(
            self.contacts
        )


def contacts_are_finite(contacts: tuple[Contact, ...]) -> bool:
    """True when every contact's force (N) and point (mm) are finite."""
    return all(
        math.isfinite(value) for c in contacts for value in (c.force_n, *c.point_world_mm.tolist())
    )
