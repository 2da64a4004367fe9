"""The compiled chain dynamics against pybullet's own: mass matrix, bias torques, one step, and
whole simulator trajectories in contact (``dynamics="compiled"`` against ``"pybullet"``)."""

from __future__ import annotations

import numpy as np
import pytest

import fbg_env.sim.simulator as simulator_module
from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.sim.chain_dynamics import ChainModel
from fbg_env.sim.physics_client import LinkSpec
from fbg_env.sim.scenes import KidneyScene, ProbeScene
from fbg_env.sim.scope import MAX_JOINT_SPEED, chain_links
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

CONFIGS = [ScopeConfig(), ScopeConfig(segment_mass_kg=3e-3, segment_inertia_kg_mm2=0.5)]


def _model_and_sim(config: ScopeConfig) -> tuple[ChainModel, ScopeSimulator]:
    sim = ScopeSimulator(config)
    return ChainModel.from_links(chain_links(config, sim.kinematics)), sim


@pytest.mark.parametrize("config", CONFIGS, ids=["default", "short-heavy"])
def test_mass_matrix_and_bias_torques_equal_pybullets(config: ScopeConfig) -> None:
    model, sim = _model_and_sim(config)
    rng = np.random.default_rng(0)
    for _ in range(4):
        q = rng.normal(0.0, 0.08, model.dof)
        qd = rng.normal(0.0, 2.0, model.dof)
        reference_m = sim.client.mass_matrix("scope", q)
        reference_b = sim.client.bias_forces("scope", q, qd)
        np.testing.assert_allclose(
            model.mass_matrix(q), reference_m, rtol=0, atol=1e-12 * np.abs(reference_m).max()
        )
        np.testing.assert_allclose(
            model.bias_torques(q, qd), reference_b, rtol=0, atol=1e-12 * np.abs(reference_b).max()
        )
    sim.close()


