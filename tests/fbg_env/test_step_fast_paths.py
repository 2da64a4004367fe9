"""The env step's fused and trimmed paths against the slower steps they replace, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.envs.observation import ObservationScales, make_observation
from fbg_env.envs.task import point_distance_mm
from fbg_env.estimation.interface import Estimate
from fbg_env.sim.batched import BatchedPhysics
from fbg_env.sim.chain_kinematics import ChainKinematics
from fbg_env.sim.contact_kernels import element_centres
from fbg_env.sim.contact_state import ContactState, merge_runs
from fbg_env.sim.ground_truth import Contact
from fbg_env.sim.readout_kernels import chain_readout, scope_readout
from fbg_env.sim.scenes import KidneyScene, ProbeScene
from fbg_env.sim.scope import LOCK_STIFFNESS_FACTOR
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator, clip_scalar
from fbg_env.sim.substep_kernel import _clip as kernel_clip
from fbg_env.sim.substep_kernel import substep_torques
from fbg_env.utils.rotations import matrices_to_quaternions, matrix_to_quaternion, rot_x, rot_z


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Same dtype, shape and bytes (so -0.0 and NaN payloads count)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ---------------------------------------------------------------- ground-truth kinematics
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chain_readout_is_the_separate_kernels(seed: int) -> None:
    kin = ChainKinematics(ScopeConfig())
    q = np.random.default_rng(seed).normal(0.0, 0.2, 2 * kin.num_joints)
    q[:4] = [0.0, -0.0, 0.0, 0.0]  # signed zeros on the straight part
    arcs = np.linspace(0.0, kin.config.tube_length_mm, 41)
    segment, along = kin.locate(arcs)
    points, last, strains, knot_curv, knot_twist, finite = chain_readout(
        q, kin.joint_offsets_mm, kin.piece_length_mm, segment, along, arcs
    )
    positions, rotations = kin.joint_frames(q)
    expected_points = element_centres(
        positions, rotations, segment, along, arcs, np.zeros(3), np.eye(3)
    )
    expected_strains = kin.piece_strains(q)
    profile = kin.profile_of(expected_strains)
    assert finite
    assert same(points, expected_points) and same(last, rotations[-1])
    assert same(strains, expected_strains)
    assert same(knot_curv, profile.curvature_vector_per_m)
    assert same(knot_twist, profile.twist_rate_rad_per_m)


def test_chain_readout_flags_non_finite_strains_and_ground_truth_raises() -> None:
    kin = ChainKinematics(ScopeConfig())
    q = np.zeros(2 * kin.num_joints)
    q[5] = np.nan
    arcs = np.array([10.0, 120.0])
    segment, along = kin.locate(arcs)
    assert not chain_readout(q, kin.joint_offsets_mm, kin.piece_length_mm, segment, along, arcs)[5]
    sim = ScopeSimulator()
    try:
        sim._state = (q, np.zeros_like(q))
        with pytest.raises(ValueError, match="finite"):
            sim.ground_truth()
    finally:
        sim.close()


def _reference_readout(sim: ScopeSimulator, q: np.ndarray, position, rotation) -> dict:
    """ScopeSimulator.ground_truth's kinematics before the fused read-out: chain_readout,
    then the cell means, the world points and the tip quaternion in numpy."""
    k = sim.kinematics
    seg, along, arcs = sim._point_layout
    points, last, strains, _, _, _ = chain_readout(
        q, k.joint_offsets_mm, k.piece_length_mm, seg, along, arcs
    )
    means = sim._node_average @ strains
    curvature = np.ascontiguousarray(means[:, :2])
    world = points @ rotation.T + position
    return {
        "points": points, "world": world, "curvature": curvature,
        "magnitude": np.hypot(curvature[:, 0], curvature[:, 1]),
        "twist": np.ascontiguousarray(means[:, 2]),
        "orientation": matrix_to_quaternion(rotation @ last),
    }  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scope_readout_is_the_numpy_readout(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sim = ScopeSimulator()
    try:
        q = rng.normal(0.0, 0.2, 2 * sim.kinematics.num_joints)
        position = rng.normal(0.0, 50.0, 3)
        rotation = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-3, 3))
        out = scope_readout(q, *sim.readout_arguments(), position, rotation)
        points, world, _, _, _, curvature, magnitude, twist, orientation, finite = out
        expected = _reference_readout(sim, q, position, rotation)
        assert finite
        for name, value in zip(
            ("points", "world", "curvature", "magnitude", "twist", "orientation"),
            (points, world, curvature, magnitude, twist, orientation),
            strict=True,
        ):
            assert same(value, expected[name]), name
        position[1] = np.inf  # a non-finite world point is flagged
        assert not scope_readout(q, *sim.readout_arguments(), position, rotation)[-1]
    finally:
        sim.close()


def test_batched_readout_is_each_simulators_ground_truth() -> None:
    sims = [
        ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(s))),
                       dynamics="compiled")
        for s in (0, 1, 2)
    ]  # fmt: skip
    physics = BatchedPhysics(sims)
    try:
        for sim in sims:
            sim.reset(ActuatorState(insertion_mm=sim.config.insertion_range_mm[0]))
        touched = 0
        for step in range(40):
            targets = [
                ActuatorState(s.actuators.insertion_mm + 1.0, 0.03 * step, 0.8 * np.sin(step))
                for s in sims
            ]
            physics.step([0, 1, 2], targets, 0.05)
            batched = physics.ground_truths([2, 0])  # a subset, in another order
            assert sorted(batched) == [0, 2]
            for i, truth in batched.items():
                alone = sims[i].ground_truth()
                for name, value in vars(alone).items():
                    if isinstance(value, np.ndarray):
                        assert same(getattr(truth, name), value), name
                        # the batched record's arrays are views of the call's frozen arrays
                        assert not getattr(truth, name).flags.writeable, name
                for name, value in vars(truth.profile).items():
                    assert same(value, getattr(alone.profile, name)), name
                    assert not value.flags.writeable, name
                _assert_same_contacts(truth.contacts, alone.contacts)
                assert truth.is_finite()
                touched += len(truth.contacts)
        assert touched > 0
    finally:
        for sim in sims:
            sim.close()


# ---------------------------------------------------------------- contacts
def _reference_contacts(state: ContactState, gap: float) -> tuple[Contact, ...]:
    """ContactState.contacts before the fused kernel: lexsort, merge, filter, sort."""
    order = np.lexsort((state.arc_mm, state.body))
    total, point, normal, arc, main, body, force = merge_runs(
        order, state.body, state.arc_mm, state.segment, state.normal_force_n,
        state.point_world_mm, state.normal_world, state.force_world_n, gap,
    )  # fmt: skip
    contacts = [
        Contact(float(total[k]), point[k], normal[k], float(arc[k]), int(main[k]),
                state.body_names[int(body[k])], force[k])
        for k in range(total.shape[0])
        if total[k] > 0.0
    ]  # fmt: skip
    contacts.sort(key=lambda c: -c.force_n)
    return tuple(contacts)


def _assert_same_contacts(got: tuple[Contact, ...], expected: tuple[Contact, ...]) -> None:
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        assert type(a.force_n) is float and type(a.arc_mm) is float
        assert type(a.link_index) is int
        assert (a.force_n, a.arc_mm, a.link_index, a.body) == (
            b.force_n, b.arc_mm, b.link_index, b.body,
        )  # fmt: skip
        for name in ("point_world_mm", "normal_world", "force_world_n"):
            assert same(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("seed", range(4))
def test_merged_contacts_are_the_reference_merge(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = 30
    arc = np.round(rng.uniform(0.0, 120.0, count), 0)  # repeated arcs: ties in the sort
    force = rng.uniform(0.0, 0.2, count)
    force[rng.random(count) < 0.3] = 0.0  # runs without force are dropped
    force[3] = force[7]  # equal totals keep their order
    normal = rng.normal(size=(count, 3))
    state = ContactState(
        body_names=("sheath", "wall", "probe"),
        body=rng.integers(0, 3, count),
        segment=rng.integers(-1, 20, count),
        arc_mm=arc,
        point_world_mm=rng.normal(size=(count, 3)),
        normal_world=normal / np.linalg.norm(normal, axis=1, keepdims=True),
        depth_mm=rng.uniform(0.0, 1.0, count),
        normal_force_n=force,
        force_world_n=rng.normal(size=(count, 3)),
        torque=np.zeros(4),
    )
    for gap in (0.5, 4.0):
        _assert_same_contacts(state.contacts(gap), _reference_contacts(state, gap))


def test_simulator_contacts_in_one_call_are_the_contact_states() -> None:
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    try:
        sim.reset(ActuatorState(insertion_mm=sim.config.insertion_range_mm[0]))
        seen = 0
        for step in range(60):
            a = sim.actuators
            target = ActuatorState(a.insertion_mm + 0.5, a.roll_rad + 0.02, 0.6 * np.sin(step))
            sim.step(target, 0.05)
            fused = sim.contacts()  # the fused read-out (no contact state cached yet)
            assert sim._contact is None
            gap = 2 * sim.config.tube_radius_mm
            _assert_same_contacts(fused, sim.contact_state().contacts(gap))
            seen += len(fused)
        assert seen > 0
    finally:
        sim.close()


# ---------------------------------------------------------------- observation and task
def _reference_from_estimate(observer, estimate, index, target, actuators) -> np.ndarray:
    """EstimatedObservation.from_estimate before the compiled kernel, with its clip."""
    s, length = observer.scales, observer.scope.tube_length_mm
    tip = estimate.tip_mm[index]
    direction = tip - estimate.node_positions_mm[index, -1]
    norm = math.sqrt(float(direction @ direction))
    direction = direction / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
    kappa, phi = estimate.curvature_per_m[index], estimate.bend_direction_rad[index]
    profile = np.empty(2 * s.curvature_bins)
    profile[0::2] = observer._bin_mean @ (kappa * np.cos(phi))
    profile[1::2] = observer._bin_mean @ (kappa * np.sin(phi))
    k2 = profile.shape[0]

    def finite(value) -> float:
        return float(value) if math.isfinite(float(value)) else 0.0

    out = np.empty(observer.size)
    out[0:3] = tip / length
    out[3:6] = direction
    out[6 : 6 + k2] = profile / s.curvature_scale_per_m
    out[6 + k2] = finite(estimate.force_n[index]) / s.force_scale_n
    out[7 + k2] = finite(estimate.force_location_mm[index]) / length
    out[8 + k2] = float(estimate.contact[index])
    out[9 + k2 : 12 + k2] = (target - tip) / s.target_scale_mm
    out[12 + k2 :] = actuators
    np.nan_to_num(out, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
    np.clip(out, observer.space.low.astype(np.float64), observer.space.high, out=out)
    return out.astype(np.float32)


def _random_estimate(rng: np.random.Generator, batch: int, m: int) -> Estimate:
    nodes = rng.normal(0.0, 80.0, (batch, m, 3))
    tip = nodes[:, -1] + rng.normal(0.0, 3.0, (batch, 3))
    tip[1] = nodes[1, -1]  # no direction: the tube axis
    tip[2, 0] = -0.0
    force = rng.uniform(-0.5, 3.0, batch)
    force[3], force[4] = np.nan, np.inf
    location = rng.uniform(-10.0, 200.0, batch)
    location[5] = np.nan
    kappa = rng.uniform(0.0, 400.0, (batch, m))
    kappa[6, :3] = [np.nan, np.inf, -0.0]
    return Estimate(
        curvature_per_m=kappa,
        bend_direction_rad=rng.uniform(-4.0, 4.0, (batch, m)),
        twist_rate_rad_per_m=np.zeros((batch, m)),
        node_positions_mm=nodes,
        tip_mm=tip,
        force_distribution_n=np.zeros((batch, m)),
        force_n=force,
        force_location_mm=location,
        contact=rng.random(batch) < 0.5,
        dead_gratings=np.zeros((batch, m), dtype=bool),
    )


@pytest.mark.parametrize("bins", [8, 3])
def test_estimate_observation_is_the_numpy_reference(bins: int) -> None:
    rng = np.random.default_rng(bins)
    scales = ObservationScales(curvature_bins=bins)
    observer = make_observation("estimate", 40, ScopeConfig(), scales)
    estimate = _random_estimate(rng, 8, 40)
    targets = rng.normal(0.0, 200.0, (8, 3))
    actuator_rows = rng.uniform(-1.5, 1.5, (8, 3))
    actuator_rows[:, 0] = -0.0
    for index in range(8):
        target, actuators = targets[index], actuator_rows[index]
        got = observer.from_estimate(estimate, index, target, actuators)
        expected = _reference_from_estimate(observer, estimate, index, target, actuators)
        assert same(got, expected), index
    # The vector env's batch of rows (in another order, one twice): each row's bits.
    rows = np.array([5, 0, 7, 3, 3, 1])
    batch = observer.from_estimate_rows(estimate, rows, targets[rows], actuator_rows[rows])
    for got, index in zip(batch, rows, strict=True):
        expected = observer.from_estimate(estimate, index, targets[index], actuator_rows[index])
        assert same(got, expected), index


def test_raw_observation_bounds_like_nan_to_num_then_clip() -> None:
    observer = make_observation("raw", 40, ScopeConfig())
    strains = np.random.default_rng(3).normal(0.0, 9000.0, 40)
    strains[:4] = [np.inf, -np.inf, -0.0, 0.0]
    target = np.array([np.nan, -np.inf, 400.0])
    actuators = np.array([-0.0, np.inf, 0.2])
    got = observer.from_strains(strains, target, actuators)
    vector = np.concatenate(
        [np.nan_to_num(strains, nan=0.0) / observer.scales.strain_scale_ue,
         target / observer.scales.target_scale_mm, actuators]
    )  # fmt: skip
    np.nan_to_num(vector, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
    np.clip(vector, observer.space.low.astype(np.float64), observer.space.high, out=vector)
    assert same(got, vector.astype(np.float32))


def test_point_distance_is_numpy_norm() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        a, b = rng.normal(0.0, 100.0, 3), rng.normal(0.0, 100.0, 3)
        assert point_distance_mm(a, b) == float(np.linalg.norm(a - b))


def _reference_quaternion(r: np.ndarray) -> np.ndarray:
    """matrix_to_quaternion before the inlined norm."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(r, dtype=np.float64).tolist()
    trace = m00 + m11 + m22
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    norm = math.sqrt(sum(v * v for v in q))
    return np.array([v / norm for v in q])


