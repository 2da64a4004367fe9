"""Tissue contact from signed distance fields, checked against closed forms and the mechanics.

No Gym involved. The oracles are written out here: the contact law's formula, the flat-wall
force of a straight tube, the analytic anatomy field, beam theory for a point load, and the
moment balance of the elastic chain at equilibrium.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.sim.contact_state import ContactState
from fbg_env.sim.scenes import KidneyScene, ProbeScene, Scene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.sdf_contact import SdfContact
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator
from fbg_env.sim.tissue import PROBE_LAW, SHEATH_LAW, WALL_LAW, ContactLaw


@dataclass(frozen=True)
class PlaneField:
    """Tissue beyond the plane ``x = x_wall`` (world): a test field, duck-typed like the
    package's own (the simulator asks each field in turn for one it does not know)."""

    name: str
    law: ContactLaw
    x_wall: float
    point_contact = False

    def depth_normal(self, centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        normal = np.zeros_like(centres)
        normal[:, 0] = -1.0
        return centres[:, 0] + radius - self.x_wall, normal


class PlaneScene(Scene):
    """Free space with a flat tissue wall at ``x = x_wall``."""

    def __init__(self, x_wall: float, law: ContactLaw = WALL_LAW) -> None:
        super().__init__()
        self.field = PlaneField("wall", law, x_wall)

    def contact_fields(self) -> tuple:
        return (self.field,)


# ----------------------------------------------------------------------------- the law itself
#: A law whose cubic coefficient is not 1 (WALL_LAW's stiffening depth is 1 mm, where 1 / c = c).
_STIFFENING_2MM = ContactLaw(stiffness=0.02, stiffening_depth_mm=2.0)


@pytest.mark.parametrize("law", [WALL_LAW, SHEATH_LAW, PROBE_LAW, _STIFFENING_2MM])
def test_law_follows_its_formula_and_inverts(law: ContactLaw) -> None:
    depth = np.array([-1.0, 0.0, 0.1, 0.5, 1.0, 2.0, 3.0])
    cubic = 0.0 if math.isinf(law.stiffening_depth_mm) else 1.0 / law.stiffening_depth_mm**2
    expected = np.where(depth > 0, law.stiffness * depth * (1 + cubic * depth**2), 0.0)
    np.testing.assert_allclose(law.load(depth), expected, rtol=1e-12)
    slope = (law.load(depth + 1e-6) - law.load(depth - 1e-6)) / 2e-6
    inside = depth > 1e-3
    np.testing.assert_allclose(law.load_stiffness(depth)[inside], slope[inside], rtol=1e-5)
    for load in (1e-3, 0.05, 0.3):
        assert law.load(law.depth_for_load(load)) == pytest.approx(load, rel=1e-9)
    assert law.depth_for_load(0.0) == 0.0
    # Out of contact (at or short of the wall) the law has no stiffness.
    np.testing.assert_array_equal(law.load_stiffness(np.array([-1.0, 0.0])), [0.0, 0.0])


def test_wall_law_gives_way_by_millimetres_at_tenths_of_a_newton() -> None:
    # The design facts: a few tenths of a newton over a tube-length contact of ~8 mm indents
    # the wall by millimetres, and the wall stiffens beyond its 1 mm thickness.
    depths = [WALL_LAW.depth_for_load(force / 8.0) for force in (0.3, 0.5, 1.0)]
    assert 1.0 < depths[0] < depths[1] < depths[2] < 3.0
    assert WALL_LAW.load_stiffness(2.0) > 5 * WALL_LAW.load_stiffness(0.1)


def test_law_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="stiffness"):
        ContactLaw(stiffness=0.0)
    with pytest.raises(ValueError, match="friction"):
        ContactLaw(stiffness=1.0, friction=-0.1)
    with pytest.raises(ValueError, match="expected a number"):
        ContactLaw(stiffness="soft")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^ContactLaw.stiffness: must be finite$"):
        ContactLaw(stiffness=math.inf)
    with pytest.raises(ValueError, match="load"):
        WALL_LAW.depth_for_load(-1.0)


