"""Chain kinematics without pybullet: arcs, Jacobians, strain profiles."""

from __future__ import annotations

import numpy as np
import pytest

from fbg_env.sim.chain_kinematics import ChainKinematics
from fbg_env.sim.scope_config import ScopeConfig


@pytest.fixture(scope="module")
def kin() -> ChainKinematics:
    return ChainKinematics(ScopeConfig())


def _uniform_bend(kin: ChainKinematics, bend_rad: float) -> np.ndarray:
    q = np.zeros(2 * kin.num_joints)
    nb = kin.config.num_bending_segments
    q[2 * (kin.num_joints - nb) + 1 :: 2] = bend_rad / nb
    return q


def test_joint_layout_covers_tube_with_midpoint_joints(kin: ChainKinematics) -> None:
    cfg = kin.config
    assert kin.piece_length_mm.sum() == pytest.approx(cfg.tube_length_mm)
    assert kin.joint_arc_mm[0] == pytest.approx(cfg.shaft_segment_length_mm / 2)
    assert kin.joint_arc_mm[-1] == pytest.approx(cfg.tube_length_mm - cfg.segment_length_mm / 2)
    assert kin.segment_end_mm[-1] == cfg.tube_length_mm


def test_straight_chain_is_the_z_axis(kin: ChainKinematics) -> None:
    positions, rotations = kin.joint_frames(np.zeros(2 * kin.num_joints))
    np.testing.assert_allclose(positions[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(positions[:, 2], kin.joint_arc_mm)
    tip, _ = kin.points_at(np.array([120.0]), positions, rotations)
    np.testing.assert_allclose(tip[0], [0.0, 0.0, 120.0], atol=1e-12)


@pytest.mark.parametrize("bend_deg", [30.0, -90.0, 270.0])
def test_uniform_joint_bend_profile_is_constant_curvature(
    kin: ChainKinematics, bend_deg: float
) -> None:
    bend = np.radians(bend_deg)
    profile = kin.profile(_uniform_bend(kin, bend))
    in_bend = profile.arc_mm > kin.config.bending_start_mm
    expected = bend / kin.config.bending_length_mm * 1000.0  # 1/m, along +x
    np.testing.assert_allclose(profile.curvature_vector_per_m[in_bend, 0], expected, rtol=1e-12)
    np.testing.assert_allclose(profile.curvature_vector_per_m[in_bend, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(profile.curvature_vector_per_m[~in_bend], 0.0, atol=1e-12)


def test_point_jacobian_matches_finite_differences(kin: ChainKinematics) -> None:
    rng = np.random.default_rng(3)
    q = rng.normal(scale=0.1, size=2 * kin.num_joints)
    segments = np.array([3, 12, kin.num_joints - 1])
    positions, rotations = kin.joint_frames(q)
    local = np.array([[0.5, 1.0, 2.0], [-1.0, 0.3, 1.0], [0.0, 2.0, 0.5]])
    points = np.array(
        [positions[s] + rotations[s] @ v for s, v in zip(segments, local, strict=True)]
    )
    jac = kin.point_jacobians(q, segments, points)
    eps = 1e-6
    for i in range(2 * kin.num_joints):
        dq = np.zeros_like(q)
        dq[i] = eps
        p2, r2 = kin.joint_frames(q + dq)
        moved = np.array([p2[s] + r2[s] @ v for s, v in zip(segments, local, strict=True)])
        np.testing.assert_allclose(jac[:, :, i], (moved - points) / eps, atol=1e-4)


def test_generalized_force_does_virtual_work(kin: ChainKinematics) -> None:
    """tau . dq equals F . dp for a small motion: J^T F is the exact dual of the Jacobian."""
    rng = np.random.default_rng(4)
    q = rng.normal(scale=0.05, size=2 * kin.num_joints)
    positions, _ = kin.joint_frames(q)
    points = positions[[5, 15]] + np.array([[0.0, 2.0, 1.0], [2.0, 0.0, 0.5]])
    forces = rng.normal(size=(2, 3))
    tau = kin.generalized_forces(q, np.array([5, 15]), points, forces)
    jac = kin.point_jacobians(q, np.array([5, 15]), points)
    dq = rng.normal(size=q.shape)
    assert tau @ dq == pytest.approx(np.einsum("kd,kdi,i->", forces, jac, dq), rel=1e-12)
    # Joints distal to the loaded segment feel nothing.
    np.testing.assert_array_equal(tau[2 * 16 :], 0.0)


def test_bad_joint_vector_shape_is_rejected(kin: ChainKinematics) -> None:
    with pytest.raises(ValueError, match="expected shape"):
        kin.joint_frames(np.zeros(3))
    with pytest.raises(ValueError, match="arc_mm"):
        positions, rotations = kin.joint_frames(np.zeros(2 * kin.num_joints))
        kin.points_at(np.array([130.0]), positions, rotations)


def test_profile_steps_between_pieces_and_averages_exactly(kin: ChainKinematics) -> None:
    """Piecewise-constant pieces: the mean over [76, 84] mm straddling the shaft/bending boundary
    at 80 mm is half the bending section's curvature."""
    bend = 1.2
    profile = kin.profile(_uniform_bend(kin, bend))
    kappa = bend / kin.config.bending_length_mm * 1000.0
    curvature, _, _ = profile.sample(np.array([79.0, 81.0]))
    np.testing.assert_allclose(curvature[:, 0], [0.0, kappa], atol=1e-9)
    mean, _, _ = profile.average(np.array([76.0]), np.array([84.0]))
    assert mean[0, 0] == pytest.approx(kappa / 2, rel=1e-6)


def test_batched_quaternions_match_single_conversion() -> None:
    from fbg_env.utils.rotations import (
        matrix_to_quaternion,
        quaternion_to_matrix,
        quaternions_to_matrices,
        rot_x,
        rot_y,
    )

    rng = np.random.default_rng(5)
    mats = rot_x(rng.normal(size=6)) @ rot_y(rng.normal(size=6))
    quats = np.array([matrix_to_quaternion(m) for m in mats])
    np.testing.assert_allclose(quaternions_to_matrices(quats), mats, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(quats[0]), mats[0], atol=1e-12)
