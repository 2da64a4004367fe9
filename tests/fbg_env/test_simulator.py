"""Physics of the pybullet chain, checked against theory nobody here wrote (no Gym involved)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from fbg_env.sim.beam_theory import cantilever_compliance_mm_per_n
from fbg_env.sim.scenes import ProbeScene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator


@pytest.fixture(scope="module")
def free_sim():
    sim = ScopeSimulator()
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def probe_sim():
    sim = ScopeSimulator(scene=ProbeScene())
    yield sim
    sim.close()


def _bend_to(sim: ScopeSimulator, bend_rad: float, settle_s: float = 0.6) -> None:
    sim.reset()
    duration = abs(bend_rad) / sim.config.max_bend_rate_rad_s + 0.05
    sim.step(ActuatorState(bend_rad=bend_rad), duration)
    sim.settle(settle_s)


@pytest.mark.parametrize("bend_deg", [30, 90, 180, 270, -30, -90, -180, -270])
def test_uniform_bend_in_free_space_is_an_arc(free_sim: ScopeSimulator, bend_deg: float) -> None:
    cfg = free_sim.config
    bend = math.radians(bend_deg)
    _bend_to(free_sim, bend)
    truth = free_sim.ground_truth()
    assert free_sim.actuators.bend_rad == pytest.approx(bend)
    # Nodes well inside the bending section: curvature within 5 % of bend / length.
    inside = (truth.node_arc_mm > cfg.bending_start_mm + cfg.segment_length_mm) & (
        truth.node_arc_mm < cfg.tube_length_mm - cfg.segment_length_mm / 2
    )
    expected = abs(bend) / (cfg.bending_length_mm / 1000.0)
    np.testing.assert_allclose(truth.curvature_per_m[inside], expected, rtol=0.05)
    # The bend lies in the tendon plane: toward +x for a positive bend.
    direction = 0.0 if bend > 0 else math.pi
    np.testing.assert_allclose(np.cos(truth.bend_direction_rad[inside] - direction), 1.0, atol=1e-6)
    # Tip on the arc: straight shaft, then radius R = L_b / theta in the x-z plane.
    radius = cfg.bending_length_mm / bend
    arc_tip = np.array(
        [radius * (1 - math.cos(bend)), 0.0, cfg.bending_start_mm + radius * math.sin(bend)]
    )
    assert np.linalg.norm(truth.tip_position_base_mm - arc_tip) < 0.5
    # Shaft nodes stay straight.
    shaft = truth.node_arc_mm < cfg.bending_start_mm - cfg.shaft_segment_length_mm
    np.testing.assert_allclose(truth.node_positions_base_mm[shaft, :2], 0.0, atol=1e-3)


@pytest.mark.parametrize("force_n", [0.002, 0.01])
def test_cantilever_tip_deflection_matches_beam_theory(force_n: float) -> None:
    """F L^3 / (3 EI) for a uniform tube under a small lateral tip load (small deflection)."""
    ei = 1e-3
    cfg = ScopeConfig(bending_stiffness_nm2=ei, shaft_stiffness_nm2=ei)
    sim = ScopeSimulator(cfg)
    sim.reset()
    sim.tip_load_n = np.array([0.0, force_n, 0.0])
    sim.settle(3.0)
    deflection = sim.ground_truth().tip_position_base_mm[1]
    theory = force_n * (cfg.tube_length_mm / 1000.0) ** 3 / (3 * ei) * 1000.0  # mm
    sim.close()
    assert deflection == pytest.approx(theory, rel=0.03)


def test_default_tube_deflection_matches_piecewise_beam_theory() -> None:
    """The stiff shaft + soft bending section: delta = F * int (L - s)^2 / EI(s) ds."""
    sim = ScopeSimulator()
    sim.reset()
    force = 0.005
    sim.tip_load_n = np.array([force, 0.0, 0.0])
    sim.settle(3.0)
    deflection = sim.ground_truth().tip_position_base_mm[0]
    theory = force * cantilever_compliance_mm_per_n(sim.config, sim.config.tube_length_mm)
    sim.close()
    assert deflection == pytest.approx(theory, rel=0.03)


PROBE_CASES = [  # bend (deg), contact arc (mm), force (N), approach azimuth (rad)
    (0.0, 60.0, 0.1, math.pi),
    (0.0, 30.0, 0.5, 1.0),
    (90.0, 90.0, 0.2, 0.0),
    (180.0, 110.0, 0.5, math.pi),
]


@pytest.mark.parametrize(("bend_deg", "arc_mm", "force_n", "azimuth"), PROBE_CASES)
def test_probe_contact_force_and_location_at_equilibrium(
    probe_sim: ScopeSimulator, bend_deg: float, arc_mm: float, force_n: float, azimuth: float
) -> None:
    probe_sim.reset(ActuatorState(bend_rad=math.radians(bend_deg)))
    probe_sim.engage_probe(arc_mm, force_n, azimuth)
    probe_sim.settle(3.0)
    truth = probe_sim.ground_truth()
    contact = truth.dominant_contact
    assert contact is not None and contact.body == "probe"
    assert contact.force_n == pytest.approx(force_n, rel=0.05)
    node_spacing = float(np.diff(truth.node_arc_mm).mean())
    assert abs(contact.arc_mm - arc_mm) < node_spacing
    # The elastic chain carries the reported contact: spring torque at the root joints equals
    # the moment of the reported contact force about them (2 %).
    q, _ = probe_sim.scope.joint_state()
    spring = probe_sim.scope.stiffness * (
        q - probe_sim.scope.rest_angles(probe_sim.actuators.bend_rad)
    )
    positions, axes, _ = probe_sim.kinematics.joint_axes(q)
    base_position, base_rotation = probe_sim.base_pose(probe_sim.actuators)
    point = base_rotation.T @ (contact.point_world_mm - base_position)
    force = base_rotation.T @ (contact.force_world_n * 1000.0)  # normal + friction, mN
    for axis_index in (0, 1):
        moment = axes[axis_index] @ np.cross(point - positions[0], force)
        if abs(moment) > 0.05 * np.linalg.norm(force) * np.linalg.norm(point - positions[0]):
            assert spring[axis_index] == pytest.approx(moment, rel=0.05)


def test_same_actions_give_bitwise_identical_ground_truth() -> None:
    def rollout() -> list[np.ndarray]:
        sim = ScopeSimulator(scene=ProbeScene())
        sim.reset(ActuatorState(bend_rad=0.5))
        sim.engage_probe(80.0, 0.3, math.pi)
        rng = np.random.default_rng(11)
        states = []
        for _ in range(40):
            target = ActuatorState.from_array(
                sim.actuators.as_array() + rng.uniform(-1, 1, 3) * [0.5, 0.05, 0.08]
            )
            sim.step(target, 0.05)
            truth = sim.ground_truth()
            states.append(
                np.concatenate(
                    [
                        truth.node_positions_world_mm.ravel(),
                        truth.curvature_vector_per_m.ravel(),
                        [truth.total_contact_force_n],
                    ]
                )
            )
        sim.close()
        return states

    first, second = rollout(), rollout()
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
def test_memory_stays_flat_over_1000_resets(free_sim: ScopeSimulator) -> None:
    for _ in range(50):  # warm up allocator and caches
        free_sim.reset(ActuatorState(bend_rad=0.3))
        free_sim.step(ActuatorState(bend_rad=0.4), 0.05)
    before = _rss_mb()
    for i in range(1000):
        free_sim.reset(ActuatorState(insertion_mm=i % 7, bend_rad=0.3))
        free_sim.step(ActuatorState(bend_rad=0.4), 0.05)
        free_sim.ground_truth()
    assert _rss_mb() - before < 50.0


def test_actuation_is_rate_limited_and_clamped(free_sim: ScopeSimulator) -> None:
    cfg = free_sim.config
    free_sim.reset()
    reached = free_sim.step(ActuatorState(insertion_mm=1e3, roll_rad=10.0, bend_rad=-10.0), 0.1)
    assert reached.insertion_mm == pytest.approx(cfg.max_insertion_speed_mm_s * 0.1)
    assert reached.roll_rad == pytest.approx(cfg.max_roll_rate_rad_s * 0.1)
    assert reached.bend_rad == pytest.approx(-cfg.max_bend_rate_rad_s * 0.1)
    clamped = free_sim.clamp(ActuatorState(insertion_mm=-5.0, roll_rad=0.0, bend_rad=100.0))
    assert clamped.insertion_mm == cfg.insertion_range_mm[0]
    assert clamped.bend_rad == cfg.max_bend_rad


def test_insertion_and_roll_move_the_base_exactly(free_sim: ScopeSimulator) -> None:
    free_sim.reset(ActuatorState(insertion_mm=12.5, roll_rad=0.7, bend_rad=1.0))
    free_sim.settle(0.2)
    truth = free_sim.ground_truth()
    np.testing.assert_allclose(truth.base_position_world_mm, [0.0, 0.0, 12.5], atol=1e-12)
    # The bend plane turns with the roll: the tip moves toward (cos 0.7, sin 0.7) in the world.
    lateral = truth.tip_position_world_mm[:2]
    assert math.atan2(lateral[1], lateral[0]) == pytest.approx(0.7, abs=1e-6)


def test_bad_arguments_raise_clear_errors(free_sim: ScopeSimulator) -> None:
    with pytest.raises(ValueError, match="ProbeScene"):
        free_sim.engage_probe(50.0, 0.1)
    with pytest.raises(ValueError, match="node_arc_mm"):
        ScopeSimulator(node_arc_mm=np.array([-1.0, 200.0]))
    with pytest.raises(ValueError, match="min_bend_radius_mm"):
        ScopeConfig(bending_length_mm=24.0)
    with pytest.raises(ValueError, match="segment_length_mm"):
        ScopeConfig(segment_length_mm=3.0)
    with pytest.raises(ValueError, match="tube_radius_mm"):
        ScopeConfig(tube_radius_mm=-2.0)


def _random_actuation_in_the_kidney(steps: int, seed: int) -> None:
    """Uniform random rate commands, control steps of 0.05 s: finite ground truth, every node
    centre within one tube radius of the lumen, finite contact forces."""
    from fbg_env.anatomy.clinical_kidney import sample_kidney
    from fbg_env.sim.scenes import KidneyScene

    rng = np.random.default_rng(seed)
    sim = ScopeSimulator(scene=KidneyScene(sample_kidney(np.random.default_rng(0))))
    sim.reset(relaxed=False)
    cfg = sim.config
    rates = np.array(
        [cfg.max_insertion_speed_mm_s, cfg.max_roll_rate_rad_s, cfg.max_bend_rate_rad_s]
    )
    worst_escape = -np.inf
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, 3)
        sim.step(ActuatorState.from_array(sim.actuators.as_array() + action * rates * 0.05), 0.05)
        assert not sim.physics_fault
        truth = sim.ground_truth()
        assert truth.is_finite()
        worst_escape = max(
            worst_escape, float(sim.scene.signed_distance(truth.node_positions_world_mm).max())
        )
        assert all(np.isfinite(c.force_n) for c in truth.contacts)
    sim.close()
    assert worst_escape < cfg.tube_radius_mm
    # The refined redo (4x shorter substeps) is a rare rescue, not the way steps are taken.
    assert sim.refined_steps <= 0.005 * steps


def test_random_actuation_inside_the_kidney_stays_sane() -> None:
    _random_actuation_in_the_kidney(1_000, seed=7)


@pytest.mark.expensive
def test_10000_random_actuation_steps_inside_the_kidney_stay_sane() -> None:
    _random_actuation_in_the_kidney(10_000, seed=2024)


def test_node_arcs_are_copied_not_frozen_in_the_callers_array() -> None:
    arcs = np.linspace(10.0, 110.0, 12)
    sim = ScopeSimulator(node_arc_mm=arcs)
    try:
        truth = sim.ground_truth()
        assert arcs.flags.writeable  # the caller's array is not frozen by the records
        arcs[0] = 50.0  # nor does writing it move the simulator's nodes
        assert truth.node_arc_mm[0] == 10.0 and sim.node_arc_mm[0] == 10.0
        assert not truth.node_arc_mm.flags.writeable and not truth.axial_strain.flags.writeable
    finally:
        sim.close()
