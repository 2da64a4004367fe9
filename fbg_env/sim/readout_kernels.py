"""Compiled kernels of the simulator's ground-truth read-out (:meth:`ScopeSimulator.ground_truth`).

:func:`scope_readout` goes in one call from the joint angles and the base pose to every
kinematic quantity of the read-out: the chain's frames, the centreline points at the sensing
nodes and the tip (tube base frame and world), the piece strains, the knot values of their
piecewise-constant profile, the nodes' cell means, the curvature magnitudes and the tip's
orientation. It runs the compiled functions the separate calls ran
(:func:`~fbg_env.sim.chain_kinematics.chain_frames`,
:func:`~fbg_env.sim.contact_kernels.element_centres`, the piece strains) and numba's ``np.dot``,
which calls the BLAS numpy calls, so its values are the numpy read-out's to the last bit
(``tests/fbg_env/test_step_fast_paths.py`` holds them equal); only the bending directions stay
in numpy, whose SIMD ``arctan2`` rounds differently from libm's.
:func:`batched_readout` runs it and the merged contacts
(:func:`merged_wall_and_sheath_contacts`) for many scopes in one call (the native vector env).
Units: rad, mm, 1/m, rad/m, N.
"""

from __future__ import annotations

import numba
import numpy as np

from fbg_env.sim.chain_kinematics import _piece_strains, chain_frames
from fbg_env.sim.contact_kernels import element_centres, wall_and_sheath_contact
from fbg_env.sim.contact_state import merged_contacts
from fbg_env.utils.rotations import quaternion_of

#: Columns of a merged-contact value row (:func:`~fbg_env.sim.contact_state.merged_contacts`).
CONTACT_VALUES = 11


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


@numba.njit(cache=True)
def scope_readout(
    q: np.ndarray,
    offsets_mm: np.ndarray,
    piece_length_mm: np.ndarray,
    segment: np.ndarray,
    along_mm: np.ndarray,
    arc_mm: np.ndarray,
    node_average: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
) -> tuple:
    """The kinematic read-out of one scope: :func:`chain_readout` of ``q`` (its arguments up
    to ``arc_mm``), then with the (M, N) cell-average map ``node_average`` and the base pose
    (``base_position`` (3,) mm, ``base_rotation`` (3, 3), world).

    Returns the points (M + 1, 3) mm in the tube base frame and in the world; the piece strains
    (N, 3); the knot curvature (2N, 2) and twist (2N,); the node cell-mean curvature (M, 2)
    1/m, its magnitude (M,) 1/m and the cell-mean twist (M,) rad/m; the tip orientation
    quaternion (4,) (x, y, z, w) in the world; whether all of these are finite (a sum of
    finite values that overflowed would count as not finite).
    """
    points, last_frame, strains, knot_curvature, knot_twist, finite = chain_readout(
        q, offsets_mm, piece_length_mm, segment, along_mm, arc_mm
    )
    means = np.dot(node_average, strains)
    m = means.shape[0]
    curvature = np.empty((m, 2))
    magnitude = np.empty(m)
    twist = np.empty(m)
    for i in range(m):
        curvature[i, 0] = means[i, 0]
        curvature[i, 1] = means[i, 1]
        magnitude[i] = np.hypot(means[i, 0], means[i, 1])
        twist[i] = means[i, 2]
        if not np.isfinite(magnitude[i] + twist[i]):
            finite = False
    world = np.dot(points, base_rotation.T.copy()) + base_position
    for i in range(world.shape[0]):
        if not np.isfinite(
            world[i, 0] + world[i, 1] + world[i, 2] + points[i, 0] + points[i, 1] + points[i, 2]
        ):
            finite = False
    tip_orientation = quaternion_of(np.dot(base_rotation, last_frame))
    if not np.isfinite(tip_orientation.sum()):
        finite = False
    return (
        points, world, strains, knot_curvature, knot_twist, curvature, magnitude, twist,
        tip_orientation, finite,
    )  # fmt: skip