# ----------------------------------------------------------------------------- the model
def test_straight_tube_on_a_flat_wall_carries_the_closed_form_force() -> None:
    """Every element of a straight tube indented ``d`` by a flat wall: the total is the law's
    line load times the tube length plus the tip cap (one tube radius)."""
    config = ScopeConfig()
    model = SdfContact(config)
    depth = 0.8
    field = PlaneField("wall", WALL_LAW, config.tube_radius_mm - depth)
    q = np.zeros(2 * model.kinematics.num_joints)
    state = model.evaluate((field,), q, q, np.zeros(3), np.eye(3))
    length = config.tube_length_mm + config.tube_radius_mm
    expected = WALL_LAW.flat_wall_force_n(depth, length)
    assert state.normal_force_n.sum() == pytest.approx(expected, rel=1e-9)
    assert state.contacts(2 * config.tube_radius_mm)[0].force_n == pytest.approx(expected)
    # At rest there is no friction: the total force points along the wall normal.
    np.testing.assert_allclose(state.force_world_n.sum(axis=0), [-expected, 0.0, 0.0], atol=1e-12)


def test_contact_stiffness_and_damping_are_the_derivatives_of_the_normal_forces() -> None:
    """The solve's contact stiffness is J_n^T k J_n and its damping has the normal part
    J_n^T c J_n: check both against finite differences of the elements' normal forces."""
    config = ScopeConfig()
    model = SdfContact(config)
    frictionless = ContactLaw(**{**vars(WALL_LAW), "friction": 0.0})
    field = PlaneField("wall", frictionless, 6.0)
    dof = 2 * model.kinematics.num_joints
    q = np.zeros(dof)
    q[1::2] = 0.08  # a bend toward +x, into the wall
    zero = np.zeros(dof)
    state = model.evaluate((field,), q, zero, np.zeros(3), np.eye(3))
    assert state.in_contact and state.stiffness is not None
    rng = np.random.default_rng(3)
    direction = rng.normal(0.0, 1.0, dof)
    step = 1e-6
    moved = model.evaluate((field,), q + step * direction, zero, np.zeros(3), np.eye(3))
    assert moved.arc_mm.shape == state.arc_mm.shape
    # d (sum_e f_e * (J_n,e . direction)) / ds = -direction^T K direction (mN*mm, f in N)
    rows = state.stiffness @ direction
    change = (moved.normal_force_n - state.normal_force_n) / step  # N per unit step
    # Project on the normal rows: J_n^T change = -K direction.
    j_n = _normal_rows(model, state, q)
    scale = np.abs(rows).max()
    np.testing.assert_allclose(1000.0 * j_n.T @ change, -rows, rtol=1e-3, atol=1e-5 * scale)
    # Normal damping: force falls with the normal speed at rate relaxation * k.
    qd = 1e-3 * direction
    moving = model.evaluate((field,), q, qd, np.zeros(3), np.eye(3))
    applied = -np.einsum("kd,kd->k", moving.force_world_n, -moving.normal_world)
    resting = -np.einsum("kd,kd->k", state.force_world_n, -state.normal_world)
    expected = -state.damping @ qd
    np.testing.assert_allclose(
        1000.0 * j_n.T @ (applied - resting), expected, atol=1e-4 * np.abs(expected).max()
    )


def _normal_rows(model: SdfContact, state: ContactState, q: np.ndarray) -> np.ndarray:
    """J_n (A, 2N): normal components of the elements' point Jacobians (finite differences of
    the elements' surface points, independent of the compiled kernel)."""
    from fbg_env.sim.chain_kinematics import chain_frames

    dof = q.shape[0]
    rows = np.zeros((state.arc_mm.shape[0], dof))
    base = model.frames(q, np.zeros(3), np.eye(3))[3]
    index = np.searchsorted(model.element_arc_mm, state.arc_mm)
    for i in range(dof):
        dq = np.zeros(dof)
        dq[i] = 1e-7
        moved = model.frames(q + dq, np.zeros(3), np.eye(3))[3]
        velocity = (moved[index] - base[index]) / 1e-7
        rows[:, i] = np.einsum("kd,kd->k", velocity, state.normal_world)
    assert chain_frames is not None
    return rows


