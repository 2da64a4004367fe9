"""Shape from curvature: integrate the tube's centreline from base to tip (material frame).

Conventions are those of :mod:`fbg_env.ground_truth`: the curvature vector ``(c_x, c_y)`` (1/m)
points to the centre of curvature in the material frame, ``kappa = |c|`` and
``phi_b = atan2(c_y, c_x)``; the twist rate ``tau`` (rad/m) turns the material frame about the
tube axis. The frame's angular rate per unit arc is then ``u = (-c_y, c_x, tau)`` and each interval
between samples is integrated exactly as a helix of constant ``u`` (homogeneous transforms).
"""

from __future__ import annotations

import numpy as np


def _exp_so3(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (Rodrigues)."""
    angle = np.linalg.norm(omega, axis=-1)
    small = angle < 1e-12
    safe = np.where(small, 1.0, angle)
    k = omega / safe[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    cross = np.stack(
        [
            np.stack([zero, -kz, ky], -1),
            np.stack([kz, zero, -kx], -1),
            np.stack([-ky, kx, zero], -1),
        ],
        -2,
    )
    s = np.where(small, 0.0, np.sin(angle))[..., None, None]
    c = np.where(small, 0.0, 1.0 - np.cos(angle))[..., None, None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    return eye + s * cross + c * (cross @ cross)


def _helix_step(u: np.ndarray, length_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (..., 3) mm and rotation (..., 3, 3) over ``length_mm`` at constant rate ``u``
    (..., 3) rad/mm, in the frame at the start of the step."""
    theta = u * length_mm[..., None]
    rotation = _exp_so3(theta)
    angle = np.linalg.norm(theta, axis=-1)
    small = angle < 1e-9
    safe = np.where(small, 1.0, angle)
    k = theta / safe[..., None]
    # Displacement = integral_0^L R(s) e_z ds, closed form for a constant rotation rate.
    ez = np.array([0.0, 0.0, 1.0])
    kz = k[..., 2:3]
    along = kz * k  # projection of e_z on the axis
    perp = ez - along
    k_cross_ez = np.stack([k[..., 1], -k[..., 0], np.zeros_like(k[..., 0])], -1)
    a = np.where(small, 0.0, angle)
    length = length_mm[..., None]
    sin_term = np.where(
        small[..., None], length, np.sin(a)[..., None] / np.where(small, 1.0, a)[..., None] * length
    )
    cos_term = np.where(
        small[..., None],
        0.0,
        (1.0 - np.cos(a))[..., None] / np.where(small, 1.0, a)[..., None] * length,
    )
    displacement = along * length + perp * sin_term + k_cross_ez * cos_term
    displacement = np.where(small[..., None], ez * length, displacement)
    return displacement, rotation


def integrate_shape(
    curvature_per_m: np.ndarray,
    bend_direction_rad: np.ndarray,
    twist_rate_rad_per_m: np.ndarray,
    node_arc_mm: np.ndarray,
    tip_arc_mm: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Node positions (B, M, 3) and tip (B, 3), mm in the tube base frame, from node values.

    The tube starts at the origin along +z with the material frame equal to the base frame. Each
    node's strain state holds over its cell, from halfway to the previous node to halfway to the
    next (the first cell starts at the base, the last ends at ``tip_arc_mm``): the convention of
    the simulator's ground truth, whose node values are cell means.

    Args:
        curvature_per_m: (B, M) curvature magnitude, 1/m.
        bend_direction_rad: (B, M) bending-plane angle phi_b, rad.
        twist_rate_rad_per_m: (B, M) twist rate, rad/m.
        node_arc_mm: (M,) increasing arc positions of the nodes, mm.
        tip_arc_mm: arc position of the tip, mm (>= the last node).
    """
    kappa = np.atleast_2d(np.asarray(curvature_per_m, dtype=np.float64))
    phi = np.atleast_2d(np.asarray(bend_direction_rad, dtype=np.float64))
    tau = np.atleast_2d(np.asarray(twist_rate_rad_per_m, dtype=np.float64))
    arcs = np.asarray(node_arc_mm, dtype=np.float64)
    if not (kappa.shape == phi.shape == tau.shape) or kappa.shape[1] != arcs.shape[0]:
        raise ValueError(
            "curvature, bend direction and twist must share shape (B, M) with M = "
            f"len(node_arc_mm); got {kappa.shape}, {phi.shape}, {tau.shape}, {arcs.shape}"
        )
    if np.any(np.diff(arcs) <= 0) or arcs[0] < 0 or tip_arc_mm < arcs[-1]:
        raise ValueError("node_arc_mm must increase from >= 0 and end at or before tip_arc_mm")
    # Rates u = (-c_y, c_x, tau) in rad/mm.
    cx, cy = kappa * np.cos(phi), kappa * np.sin(phi)
    u = np.stack([-cy, cx, tau], axis=-1) / 1000.0  # (B, M, 3)
    middles = 0.5 * (arcs[1:] + arcs[:-1])
    before = arcs - np.concatenate([[0.0], middles])  # cell start -> node
    after = np.concatenate([middles, [float(tip_arc_mm)]]) - arcs  # node -> cell end
    batch, m = kappa.shape
    lengths = np.broadcast_to(np.column_stack([before, after]).ravel(), (batch, 2 * m))
    steps, rotations = _helix_step(np.repeat(u, 2, axis=1), lengths)
    # Frame before step i: R_0 R_1 ... R_{i-1}, by a log-depth inclusive prefix product.
    prefix = rotations.copy()
    offset = 1
    while offset < 2 * m:
        prefix[:, offset:] = prefix[:, :-offset] @ prefix[:, offset:]
        offset *= 2
    frames = np.concatenate([np.broadcast_to(np.eye(3), (batch, 1, 3, 3)), prefix[:, :-1]], 1)
    points = np.cumsum(np.einsum("bnij,bnj->bni", frames, steps), axis=1)
    return points[:, 0::2].copy(), points[:, -1].copy()