@numba.njit(cache=True)
def batched_readout(
    active: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    offsets_mm: np.ndarray,
    piece_length_mm: np.ndarray,
    segment: np.ndarray,
    along_mm: np.ndarray,
    arc_mm: np.ndarray,
    node_average: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    base_speed: np.ndarray,
    segment_all: np.ndarray,
    along_all: np.ndarray,
    arc_all: np.ndarray,
    weight_all: np.ndarray,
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
    field_of: np.ndarray,
    merge_gap_mm: float,
) -> tuple:
    """:func:`scope_readout` and the merged contacts (:func:`merged_wall_and_sheath_contacts`,
    a read-out: no look-ahead, no matrices) of each scope of ``active`` (rows of the (B, ...)
    arrays), in one call.

    ``q``, ``qd`` (B, 2N) rad, rad/s; ``offsets_mm`` to ``node_average``: the chain's
    arguments of :func:`scope_readout`; base pose rows (B, 3) mm and (B, 3, 3), base speed rows
    (B, 2) (insertion mm/s, roll rad/s); ``segment_all`` to ``weight_all``: the contact
    elements (E,), tube ``radius`` mm; per scope, whether it has a wall, the wall grids, grid
    origins, inverse spacings, wall (offset, entry, axis) rows, minimum depths, whether it has
    a sheath, sheath (entry, axis) rows, (radius, end depth) and contact laws (as
    :class:`~fbg_env.sim.batched.BatchedPhysics` holds them); ``field_of`` (B, 3) each scope's
    body index of the kernel's sheath, wall and point fields.

    Returns :func:`scope_readout`'s values stacked (B, ...) per scope, then the contacts: value
    rows (B, E, 11) and index rows (B, E, 2) of which the first ``counts`` (B,) hold each
    scope's contacts, largest first, and whether each scope's contact forces and points (the
    value columns 0 and 2-4 of its rows) are all finite (B,)
    (:func:`~fbg_env.sim.ground_truth.contacts_are_finite` of its contacts).
    """
    count = q.shape[0]
    points_per_scope, nodes = arc_mm.shape[0], node_average.shape[0]
    pieces, num_elements = piece_length_mm.shape[0], arc_all.shape[0]
    points = np.zeros((count, points_per_scope, 3))
    world = np.zeros((count, points_per_scope, 3))
    strains = np.zeros((count, pieces, 3))
    knot_curvature = np.zeros((count, 2 * pieces, 2))
    knot_twist = np.zeros((count, 2 * pieces))
    curvature = np.zeros((count, nodes, 2))
    magnitude = np.zeros((count, nodes))
    twist = np.zeros((count, nodes))
    orientation = np.zeros((count, 4))
    finite = np.zeros(count, dtype=np.bool_)
    values = np.zeros((count, num_elements, CONTACT_VALUES))
    indices = np.zeros((count, num_elements, 2), dtype=np.int64)
    counts = np.zeros(count, dtype=np.int64)
    contacts_finite = np.ones(count, dtype=np.bool_)
    for k in range(active.shape[0]):
        b = active[k]
        out = scope_readout(
            q[b], offsets_mm, piece_length_mm, segment, along_mm, arc_mm, node_average,
            base_position[b], base_rotation[b],
        )  # fmt: skip
        points[b], world[b], strains[b], knot_curvature[b], knot_twist[b] = out[:5]
        curvature[b], magnitude[b], twist[b], orientation[b], finite[b] = out[5:]
        rows, index_rows = merged_wall_and_sheath_contacts(
            field_of[b], merge_gap_mm, q[b], qd[b], offsets_mm, segment_all, along_all,
            arc_all, weight_all, base_position[b], base_rotation[b], base_speed[b, 0],
            base_speed[b, 1], 0.0, 0.0, radius, has_wall[b], grids[b], origin[b], inv_h[b],
            wall[b, 0], wall[b, 1], wall[b, 2], wall_min_depth[b], has_sheath[b], sheath[b, 0],
            sheath[b, 1], sheath_size[b, 0], sheath_size[b, 1], laws[b], False,
        )  # fmt: skip
        n = rows.shape[0]
        counts[b] = n
        values[b, :n] = rows
        indices[b, :n] = index_rows
        for r in range(n):
            for column in (0, 2, 3, 4):
                if not np.isfinite(rows[r, column]):
                    contacts_finite[b] = False
    return (
        points, world, strains, knot_curvature, knot_twist, curvature, magnitude, twist,
        orientation, finite, values, indices, counts, contacts_finite,
    )  # fmt: skip