def test_matrix_to_quaternion_is_the_reference_in_every_branch() -> None:
    rng = np.random.default_rng(5)
    for a, b in rng.uniform(-np.pi, np.pi, (300, 2)):
        r = rot_z(a) @ rot_x(b)
        assert same(matrix_to_quaternion(r), _reference_quaternion(r))
    for r in (np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
              np.diag([-1.0, -1.0, 1.0])):  # fmt: skip
        assert same(matrix_to_quaternion(r), _reference_quaternion(r))


def test_matrices_to_quaternions_is_matrix_to_quaternion_in_every_branch() -> None:
    """The compiled batch (the vector env's base orientations) gives each matrix's bits."""
    rng = np.random.default_rng(6)
    turns = [rot_z(a) @ rot_x(b) for a, b in rng.uniform(-np.pi, np.pi, (300, 2))]
    corners = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
               np.diag([-1.0, -1.0, 1.0])]  # fmt: skip
    matrices = np.stack(turns + corners)
    batch = matrices_to_quaternions(matrices)
    for r, q in zip(matrices, batch, strict=True):
        assert same(q, matrix_to_quaternion(r))
    # every branch was taken: a positive trace, and each diagonal element the largest
    traces = np.trace(matrices, axis1=1, axis2=2)
    largest = np.argmax(np.diagonal(matrices, axis1=1, axis2=2), axis=1)
    assert (traces > 0).any() and set(largest[traces <= 0].tolist()) == {0, 1, 2}