def test_compiled_kernel_agrees_with_the_fields_themselves() -> None:
    scene = KidneyScene(sample_kidney(np.random.default_rng(4)))
    sim = ScopeSimulator(scene=scene)
    fields = scene.contact_fields()
    rng = np.random.default_rng(5)
    points = scene.entry_position_mm + rng.uniform(-6, 6, (400, 3)) + [0, 0, 110.0]
    depth, normal, body = sim.contact_model.depths(fields, points)
    radius = sim.config.tube_radius_mm
    reference = np.full(len(points), -np.inf)
    ref_normal = np.zeros_like(points)
    for field in fields:
        d, n = field.depth_normal(points, radius)
        better = d > reference
        reference[better], ref_normal[better] = d[better], n[better]
    finite = np.isfinite(reference)
    assert finite.sum() > 100 and np.all(body[finite] >= 0)
    np.testing.assert_allclose(depth[finite], reference[finite], atol=1e-9)
    np.testing.assert_allclose(normal[finite], ref_normal[finite], atol=1e-9)
    sim.close()


def test_gridded_wall_matches_the_analytic_anatomy_in_the_contact_band() -> None:
    anatomy = sample_kidney(np.random.default_rng(2))
    scene = KidneyScene(anatomy)
    grid = scene.distance_grid(anatomy)
    rng = np.random.default_rng(8)
    lower, upper = grid.origin_mm, grid.upper_mm
    points = rng.uniform(lower, upper, (20000, 3))
    exact = anatomy.signed_distance(points)
    band = np.abs(exact) < 2.5  # where the tube's surface can be
    approx, gradient = grid.query(points[band])
    assert band.sum() > 1000
    error = np.abs(approx - exact[band])
    assert np.percentile(error, 99) < 0.05 and error.max() < 0.15
    # The normal is the analytic field's gradient direction (central differences) within 5 deg.
    h = 1e-3
    numeric = np.stack(
        [
            (anatomy.signed_distance(points[band] + h * e) - anatomy.signed_distance(
                points[band] - h * e
            )) / (2 * h)
            for e in np.eye(3)
        ],
        axis=1,
    )  # fmt: skip
    cosine = np.einsum("ij,ij->i", gradient, numeric) / (
        np.linalg.norm(gradient, axis=1) * np.linalg.norm(numeric, axis=1)
    )
    assert np.percentile(cosine, 95) > math.cos(math.radians(5.0))


def test_contact_state_merges_elements_into_contacts_per_body_and_run() -> None:
    arcs = np.array([10.0, 11.0, 12.0, 30.0, 31.0, 11.5])
    body = np.array([0, 0, 0, 0, 0, 1])
    forces = np.array([0.1, 0.3, 0.1, 0.2, 0.2, 0.05])
    normal = np.tile([1.0, 0.0, 0.0], (6, 1))
    state = ContactState(
        body_names=("wall", "sheath"),
        body=body,
        segment=np.array([2, 2, 3, 7, 7, 2]),
        arc_mm=arcs,
        point_world_mm=np.column_stack([np.zeros(6), np.zeros(6), arcs]),
        normal_world=normal,
        depth_mm=np.full(6, 0.5),
        normal_force_n=forces,
        force_world_n=normal * forces[:, None],
        torque=np.zeros(4),
    )
    contacts = state.contacts(merge_gap_mm=4.0)
    assert [(c.body, round(c.force_n, 6)) for c in contacts] == [
        ("wall", 0.5),
        ("wall", 0.4),
        ("sheath", 0.05),
    ]
    first = contacts[0]
    assert first.arc_mm == pytest.approx((10 * 0.1 + 11 * 0.3 + 12 * 0.1) / 0.5)
    assert first.link_index == 2
    assert state.force_on("wall") == pytest.approx(0.9)
    assert state.axial_resistance_n(np.array([1.0, 0.0, 0.0])) == pytest.approx(-0.95)


