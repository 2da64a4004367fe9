"""One instant of contact on the tube: per-element forces and their generalised terms.

Both contact models (:mod:`fbg_env.sim.sdf_contact`, the default, and the pybullet-mesh
reference :mod:`fbg_env.sim.mesh_contact`) produce a :class:`ContactState`. The chain's implicit
solve uses its generalised force, stiffness and damping
(:meth:`fbg_env.sim.scope.ScopeChain.apply_torques`); ground truth, the probe's force loop and the
insertion drive read its element forces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from fbg_env.sim.ground_truth import Contact


@dataclass(frozen=True)
class ContactState:
    """Contact elements in touch (A of them) and what they do to the chain (2N joints).

    Attributes:
        body_names: names of the bodies the elements may touch; ``body`` indexes them.
        body: (A,) index into ``body_names`` of each element's body.
        segment: (A,) chain segment of each element (-1: the stub fixed to the base).
        arc_mm: (A,) arc position of each element, mm from the proximal end.
        point_world_mm: (A, 3) contact point on the tube surface, world, mm.
        normal_world: (A, 3) unit normal, from the other body toward the tube.
        depth_mm: (A,) indentation of each element, mm.
        normal_force_n: (A,) normal force magnitude, N: the wall's elastic reaction at the
            element's indentation (what a quasi-static measurement sees; the viscous part that
            acts while the tube moves is in ``force_world_n``).
        force_world_n: (A, 3) total force on the tube (normal with damping, plus friction),
            world, N.
        torque: (2N,) generalised force of the elements on the joints, mN*mm.
        stiffness: (2N, 2N) -d torque / d q (mN*mm/rad), or None without contact.
        damping: (2N, 2N) -d torque / d qdot (mN*mm*s/rad), or None.
        engine_applies: pybullet itself applies these forces (the mesh reference); the chain
            then only predicts them in its solve instead of applying them as joint torques.
    """

    body_names: tuple[str, ...]
    body: np.ndarray
    segment: np.ndarray
    arc_mm: np.ndarray
    point_world_mm: np.ndarray
    normal_world: np.ndarray
    depth_mm: np.ndarray
    normal_force_n: np.ndarray
    force_world_n: np.ndarray
    torque: np.ndarray
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    engine_applies: bool = False

    @classmethod
    def empty(
        cls, dof: int, body_names: tuple[str, ...] = (), engine_applies: bool = False
    ) -> ContactState:
        """No element in touch."""
        none = np.zeros(0)
        return cls(
            body_names=body_names,
            body=np.zeros(0, dtype=np.int64),
            segment=np.zeros(0, dtype=np.int64),
            arc_mm=none,
            point_world_mm=np.zeros((0, 3)),
            normal_world=np.zeros((0, 3)),
            depth_mm=none,
            normal_force_n=none,
            force_world_n=np.zeros((0, 3)),
            torque=np.zeros(dof),
            engine_applies=engine_applies,
        )

    @property
    def in_contact(self) -> bool:
        return self.arc_mm.shape[0] > 0

    def force_on(self, body_name: str) -> float:
        """Total normal force (N) between the tube and ``body_name``."""
        if body_name not in self.body_names:
            return 0.0
        mask = self.body == self.body_names.index(body_name)
        return float(self.normal_force_n[mask].sum())

    def depth_on(self, body_name: str) -> float | None:
        """Deepest indentation (mm) into ``body_name``, or None without contact."""
        if body_name not in self.body_names:
            return None
        mask = self.body == self.body_names.index(body_name)
        return float(self.depth_mm[mask].max()) if np.any(mask) else None

    def axial_resistance_n(self, axis: np.ndarray) -> float:
        """Force (N) with which the contacts push the tube back along unit ``axis``."""
        return axial_resistance(self.force_world_n, axis) if self.in_contact else 0.0

    def contacts(self, merge_gap_mm: float) -> tuple[Contact, ...]:
        """Elements merged into contacts, largest normal force first: one per touching body
        and run of elements no more than ``merge_gap_mm`` apart along the tube."""
        if not self.in_contact:
            return ()
        values, indices = merged_contacts(
            self.body, self.arc_mm, self.segment, self.normal_force_n, self.point_world_mm,
            self.normal_world, self.force_world_n, merge_gap_mm,
        )  # fmt: skip
        return contacts_from_rows(self.body_names, values, indices)


def contacts_from_rows(
    body_names: tuple[str, ...], values: np.ndarray, indices: np.ndarray
) -> tuple[Contact, ...]:
    """The :class:`Contact` records of the rows :func:`merged_contacts` returns (bodies named
    from ``body_names``), in their order; the arrays are views of ``values``."""
    return tuple(
        Contact(
            force_n=total,
            point_world_mm=row[2:5],
            normal_world=row[5:8],
            arc_mm=arc,
            link_index=link,
            body=body_names[body],
            force_world_n=row[8:11],
        )
        for row, total, arc, (link, body) in zip(
            values, values[:, 0].tolist(), values[:, 1].tolist(), indices.tolist(), strict=True
        )
    )


@numba.njit(cache=True)
def merge_runs(
    order: np.ndarray,
    body: np.ndarray,
    arc: np.ndarray,
    segment: np.ndarray,
    force: np.ndarray,
    point: np.ndarray,
    normal: np.ndarray,
    force_world: np.ndarray,
    gap: float,
):
    """Per run of elements (in ``order``: by body, then arc; a new run where the body changes or
    the arc jumps by more than ``gap`` mm): total force, force-weighted point, unit normal and
    arc, segment of the largest element, body, and summed world force."""
    count = order.shape[0]
    starts = [0]
    for k in range(1, count):
        a, b = order[k - 1], order[k]
        if body[a] != body[b] or arc[b] - arc[a] > gap:
            starts.append(k)
    runs = len(starts)
    starts.append(count)
    total = np.zeros(runs)
    mean_point = np.zeros((runs, 3))
    mean_normal = np.zeros((runs, 3))
    mean_arc = np.zeros(runs)
    main = np.zeros(runs, dtype=np.int64)
    run_body = np.zeros(runs, dtype=np.int64)
    run_force = np.zeros((runs, 3))
    for r in range(runs):
        biggest = -1.0
        for k in range(starts[r], starts[r + 1]):
            e = order[k]
            f = force[e]
            total[r] += f
            mean_arc[r] += f * arc[e]
            for i in range(3):
                mean_point[r, i] += f * point[e, i]
                mean_normal[r, i] += f * normal[e, i]
                run_force[r, i] += force_world[e, i]
            if f > biggest:
                biggest = f
                main[r] = max(segment[e], 0)
                run_body[r] = body[e]
        if total[r] > 0.0:
            mean_arc[r] /= total[r]
            norm = 0.0
            for i in range(3):
                mean_point[r, i] /= total[r]
                norm += mean_normal[r, i] ** 2
            norm = max(np.sqrt(norm), 1e-12)
            for i in range(3):
                mean_normal[r, i] /= norm
    return total, mean_point, mean_normal, mean_arc, main, run_body, run_force


@numba.njit(cache=True)
def merged_contacts(
    body: np.ndarray,
    arc: np.ndarray,
    segment: np.ndarray,
    force: np.ndarray,
    point: np.ndarray,
    normal: np.ndarray,
    force_world: np.ndarray,
    gap: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The contacts of :meth:`ContactState.contacts` in one call: the elements ordered by body,
    then arc (stable, as ``np.lexsort((arc, body))``), merged by :func:`merge_runs`, the runs
    with a positive force kept, largest first (stable). Returns per contact (C, 11) float64
    rows (force N, arc mm, point (3,) mm, unit normal (3,), world force (3,) N) and (C, 2)
    int64 rows (segment of the largest element, body)."""
    by_arc = np.argsort(arc, kind="mergesort")
    order = by_arc[np.argsort(body[by_arc], kind="mergesort")]
    total, mean_point, mean_normal, mean_arc, main, run_body, run_force = merge_runs(
        order, body, arc, segment, force, point, normal, force_world, gap
    )
    kept = np.flatnonzero(total > 0.0)
    kept = kept[np.argsort(-total[kept], kind="mergesort")]
    values = np.empty((kept.shape[0], 11))
    indices = np.empty((kept.shape[0], 2), dtype=np.int64)
    for c in range(kept.shape[0]):
        r = kept[c]
        values[c, 0] = total[r]
        values[c, 1] = mean_arc[r]
        for i in range(3):
            values[c, 2 + i] = mean_point[r, i]
            values[c, 5 + i] = mean_normal[r, i]
            values[c, 8 + i] = run_force[r, i]
        indices[c, 0] = main[r]
        indices[c, 1] = run_body[r]
    return values, indices


@numba.njit(cache=True)
def axial_resistance(force_world_n: np.ndarray, axis: np.ndarray) -> float:
    """Force (N) with which element forces (A, 3) N push the tube back along unit ``axis``:
    minus their sum's component along it (summed element by element, then x, y, z: the single
    and the batched substep both call this, so they agree to the last bit)."""
    total = np.zeros(3)
    for e in range(force_world_n.shape[0]):
        for d in range(3):
            total[d] += force_world_n[e, d]
    return -(total[0] * axis[0] + total[1] * axis[1] + total[2] * axis[2])