def test_ground_truth_is_finite_sees_contact_points_and_forces() -> None:
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    try:
        sim.reset()
        truth = sim.ground_truth()
        assert truth.is_finite()
        # The simulator's record carries its producer's check; rebuilt, the record checks anew.
        assert truth.__dict__["_known_finite"] is True
        assert "_known_finite" not in type(truth).trusted(**vars(truth)).__dict__
        assert type(truth).trusted(**vars(truth), known_finite=False).is_finite() is False
        contact = Contact(0.1, np.array([0.0, np.nan, 0.0]), np.zeros(3), 1.0, 0, "wall",
                          np.zeros(3))  # fmt: skip
        for bad in (contact, Contact(np.inf, np.zeros(3), np.zeros(3), 1.0, 0, "wall",
                                     np.zeros(3))):  # fmt: skip
            fields = {**vars(truth), "contacts": (bad,)}
            assert not type(truth).trusted(**fields).is_finite()
    finally:
        sim.close()


# ---------------------------------------------------------------- simulator substep
_CLIP_VALUES = (0.0, -0.0, 1.0, -1.0, 60.0, 61.0, -5.0, math.pi, -math.pi, 4.0, -4.0, math.inf,
                -math.inf, math.nan, 1e-300, -1e-300, 3, 0)  # fmt: skip
