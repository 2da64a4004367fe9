"""Kinematics of the segment chain, pure numpy: joint angles -> shape, frames and strain profile.

The tube of length L is cut into N pieces (8 mm on the stiff shaft, 4 mm on the bending section
by default). Joint j sits at the middle ``s_j`` of piece j and carries two revolute joints: a
rotation about the local x axis by ``a_j`` followed by one about the new y axis by ``b_j``
(``q = [a_0, b_0, a_1, b_1, ...]``). A joint's rotation stands for the curvature of its piece
``[s_j - l_j/2, s_j + l_j/2]`` (midpoint rule), which makes the joint polygon of a uniform bend
lie on the arc within O((l kappa)^2). The tendon bends the y joints: a positive bend turns the
tube toward +x of its material frame, i.e. bending direction phi_b = 0.
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.sim.ground_truth import CurvatureProfile
from fbg_env.sim.scope_config import ScopeConfig

#: Half-width (mm) of the linear step between two pieces of the chain's strain profile.
PROFILE_EDGE_MM = 1e-3


class ChainKinematics:
    """Forward kinematics of a :class:`ScopeConfig` chain in the tube base frame (mm)."""

    def __init__(self, config: ScopeConfig) -> None:
        self.config = config
        pieces = np.asarray(config.piece_lengths_mm())
        self.num_joints = len(pieces)
        #: Length of the tube piece each joint's rotation stands for, mm.
        self.piece_length_mm = pieces
        self.joint_arc_mm = np.cumsum(pieces) - pieces / 2.0
        # Segment j spans from joint j to joint j+1 (the last one to the tip).
        self.segment_end_mm = np.append(self.joint_arc_mm[1:], config.tube_length_mm)
        self.segment_length_mm = self.segment_end_mm - self.joint_arc_mm
        #: Distance from each joint to the previous one (the first: from the tube base), mm.
        self.joint_offsets_mm = np.diff(np.concatenate([[0.0], self.joint_arc_mm]))
        self._knots = self.profile_knots_mm
        if np.any(np.diff(self._knots) <= 0.0):
            raise ValueError(f"every piece must be longer than {2 * PROFILE_EDGE_MM} mm")
        self._knots.setflags(write=False)
        self._zero_axial = np.zeros(2 * self.num_joints)
        self._zero_axial.setflags(write=False)

    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) mm and orientations (N, 3, 3) of the segment frames at each joint."""
        positions, _, rotations = self.joint_axes(q)
        return positions, rotations

    def joint_axes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions (N, 3) mm, joint axes (2N, 3) and segment frames (N, 3, 3), base frame.

        Axis 2j is joint j's x axis (in the parent segment's frame), axis 2j+1 its y axis after
        the x rotation: the directions about which the generalised torques act.
        """
        q = self._check_q(q)
        return chain_frames(q, self.joint_offsets_mm)

    def point_jacobians(
        self, q: np.ndarray, segments: np.ndarray, points_mm: np.ndarray
    ) -> np.ndarray:
        """Jacobians (K, 3, 2N) of points ``points_mm`` (K, 3) fixed to ``segments`` (K,), in the
        tube base frame (see :func:`point_jacobians`)."""
        positions, axes, _ = self.joint_axes(q)
        return point_jacobians(np.repeat(positions, 2, axis=0), axes, segments, points_mm)

    def generalized_forces(
        self, q: np.ndarray, segments: np.ndarray, points_mm: np.ndarray, forces: np.ndarray
    ) -> np.ndarray:
        """Joint torques (2N,) J^T F of point ``forces`` (K, 3) at ``points_mm`` on ``segments``."""
        jac = self.point_jacobians(q, segments, points_mm)
        return np.einsum("kdi,kd->i", jac, forces)

    def locate(self, arc_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment (K,) int64 holding each arc position (-1: the stub before joint 0, fixed to
        the base) and the distance (K,) mm past that segment's joint (past the base for the
        stub)."""
        arc = np.asarray(arc_mm, dtype=np.float64).reshape(-1)
        segment = (np.searchsorted(self.joint_arc_mm, arc, side="right") - 1).astype(np.int64)
        start = np.where(segment >= 0, self.joint_arc_mm[np.clip(segment, 0, None)], 0.0)
        return segment, arc - start

    def points_at(
        self, arc_mm: np.ndarray, positions: np.ndarray, rotations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centreline points (K, 3) mm and material frames (K, 3, 3) at arc positions ``arc_mm``."""
        arc = np.asarray(arc_mm, dtype=np.float64).reshape(-1)
        if np.any(arc < 0) or np.any(arc > self.config.tube_length_mm + 1e-9):
            raise ValueError(f"arc_mm must lie in [0, {self.config.tube_length_mm}] mm")
        seg, along = self.locate(arc)
        before = seg < 0
        seg_c = np.clip(seg, 0, None)
        frames = rotations[seg_c].copy()
        points = positions[seg_c] + frames[:, :, 2] * along[:, None]
        if np.any(before):
            frames[before] = np.eye(3)
            points[before] = np.stack(
                [np.zeros(before.sum()), np.zeros(before.sum()), arc[before]], axis=-1
            )
        return points, frames

    def piece_strains(self, q: np.ndarray) -> np.ndarray:
        """Curvature vector (c_x, c_y) 1/m and twist rate rad/m of each joint's piece (N, 3):
        the rotation vector of the joint's rotation over the piece's length."""
        q = self._check_q(q)
        return _piece_strains(q, self.piece_length_mm)

    def profile(self, q: np.ndarray) -> CurvatureProfile:
        """The strain profile of the chain: one knot per joint, in 1/m and rad/m."""
        return self.profile_of(self.piece_strains(q))

    def profile_of(self, strains: np.ndarray) -> CurvatureProfile:
        """The piecewise-constant profile of :meth:`piece_strains` ``strains`` (N, 3)."""
        # Piecewise constant over each joint's piece: two knots per piece, PROFILE_EDGE_MM inside
        # its ends, so linear interpolation steps between pieces.
        values = np.asarray(strains, dtype=np.float64)
        if values.shape != (self.num_joints, 3) or not np.isfinite(values).all():
            raise ValueError(
                f"profile_of: expected finite strains of shape ({self.num_joints}, 3), got "
                f"{values.shape}"
            )
        twice = np.repeat(values, 2, axis=0)
        return self.profile_of_knots(
            np.ascontiguousarray(twice[:, :2]), np.ascontiguousarray(twice[:, 2])
        )

    def profile_of_knots(
        self, curvature_per_m: np.ndarray, twist_rad_per_m: np.ndarray, frozen: bool = False
    ) -> CurvatureProfile:
        """The profile of knot values a producer has made valid: finite, contiguous float64
        curvature (2N, 2) 1/m and twist (2N,) rad/m, each piece's value twice (the arrays are
        frozen, not copied; :meth:`profile_of` checks and builds them). ``frozen``: the two
        arrays are read-only already (:meth:`CurvatureProfile.trusted
        <fbg_env.sim.ground_truth.CurvatureProfile.trusted>`)."""
        return CurvatureProfile.trusted(
            self._knots, curvature_per_m, twist_rad_per_m, self._zero_axial, frozen=frozen
        )

    @property
    def profile_knots_mm(self) -> np.ndarray:
        """Arc positions (2N,) of the profile's knots, mm."""
        ends = np.concatenate([[0.0], np.cumsum(self.piece_length_mm)])
        return np.column_stack([ends[:-1] + PROFILE_EDGE_MM, ends[1:] - PROFILE_EDGE_MM]).ravel()

    def segment_of_arc(self, arc_mm: float) -> int:
        """Index of the segment holding arc position ``arc_mm`` (0 for the proximal stub)."""
        return max(int(self.locate(np.array([arc_mm]))[0][0]), 0)

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (2 * self.num_joints,):
            raise ValueError(f"q: expected shape ({2 * self.num_joints},), got {q.shape}")
        return q


