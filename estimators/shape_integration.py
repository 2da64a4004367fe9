"""Shape from curvature: integrate the tube's centreline from base to tip (material frame).

Conventions are those of :mod:`fbg_env.sim.ground_truth`: the curvature vector ``(c_x, c_y)`` (1/m)
points to the centre of curvature in the material frame, ``kappa = |c|`` and
``phi_b = atan2(c_y, c_x)``; the twist rate ``tau`` (rad/m) turns the material frame about the
tube axis. The frame's angular rate per unit arc is then ``u = (-c_y, c_x, tau)`` and each interval
between samples is integrated exactly as a helix of constant ``u`` (homogeneous transforms).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _integrate(u: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Points (B, S, 3) mm at the ends of steps ``lengths`` (S,) mm, each a helix of constant
    rate ``u`` (B, S, 3) rad/mm, composed base to tip (compiled kernel)."""
    batch, count = u.shape[0], u.shape[1]
    out = np.empty((batch, count, 3))
    frame = np.empty((3, 3))
    step_rot = np.empty((3, 3))
    step_disp = np.empty(3)
    for b in range(batch):
        frame[:] = 0.0
        frame[0, 0] = frame[1, 1] = frame[2, 2] = 1.0
        px = py = pz = 0.0
        for s in range(count):
            length = lengths[s]
            tx, ty, tz = u[b, s, 0] * length, u[b, s, 1] * length, u[b, s, 2] * length
            angle = np.sqrt(tx * tx + ty * ty + tz * tz)
            if angle < 1e-9:
                step_rot[:] = 0.0
                step_rot[0, 0] = step_rot[1, 1] = step_rot[2, 2] = 1.0
                step_disp[0], step_disp[1], step_disp[2] = 0.0, 0.0, length
            else:
                kx, ky, kz = tx / angle, ty / angle, tz / angle
                sn, cs = np.sin(angle), 1.0 - np.cos(angle)
                # Rodrigues: I + sin K + (1 - cos) K^2, K the cross matrix of the unit axis.
                step_rot[0, 0] = 1.0 - cs * (ky * ky + kz * kz)
                step_rot[0, 1] = -sn * kz + cs * kx * ky
                step_rot[0, 2] = sn * ky + cs * kx * kz
                step_rot[1, 0] = sn * kz + cs * kx * ky
                step_rot[1, 1] = 1.0 - cs * (kx * kx + kz * kz)
                step_rot[1, 2] = -sn * kx + cs * ky * kz
                step_rot[2, 0] = -sn * ky + cs * kx * kz
                step_rot[2, 1] = sn * kx + cs * ky * kz
                step_rot[2, 2] = 1.0 - cs * (kx * kx + ky * ky)
                # Displacement = integral_0^L R(s) e_z ds for a constant rotation rate: the
                # part of e_z along the axis moves straight, the rest turns about it.
                sin_term = sn / angle * length
                cos_term = cs / angle * length
                step_disp[0] = kz * kx * length - kz * kx * sin_term + ky * cos_term
                step_disp[1] = kz * ky * length - kz * ky * sin_term - kx * cos_term
                step_disp[2] = kz * kz * length + (1.0 - kz * kz) * sin_term
            for i in range(3):
                moved = frame[i, 0] * step_disp[0] + frame[i, 1] * step_disp[1]
                moved += frame[i, 2] * step_disp[2]
                if i == 0:
                    px += moved
                elif i == 1:
                    py += moved
                else:
                    pz += moved
            out[b, s, 0], out[b, s, 1], out[b, s, 2] = px, py, pz
            # frame <- frame @ step_rot, in place row by row (no temporary per step).
            for i in range(3):
                f0, f1, f2 = frame[i, 0], frame[i, 1], frame[i, 2]
                for j in range(3):
                    frame[i, j] = f0 * step_rot[0, j] + f1 * step_rot[1, j] + f2 * step_rot[2, j]
    return out