_CLIP_BOUNDS = ((0.0, 60.0), (-0.0, 60.0), (-math.pi, math.pi), (-1.5 * math.pi, 1.5 * math.pi),
                (0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0))  # fmt: skip


def test_clip_scalar_and_the_kernels_clip_are_np_clip() -> None:
    for value in _CLIP_VALUES:
        for low, high in _CLIP_BOUNDS:
            expected = float(np.clip(value, low, high))
            got = clip_scalar(value, low, high)
            assert type(got) is float
            assert same(np.float64(got), np.float64(expected)), (value, low, high)
            assert same(np.float64(kernel_clip(float(value), low, high)), np.float64(expected))


def _reference_next_substep_state(sim: ScopeSimulator, increment: np.ndarray, h: float):
    """The replaced ``next_substep_state``: (base speed, state)."""
    step = increment.copy()
    if step[0] > 0 and sim._resistance_n > sim.config.max_insertion_force_n:
        step[0] = 0.0
    return (step[0] / h, step[1] / h), ActuatorState.from_array(sim.actuators.as_array() + step)


def test_next_substep_state_is_the_array_arithmetic() -> None:
    sim = ScopeSimulator()
    try:
        rng = np.random.default_rng(3)
        increments = [rng.normal(0.0, 0.01, 3) for _ in range(20)]
        increments += [np.array([0.0, -0.0, 0.0]), np.array([-0.0, 0.0, -0.0]),
                       np.array([1e-3, -2e-4, 3e-4]), np.array([np.nan, 0.0, 0.0])]  # fmt: skip
        starts = [ActuatorState(0.0, -0.0, 0.0), ActuatorState(12.5, 0.3, -1.2),
                  ActuatorState(-0.0, math.pi, 4.0)]  # fmt: skip
        for start in starts:
            for resistance in (0.0, 10.0 * sim.config.max_insertion_force_n):
                for increment in increments:
                    sim.actuators, sim._resistance_n = start, resistance
                    speed, expected = _reference_next_substep_state(sim, increment, 0.025)
                    got = sim.next_substep_state(increment, 0.025)
                    assert same(np.array(sim._base_speed), np.array(speed))
                    assert same(got.as_array(), expected.as_array())
                    assert all(type(v) is float for v in vars(got).values())
    finally:
        sim.close()