def test_mass_matrix_is_symmetric_positive_definite_and_bias_is_quadratic_in_speed() -> None:
    model, sim = _model_and_sim(ScopeConfig())
    sim.close()
    rng = np.random.default_rng(1)
    q = rng.normal(0.0, 0.1, model.dof)
    qd = rng.normal(0.0, 1.0, model.dof)
    m = model.mass_matrix(q)
    np.testing.assert_array_equal(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 0.0
    b = model.bias_torques(q, qd)
    np.testing.assert_allclose(model.bias_torques(q, 2.0 * qd), 4.0 * b, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(model.bias_torques(q, np.zeros(model.dof)), 0.0)
    assert np.abs(b).max() > 0.0


def test_kinetic_energy_of_the_mass_matrix_is_that_of_the_links() -> None:
    """0.5 qd^T M qd equals the links' 0.5 m |v_com|^2 + 0.5 w^T I w, from finite differences
    of the link frames (an independent check of the composite-body algebra)."""
    model, sim = _model_and_sim(ScopeConfig())
    sim.close()
    rng = np.random.default_rng(2)
    q = rng.normal(0.0, 0.1, model.dof)
    qd = rng.normal(0.0, 1.0, model.dof)
    eps = 1e-6

    def frames(angles):
        rotation, origin, out = np.eye(3), np.zeros(3), []
        for i in range(model.dof):
            origin = origin + rotation @ model.joint_position_mm[i]
            x, y, z = model.axis[i]
            c, s = np.cos(angles[i]), np.sin(angles[i])
            k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
            rotation = rotation @ (np.eye(3) + s * k + (1 - c) * k @ k)
            out.append((rotation, origin + rotation @ model.com_mm[i]))
        return out

    before, after = frames(q - eps * qd), frames(q + eps * qd)
    energy = 0.0
    for i, ((r0, c0), (r1, c1)) in enumerate(zip(before, after, strict=True)):
        velocity = (c1 - c0) / (2 * eps)
        spin = (r1 - r0) / (2 * eps) @ ((r0 + r1) / 2).T  # skew(omega)
        omega = np.array([spin[2, 1], spin[0, 2], spin[1, 0]])
        inertia = ((r0 + r1) / 2) @ np.diag(model.inertia_kg_mm2[i]) @ ((r0 + r1) / 2).T
        energy += 0.5 * model.mass_kg[i] * velocity @ velocity + 0.5 * omega @ inertia @ omega
    assert 0.5 * qd @ model.mass_matrix(q) @ qd == pytest.approx(energy, rel=1e-6)


def test_one_step_equals_pybullets_step_simulation() -> None:
    model, sim = _model_and_sim(ScopeConfig())
    rng = np.random.default_rng(3)
    h = sim.config.physics_timestep_s
    for _ in range(3):
        q = rng.normal(0.0, 0.05, model.dof)
        qd = rng.normal(0.0, 1.0, model.dof)
        torque = rng.normal(0.0, 10.0, model.dof)
        sim.client.reset_joints("scope", sim.scope.joints, q, qd)
        sim.scope.set_torques(torque)
        sim.client.step()
        expected_q, expected_qd = sim.scope.joint_state()
        got_q, got_qd = model.step(q, qd, torque, h, MAX_JOINT_SPEED)
        assert np.abs(expected_q - q).max() > 1e-3  # the step moved the chain
        np.testing.assert_allclose(got_q, expected_q, rtol=0, atol=1e-13)
        np.testing.assert_allclose(got_qd, expected_qd, rtol=0, atol=1e-12)
    clipped = model.step(q, qd, 1e12 * np.ones(model.dof), h, 5.0)[1]
    assert np.abs(clipped).max() == 5.0
    sim.close()


def _kidney_sim(dynamics: str) -> ScopeSimulator:
    config = ScopeConfig(max_insertion_force_n=0.2)
    anatomy = sample_kidney(np.random.default_rng(4), scope=config)
    return ScopeSimulator(config, KidneyScene([anatomy]), dynamics=dynamics)


def test_compiled_simulator_follows_pybullets_in_the_kidney_through_refined_redos(
    monkeypatch,
) -> None:
    """Inserting into a kidney and bending against its wall: the joint states, contact forces
    and actuators of compiled and pybullet dynamics agree to rounding, refined redos included
    (forced by a low refine threshold)."""
    monkeypatch.setattr(simulator_module, "_REFINE_JOINT_SPEED", 0.05)
    sims = {d: _kidney_sim(d) for d in ("pybullet", "compiled")}
    rng = np.random.default_rng(5)
    most_force = 0.0
    for k in range(40):
        target = ActuatorState(5.0 * k, rng.uniform(-1, 1), rng.uniform(-3, 3))
        for sim in sims.values():
            sim.step(target, 0.05)
        (q_p, qd_p), (q_c, qd_c) = (s.joint_state_now for s in sims.values())
        np.testing.assert_allclose(q_c, q_p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(qd_c, qd_p, rtol=0, atol=1e-7)
        forces = [s.ground_truth().total_contact_force_n for s in sims.values()]
        assert forces[1] == pytest.approx(forces[0], abs=1e-9)
        most_force = max(most_force, forces[0])
        assert sims["compiled"].actuators == sims["pybullet"].actuators
    assert most_force > 0.05  # the comparison covered real contact
    assert sims["pybullet"].refined_steps > 0
    assert sims["compiled"].refined_steps == sims["pybullet"].refined_steps
    for sim in sims.values():
        sim.close()


def test_a_compiled_substep_calls_no_pybullet_dynamics(monkeypatch) -> None:
    """With compiled dynamics the kidney substep (the fused path) asks pybullet for nothing:
    no bias forces, mass matrix, torques, step or joint states."""
    sim = _kidney_sim("compiled")
    sim.step(ActuatorState(40.0, 0.2, 1.0), 0.05)  # past the first mass matrix and contact plan

    def refuse(*args, **kwargs):
        raise AssertionError("a pybullet dynamics call in a compiled substep")

    for name in ("bias_forces", "mass_matrix", "set_joint_torques", "step", "joint_states"):
        monkeypatch.setattr(sim.client, name, refuse)
    for k in range(8):
        sim.step(ActuatorState(40.0 + 5.0 * k, 0.2, 1.0 + 0.2 * k), 0.05)
    assert sim.substeps > 8
    sim.close()


def test_compiled_simulator_hands_pybullet_its_joints_to_draw_and_probe_bench_works() -> None:
    sim = _kidney_sim("compiled")
    sim.step(ActuatorState(60.0, 0.3, 2.0), 0.5)
    q, qd = sim.joint_state_now
    stale_q, _ = sim.scope.joint_state()
    assert np.abs(stale_q - q).max() > 1e-3  # pybullet's copy lags until something draws
    sim.sync_engine_pose()
    engine_q, engine_qd = sim.scope.joint_state()
    np.testing.assert_array_equal(engine_q, q)
    np.testing.assert_array_equal(engine_qd, qd)
    sim.close()
    # The probe bench (an actuated scene, stepped outside the fused kernel) agrees too.
    probes = {
        d: ScopeSimulator(ScopeConfig(), ProbeScene(), dynamics=d) for d in ("pybullet", "compiled")
    }
    for sim in probes.values():
        sim.settle(0.3)
        sim.engage_probe(90.0, 0.2)
        sim.settle(1.0)
    (q_p, _), (q_c, _) = (s.joint_state_now for s in probes.values())
    assert np.abs(q_p).max() > 1e-3
    np.testing.assert_allclose(q_c, q_p, rtol=0, atol=1e-9)


def test_bad_dynamics_and_chains_raise_clearly() -> None:
    with pytest.raises(ValueError, match="dynamics must be one of"):
        ScopeSimulator(dynamics="mujoco")
    with pytest.raises(ValueError, match="needs dynamics='pybullet'"):
        ScopeSimulator(contact="mesh", dynamics="compiled")
    link = LinkSpec(-1, "revolute", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 1e-3, (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="serial chain"):
        ChainModel.from_links([link, link])
    with pytest.raises(ValueError, match="revolute"):
        ChainModel.from_links([LinkSpec(-1, "prismatic", (1.0, 0, 0), (0, 0, 0), 1.0, (1, 1, 1))])
    with pytest.raises(ValueError, match="unit vector"):
        ChainModel.from_links([LinkSpec(-1, "revolute", (2.0, 0, 0), (0, 0, 0), 1.0, (1, 1, 1))])
    model = ChainModel.from_links([link])
    with pytest.raises(ValueError, match=r"expected shape \(1,\)"):
        model.mass_matrix(np.zeros(2))
