"""Compiled kernel of the simulator's ground-truth read-out (:meth:`ScopeSimulator.ground_truth`).

One call goes from the joint angles to every kinematic quantity of the read-out that involves no
matrix product: the chain's frames, the centreline points at the sensing nodes and the tip, the
piece strains and the knot values of their piecewise-constant profile. It runs the same compiled
functions the separate calls ran (:func:`~fbg_env.sim.chain_kinematics.chain_frames`,
:func:`~fbg_env.sim.contact_kernels.element_centres`, the piece strains), so its values are the
same to the last bit; it saves the dispatch and boxing of four calls and the numpy steps between
them. The matrix products of the read-out (cell means, world frame) stay in numpy, whose BLAS
sums in its own order. Units: rad, mm, 1/m, rad/m.
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.sim.chain_kinematics import _piece_strains, chain_frames
from fbg_env.sim.contact_kernels import element_centres, wall_and_sheath_contact
from fbg_env.sim.contact_state import merged_contacts


@numba.njit(cache=True)
def chain_readout(
    q: np.ndarray,
    offsets_mm: np.ndarray,
    piece_length_mm: np.ndarray,
    segment: np.ndarray,
    along_mm: np.ndarray,
    arc_mm: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The kinematic read-out of joint angles ``q`` (2N,) rad of a chain with joints
    ``offsets_mm`` (N,) apart and pieces ``piece_length_mm`` (N,) long.

    Returns the centreline points (K, 3) mm, tube base frame, at the arc positions ``arc_mm``
    (K,) (``segment`` and ``along_mm`` from :meth:`ChainKinematics.locate`); the frame (3, 3) of
    the last segment; the piece strains (N, 3) (c_x, c_y 1/m, twist rad/m); the profile's knot
    values, each piece's strains twice (:meth:`ChainKinematics.profile_of`): curvature (2N, 2)
    1/m and twist (2N,) rad/m; and whether every strain is finite.
    """
    positions, _, rotations = chain_frames(q, offsets_mm)
    origin = np.zeros(3)
    identity = np.eye(3)
    points = element_centres(positions, rotations, segment, along_mm, arc_mm, origin, identity)
    strains = _piece_strains(q, piece_length_mm)
    n = strains.shape[0]
    curvature = np.empty((2 * n, 2))
    twist = np.empty(2 * n)
    finite = True
    for j in range(n):
        for k in (2 * j, 2 * j + 1):
            curvature[k, 0] = strains[j, 0]
            curvature[k, 1] = strains[j, 1]
            twist[k] = strains[j, 2]
        for d in range(3):
            if not np.isfinite(strains[j, d]):
                finite = False
    last_frame = rotations[n - 1].copy()
    return points, last_frame, strains, curvature, twist, finite


@numba.njit(cache=True)
def merged_wall_and_sheath_contacts(
    field_of: np.ndarray,
    merge_gap_mm: float,
    q: np.ndarray,
    qd: np.ndarray,
    offsets: np.ndarray,
    segment_all: np.ndarray,
    along_all: np.ndarray,
    arc_all: np.ndarray,
    weight_all: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    insertion_speed: float,
    roll_rate: float,
    lookahead_s: float,
    gap: float,
    radius: float,
    has_wall: bool,
    values: np.ndarray,
    origin: np.ndarray,
    inv_h: float,
    wall_offset: np.ndarray,
    wall_entry: np.ndarray,
    wall_axis: np.ndarray,
    wall_min_depth: float,
    has_sheath: bool,
    sheath_entry: np.ndarray,
    sheath_axis: np.ndarray,
    sheath_radius: float,
    sheath_end: float,
    laws: np.ndarray,
    matrices: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The contacts of the chain with one gridded wall and one sheath, merged, in one call:
    :func:`~fbg_env.sim.contact_kernels.wall_and_sheath_contact` (its arguments after the
    first two; a read-out: no look-ahead, no matrices) followed by
    :func:`~fbg_env.sim.contact_state.merged_contacts` of its elements, whose field index is
    ``field_of[which]``, merged over ``merge_gap_mm``. Returns the latter's float and int rows:
    the values of ``ContactState.contacts`` without the state in between."""
    which, index, surface, normal, _, f_n, force, _, _, _ = wall_and_sheath_contact(
        q, qd, offsets, segment_all, along_all, arc_all, weight_all, base_position,
        base_rotation, insertion_speed, roll_rate, lookahead_s, gap, radius, has_wall, values,
        origin, inv_h, wall_offset, wall_entry, wall_axis, wall_min_depth, has_sheath,
        sheath_entry, sheath_axis, sheath_radius, sheath_end, laws, matrices,
    )  # fmt: skip
    return merged_contacts(
        field_of[which], arc_all[index], segment_all[index], f_n, surface, normal, force,
        merge_gap_mm,
    )  # fmt: skip