@numba.njit(cache=True)
def integrate_nodes(
    kappa: np.ndarray, phi: np.ndarray, tau: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Node positions (B, M, 3) and tip (B, 3) mm of node values (B, M) (1/m, rad, rad/m) over
    cell halves ``lengths`` (2M,) mm: node i's rate holds over halves 2i and 2i + 1."""
    batch, m = kappa.shape
    u = np.empty((batch, 2 * m, 3))
    for b in range(batch):
        for i in range(m):
            # Rates u = (-c_y, c_x, tau) in rad/mm.
            ux = -kappa[b, i] * np.sin(phi[b, i]) / 1000.0
            uy = kappa[b, i] * np.cos(phi[b, i]) / 1000.0
            uz = tau[b, i] / 1000.0
            for half in (2 * i, 2 * i + 1):
                u[b, half, 0], u[b, half, 1], u[b, half, 2] = ux, uy, uz
    points = _integrate(u, lengths)
    nodes = np.empty((batch, m, 3))
    tip = np.empty((batch, 3))
    for b in range(batch):
        for i in range(m):
            nodes[b, i] = points[b, 2 * i]
        tip[b] = points[b, 2 * m - 1]
    return nodes, tip


class ShapeIntegrator:
    """:func:`integrate_shape` for one fixed node layout (the cell lengths computed once).

    Args:
        node_arc_mm: (M,) increasing arc positions of the nodes, mm (>= 0).
        tip_arc_mm: arc position of the tip, mm (>= the last node).
    """

    def __init__(self, node_arc_mm: np.ndarray, tip_arc_mm: float) -> None:
        arcs = np.asarray(node_arc_mm, dtype=np.float64)
        if arcs.ndim != 1 or arcs.shape[0] < 1:
            raise ValueError(f"node_arc_mm must have shape (M,), got {arcs.shape}")
        if np.any(np.diff(arcs) <= 0) or arcs[0] < 0 or tip_arc_mm < arcs[-1]:
            raise ValueError("node_arc_mm must increase from >= 0 and end at or before tip_arc_mm")
        middles = 0.5 * (arcs[1:] + arcs[:-1])
        before = arcs - np.concatenate([[0.0], middles])  # cell start -> node
        after = np.concatenate([middles, [float(tip_arc_mm)]]) - arcs  # node -> cell end
        self.num_nodes = int(arcs.shape[0])
        self._lengths = np.ascontiguousarray(np.column_stack([before, after]).ravel())

    @property
    def cell_lengths_mm(self) -> np.ndarray:
        """(2M,) lengths of the cell halves, mm: node i's values hold over halves 2i, 2i + 1
        (what :func:`integrate_nodes` integrates over)."""
        return self._lengths

    def __call__(
        self,
        curvature_per_m: np.ndarray,
        bend_direction_rad: np.ndarray,
        twist_rate_rad_per_m: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (B, M, 3) and tip (B, 3), mm in the tube base frame, of (B, M) (or
        (M,)) curvature (1/m), bending direction (rad) and twist rate (rad/m)."""
        kappa = np.atleast_2d(np.asarray(curvature_per_m, dtype=np.float64))
        phi = np.atleast_2d(np.asarray(bend_direction_rad, dtype=np.float64))
        tau = np.atleast_2d(np.asarray(twist_rate_rad_per_m, dtype=np.float64))
        if not (kappa.shape == phi.shape == tau.shape) or kappa.shape[1] != self.num_nodes:
            raise ValueError(
                "curvature, bend direction and twist must share shape (B, M) with M = "
                f"len(node_arc_mm); got {kappa.shape}, {phi.shape}, {tau.shape}, "
                f"({self.num_nodes},)"
            )
        return integrate_nodes(
            np.ascontiguousarray(kappa), np.ascontiguousarray(phi), np.ascontiguousarray(tau),
            self._lengths,
        )  # fmt: skip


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
    the simulator's ground truth, whose node values are cell means. For many calls on one layout,
    :class:`ShapeIntegrator` computes the cells once.

    Args:
        curvature_per_m: (B, M) curvature magnitude, 1/m.
        bend_direction_rad: (B, M) bending-plane angle phi_b, rad.
        twist_rate_rad_per_m: (B, M) twist rate, rad/m.
        node_arc_mm: (M,) increasing arc positions of the nodes, mm.
        tip_arc_mm: arc position of the tip, mm (>= the last node).
    """
    integrator = ShapeIntegrator(node_arc_mm, tip_arc_mm)
    return integrator(curvature_per_m, bend_direction_rad, twist_rate_rad_per_m)