def test_joint_states_and_bias_forces_are_the_generator_conversions() -> None:
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(1))))
    try:
        sim.reset()
        client, body = sim.client, sim.client.bodies[sim.scope.name]
        for step in range(8):
            a = sim.actuators
            sim.step(ActuatorState(a.insertion_mm + 1.0, a.roll_rad, 0.8 * np.sin(step)), 0.05)
            states = pb.getJointStates(body, sim.scope.joints, physicsClientId=client._id)
            q = np.fromiter((s[0] for s in states), dtype=np.float64, count=len(states))
            qd = np.fromiter((s[1] for s in states), dtype=np.float64, count=len(states))
            got_q, got_qd = client.joint_states(sim.scope.name, sim.scope.joints)
            assert same(got_q, q) and same(got_qd, qd)
            bias = np.asarray(
                pb.calculateInverseDynamics(
                    body, q.tolist(), qd.tolist(), [0.0] * len(q), physicsClientId=client._id
                )
            )
            assert same(client.bias_forces(sim.scope.name, q, qd), bias)
            for x in (qd, np.append(qd, np.nan), np.append(qd, -np.inf)):
                assert same(np.abs(x).max(), np.max(np.abs(x)))
    finally:
        sim.close()


@pytest.mark.parametrize("refine", [1, 4])
def test_fused_substep_is_the_separate_contact_and_solve(refine: int) -> None:
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    try:
        sim.reset()
        default = sim.config.physics_timestep_s
        h = default / refine  # a refined redo's substep
        in_contact = free = 0
        for step in range(60):
            a = sim.actuators
            target = ActuatorState(a.insertion_mm + 0.6, a.roll_rad + 0.02, 0.7 * np.sin(step))
            sim._set_timestep(default)
            sim.step(target, 0.05)
            sim._set_timestep(h)
            state = sim.actuators
            q, qd = sim.joint_state_now
            position, rotation = sim.base_pose(state)
            fields = sim.scene.contact_fields()
            geometry, contact_args, chain = sim._fused_arguments(fields, h)
            scope = sim.scope
            torque, resistance = substep_torques(
                q, qd, *geometry, position, rotation, float(sim._base_speed[0]),
                float(sim._base_speed[1]), h, *contact_args, scope._mass, scope._system,
                scope._damping, *chain, state.bend_rad / sim.config.num_bending_segments,
                sim.client.bias_forces(scope.name, q, qd), sim.scene.entry_rotation[:, 2],
                LOCK_STIFFNESS_FACTOR,
            )  # fmt: skip
            contact = sim.contact_model.evaluate(
                fields, q, qd, position, rotation, sim._base_speed, h
            )
            expected_resistance = contact.axial_resistance_n(sim.scene.entry_rotation[:, 2])
            expected = scope.apply_torques(q, qd, state.bend_rad, contact, None)
            assert same(torque, expected)
            assert same(np.float64(resistance), np.float64(expected_resistance))
            in_contact += contact.in_contact
            free += not contact.in_contact
        assert in_contact > 0 and free > 0
    finally:
        sim.close()


def test_fused_substep_is_not_used_where_it_does_not_apply() -> None:
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    probe = ScopeSimulator(scene=ProbeScene())
    try:
        fields = sim.scene.contact_fields()
        h = sim.config.physics_timestep_s
        assert sim._fused_arguments(fields, h) is not None
        assert sim._fused_arguments(fields, h / 2) is None  # the chain's solve is at h
        sim.tip_load_n = np.array([0.0, 0.1, 0.0])
        assert sim._fused_arguments(fields, h) is None
        assert probe._fused_arguments(probe.scene.contact_fields(), h) is None
    finally:
        sim.close()
        probe.close()