def point_jacobians(
    joint_positions_mm: np.ndarray,
    joint_axes: np.ndarray,
    segments: np.ndarray,
    points_mm: np.ndarray,
) -> np.ndarray:
    """Jacobians (K, 3, 2N) of points fixed to ``segments`` (K,) of a chain whose 2N revolute
    axes ``joint_axes`` (2N, 3) pass through ``joint_positions_mm`` (2N, 3), any common frame.

    Column i is ``axis_i x (p - p_i)`` (mm/rad) for the joints proximal to the point's segment
    (joint j's two axes belong to segment j), zero for the others (a segment of -1, the stub
    fixed to the base, has none); ``J^T F`` is then the generalised torque of a force F at the
    point.
    """
    return _point_jacobians(
        np.ascontiguousarray(joint_positions_mm, dtype=np.float64),
        np.ascontiguousarray(joint_axes, dtype=np.float64),
        np.ascontiguousarray(segments, dtype=np.int64),
        np.ascontiguousarray(points_mm, dtype=np.float64).reshape(-1, 3),
    )


@numba.njit(cache=True)
def chain_frames(
    q: np.ndarray, offsets_mm: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions (N, 3) mm, axes (2N, 3) and segment frames (N, 3, 3) of joint angles
    ``q`` (2N,) rad for joints ``offsets_mm`` (N,) apart along the tube (compiled kernel)."""
    n = offsets_mm.shape[0]
    positions = np.empty((n, 3))
    axes = np.empty((2 * n, 3))
    rotations = np.empty((n, 3, 3))
    r = np.eye(3)
    p = np.zeros(3)
    for j in range(n):
        for i in range(3):
            p[i] += r[i, 2] * offsets_mm[j]
        ca, sa = np.cos(q[2 * j]), np.sin(q[2 * j])
        cb, sb = np.cos(q[2 * j + 1]), np.sin(q[2 * j + 1])
        for i in range(3):
            axes[2 * j, i] = r[i, 0]
            # r @ rot_x(a): columns y, z rotate about x.
            y = r[i, 1] * ca + r[i, 2] * sa
            z = -r[i, 1] * sa + r[i, 2] * ca
            r[i, 1] = y
            r[i, 2] = z
            axes[2 * j + 1, i] = y
            # (r @ rot_x) @ rot_y(b): columns z, x rotate about y.
            x = r[i, 0] * cb - r[i, 2] * sb
            z2 = r[i, 0] * sb + r[i, 2] * cb
            r[i, 0] = x
            r[i, 2] = z2
        positions[j] = p
        rotations[j] = r
    return positions, axes, rotations


@numba.njit(cache=True)
def _piece_strains(q: np.ndarray, piece_length_mm: np.ndarray) -> np.ndarray:
    n = piece_length_mm.shape[0]
    out = np.empty((n, 3))
    for j in range(n):
        ca, sa = np.cos(q[2 * j]), np.sin(q[2 * j])
        cb, sb = np.cos(q[2 * j + 1]), np.sin(q[2 * j + 1])
        # R = rot_x(a) @ rot_y(b)
        r00, r01, r02 = cb, 0.0, sb
        r10, r11, r12 = sa * sb, ca, -sa * cb
        r20, r21, r22 = -ca * sb, sa, ca * cb
        cos_angle = min(max((r00 + r11 + r22 - 1.0) / 2.0, -1.0), 1.0)
        angle = np.arccos(cos_angle)
        sin_angle = np.sin(angle)
        scale = 0.5 if sin_angle < 1e-9 else angle / (2.0 * sin_angle)
        wx, wy, wz = (r21 - r12) * scale, (r02 - r20) * scale, (r10 - r01) * scale
        per_m = 1000.0 / piece_length_mm[j]
        out[j, 0] = wy * per_m  # curvature toward +x: rotation about +y
        out[j, 1] = -wx * per_m
        out[j, 2] = wz * per_m
    return out


@numba.njit(cache=True)
def _point_jacobians(
    joint_positions: np.ndarray, joint_axes: np.ndarray, segments: np.ndarray, points: np.ndarray
) -> np.ndarray:
    k_count = points.shape[0]
    dof = joint_axes.shape[0]
    out = np.zeros((k_count, 3, dof))
    for k in range(k_count):
        last = min(2 * segments[k] + 2, dof)
        for i in range(last):
            lx = points[k, 0] - joint_positions[i, 0]
            ly = points[k, 1] - joint_positions[i, 1]
            lz = points[k, 2] - joint_positions[i, 2]
            ax, ay, az = joint_axes[i, 0], joint_axes[i, 1], joint_axes[i, 2]
            out[k, 0, i] = ay * lz - az * ly
            out[k, 1, i] = az * lx - ax * lz
            out[k, 2, i] = ax * ly - ay * lx
    return out