# ----------------------------------------------------------------------------- the mechanics
def _spring_and_contact_moments(sim: ScopeSimulator) -> tuple[np.ndarray, np.ndarray]:
    """Spring torques at the two root joints and the moments about them of every contact
    element distal to the root (normal + friction; elements on the stub before the first joint
    load the base, not the springs), mN*mm."""
    q, _ = sim.scope.joint_state()
    spring = sim.scope.stiffness * (q - sim.scope.effective_rest_angles(q, sim.actuators.bend_rad))
    positions, axes, _ = sim.kinematics.joint_axes(q)
    base_position, base_rotation = sim.base_pose(sim.actuators)
    state = sim.contact_state()
    distal = state.segment >= 0
    points = (state.point_world_mm[distal] - base_position) @ base_rotation
    forces = 1000.0 * state.force_world_n[distal] @ base_rotation
    total = np.cross(points - positions[0], forces).sum(axis=0)
    return spring[:2], np.array([axes[0] @ total, axes[1] @ total])


def test_tube_bent_onto_a_flat_wall_carries_the_reported_force() -> None:
    """The tendon presses the bending section onto a wall: at equilibrium the root springs hold
    exactly the moment of the reported contact forces."""
    sim = ScopeSimulator(scene=PlaneScene(x_wall=12.0))
    sim.reset()
    sim.step(ActuatorState(bend_rad=math.radians(150)), 2.0)
    sim.settle(1.0)
    truth = sim.ground_truth()
    assert truth.max_contact_force_n > 0.05
    spring, moments = _spring_and_contact_moments(sim)
    big = np.abs(moments) > 0.1 * np.abs(moments).max()
    np.testing.assert_allclose(spring[big], moments[big], rtol=0.05)
    # The wall gave way by what its law says for the reported load (elements of 1 mm, the tip's
    # cap one tube radius long).
    state = sim.contact_state()
    weights = state.normal_force_n / WALL_LAW.load(state.depth_mm)
    assert np.all(
        np.isclose(weights, 1.0, rtol=1e-9) | np.isclose(weights, sim.config.tube_radius_mm)
    )
    sim.close()


def _uniform_point_load_deflection(ei: float, length: float, arc: float, force: float) -> float:
    """Tip deflection (mm) of a uniform cantilever (EI N m^2, lengths mm) under a point load
    ``force`` (N) at ``arc``: F a^2 (3 L - a) / (6 EI)."""
    a, big_l = arc / 1000.0, length / 1000.0
    return force * a**2 * (3 * big_l - a) / (6 * ei) * 1000.0


@pytest.mark.parametrize(
    ("ei", "arc_mm", "force_n"),
    [
        (1e-3, 90.0, 0.001),
        (1e-3, 90.0, 0.005),
        (1e-3, 50.0, 0.002),
        (1e-2, 40.0, 0.01),
        (None, 100.0, 0.001),
        (None, 60.0, 0.5),
    ],
)
def test_probe_force_is_what_the_chain_carries_from_a_millinewton(
    ei: float | None, arc_mm: float, force_n: float
) -> None:
    """Soft and stiff tubes, shaft and bending section, 1 mN to the 0.5 N limit: the reported
    force is the commanded one, the root springs carry its moment, and on a uniform tube under a
    small load the tip deflects as beam theory says (the chain carries that force, no more)."""
    config = ScopeConfig() if ei is None else ScopeConfig(
        bending_stiffness_nm2=ei, shaft_stiffness_nm2=ei
    )  # fmt: skip
    sim = ScopeSimulator(config, scene=ProbeScene())
    sim.reset()
    sim.engage_probe(arc_mm, force_n, math.pi)
    sim.settle(2.0)
    contact = sim.ground_truth().dominant_contact
    assert contact is not None and contact.body == "probe"
    assert contact.force_n == pytest.approx(force_n, rel=0.05)
    assert abs(contact.arc_mm - arc_mm) < 3.3
    spring, moments = _spring_and_contact_moments(sim)
    big = np.abs(moments) > 0.1 * np.abs(moments).max()
    np.testing.assert_allclose(spring[big], moments[big], rtol=0.05)
    if ei is not None and force_n <= 0.005:
        theory = _uniform_point_load_deflection(ei, config.tube_length_mm, arc_mm, force_n)
        deflection = float(np.linalg.norm(sim.ground_truth().tip_position_base_mm[:2]))
        assert deflection == pytest.approx(theory, rel=0.05)
    sim.close()


def test_kidney_walls_balance_the_chain_at_equilibrium() -> None:
    """Inside a kidney, pushed onto the walls and held: the root springs carry the moment of
    every reported contact (walls and sheath), and the forces are those of the tissue law."""
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    sim.reset()
    sim.step(ActuatorState(insertion_mm=25.0, bend_rad=math.radians(200)), 3.0)
    sim.settle(1.5)
    truth = sim.ground_truth()
    assert truth.max_contact_force_n > 0.05 and len(truth.contacts) >= 1
    assert {c.body for c in truth.contacts} <= {"kidney0", "sheath0"}
    spring, moments = _spring_and_contact_moments(sim)
    big = np.abs(moments) > 0.1 * np.abs(moments).max()
    np.testing.assert_allclose(spring[big], moments[big], rtol=0.05)
    sim.close()


def test_mesh_reference_and_sdf_contact_give_similar_force_traces() -> None:
    """The same actuation with pybullet's mesh contact (10 ms substeps, its own 1000 N/m walls)
    and with the SDF tissue contact: both press on the walls, the SDF walls are softer, so
    their forces differ but stay of the same size (the README's force-trace plot)."""
    from fbg_env.utils.benchmark import force_traces

    traces = force_traces(steps=120, seed=0)
    sdf, mesh = traces["sdf"], traces["mesh"]
    assert sdf.max() > 0.05 and mesh.max() > 0.05
    rms = float(np.sqrt(np.mean((sdf - mesh) ** 2)))
    assert rms < 0.5 * max(sdf.max(), mesh.max())
    assert not np.allclose(sdf, mesh)


def test_one_call_kernel_equals_the_field_by_field_evaluation() -> None:
    """The fused kernel for a wall and a sheath gives what the general path gives for the same
    fields (forced by a far-away extra field that never touches)."""
    scene = KidneyScene(sample_kidney(np.random.default_rng(0)))
    sim = ScopeSimulator(scene=scene)
    sim.reset()
    sim.step(ActuatorState(insertion_mm=20.0, roll_rad=0.3, bend_rad=3.0), 2.0)
    fields = scene.contact_fields()
    far = PlaneField("far", WALL_LAW, 1e6)
    q, qd = sim.scope.joint_state()
    position, rotation = sim.base_pose(sim.actuators)
    for lookahead in (0.0, 0.025):
        fused = sim.contact_model.evaluate(fields, q, qd, position, rotation, (2.0, 0.1), lookahead)
        general = sim.contact_model.evaluate(
            (*fields, far), q, qd, position, rotation, (2.0, 0.1), lookahead
        )
        assert fused.in_contact and fused.arc_mm.shape == general.arc_mm.shape
        for name in ("arc_mm", "depth_mm", "normal_force_n", "force_world_n", "torque"):
            np.testing.assert_allclose(getattr(fused, name), getattr(general, name), atol=1e-9)
        for name in ("stiffness", "damping"):
            np.testing.assert_allclose(getattr(fused, name), getattr(general, name), rtol=1e-9)
        assert [fused.body_names[b] for b in fused.body] == [
            general.body_names[b] for b in general.body
        ]
    sim.close()
