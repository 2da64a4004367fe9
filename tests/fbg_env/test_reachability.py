"""Tests of the kinematic workspace check (fbg_env.anatomy.reachability)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.anatomy.reachability import (
    ReachGrid,
    _bottleneck,
    arc_centreline,
    reachable_targets,
    target_reachability,
)
from fbg_env.sim.chain_kinematics import ChainKinematics
from fbg_env.sim.scope_config import ScopeConfig


@pytest.fixture(scope="module")
def anatomy():
    return sample_kidney(np.random.default_rng(0))


@pytest.mark.parametrize("bend_deg", [0.0, 60.0, 150.0, 260.0])
def test_arc_model_matches_the_chain_under_a_uniform_bend(bend_deg: float) -> None:
    """The arc model is the chain's free-space shape: a uniform tendon bend over the bending
    section's y joints, forward kinematics in the tube base frame."""
    scope = ScopeConfig()
    chain = ChainKinematics(scope)
    bend = math.radians(bend_deg)
    q = np.zeros(2 * chain.num_joints)
    bending = chain.joint_arc_mm >= scope.bending_start_mm
    q[1::2][bending] = bend * chain.piece_length_mm[bending] / scope.bending_length_mm
    arcs = np.linspace(0.0, scope.tube_length_mm, 61)
    positions, rotations = chain.joint_frames(q)
    chain_points, _ = chain.points_at(arcs, positions, rotations)
    # insertion that puts the base at the origin of the entry frame
    model = arc_centreline(scope, scope.tube_length_mm + 5.0, bend, arcs, tip_start_mm=5.0)
    error = np.linalg.norm(model - chain_points, axis=-1)
    assert error.max() < 0.5, f"arc model off the chain by {error.max():.3f} mm"


def test_straight_ahead_target_is_reached_straight_without_touching(anatomy) -> None:
    target = np.array([0.0, 0.0, 10.0])  # 10 mm past the ureteropelvic junction, in the pelvis
    assert anatomy.signed_distance(target) < -3.0
    result = target_reachability(anatomy, target)
    assert result.static_intrusion_mm <= 0.0
    assert result.bend_rad < math.radians(12.0)
    # the tip starts 5 mm behind the junction: about 15 mm of insertion, within the 3 mm radius
    assert abs(result.insertion_mm - 15.0) <= 3.0
    assert result.path_intrusion_mm >= result.static_intrusion_mm


def test_target_out_of_reach_is_infinite(anatomy) -> None:
    result = target_reachability(anatomy, np.array([80.0, 0.0, 10.0]))
    assert math.isinf(result.static_intrusion_mm) and math.isinf(result.path_intrusion_mm)
    assert math.isnan(result.insertion_mm)


def test_bottleneck_takes_the_detour_with_the_lowest_peak() -> None:
    cost = np.array(
        [
            [0.0, 5.0, 0.0],
            [1.0, 5.0, 0.0],
            [0.0, 2.0, 0.0],
        ]
    )
    goal = np.zeros_like(cost, dtype=bool)
    goal[0, 2] = True
    assert _bottleneck(cost, goal) == 2.0  # down, across the 2, up: never the 5s
    goal[:] = False
    assert math.isinf(_bottleneck(cost, goal))


def test_clinical_calyces_have_a_free_space_approach_except_narrow_necks() -> None:
    """The generator places every calyx where the bending section's arc faces it: the upper and
    middle calyces (wide infundibula) are entered without touching a wall; only infundibula
    narrower than the tube need the walls to give way, and those are lower-pole ones."""
    tube = 2 * ScopeConfig().tube_radius_mm
    for seed in (0, 1):
        kidney = sample_kidney(np.random.default_rng(seed))
        for calyx, target in zip(kidney.calyces, kidney.targets_mm, strict=True):
            value = target_reachability(kidney, target).path_intrusion_mm
            if calyx.group != "lower":
                assert value < 0.5
            if value > 0.5:
                assert 2 * calyx.infundibulum_radius_mm < tube + 0.5
        assert len(reachable_targets(kidney)) >= len(kidney.calyces) - 1


def test_bad_arguments_raise_clear_errors(anatomy) -> None:
    with pytest.raises(ValueError, match="target_mm"):
        target_reachability(anatomy, np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="success_radius_mm"):
        target_reachability(anatomy, np.zeros(3), success_radius_mm=0.0)
    with pytest.raises(ValueError, match="tolerance_mm"):
        reachable_targets(anatomy, tolerance_mm=-1.0)
    with pytest.raises(ValueError, match="insertion_step_mm"):
        ReachGrid(insertion_step_mm=0.0)
    with pytest.raises(TypeError, match=r"cache_dir must be a str or os\.PathLike, got int"):
        reachable_targets(anatomy, cache_dir=3)
    with pytest.raises(ValueError, match="cache_dir must not be empty"):
        reachable_targets(anatomy, cache_dir="")


def test_path_intrusions_are_stored_read_back_and_rechecked_when_damaged(
    anatomy, tmp_path, monkeypatch
) -> None:
    """With ``cache_dir`` a process that has not checked an anatomy reads the stored record
    instead of checking again; a damaged record is checked again and rewritten; another grid is
    another record; without ``cache_dir`` nothing is written."""
    import json

    import fbg_env.anatomy.reachability as reach

    coarse = ReachGrid(insertion_step_mm=6.0, bend_step_rad=math.radians(15.0))
    reach._checked_path_intrusions.cache_clear()
    first = reachable_targets(anatomy, grid=coarse, cache_dir=str(tmp_path))
    records = list(tmp_path.glob("reach_*.json"))
    assert len(records) == 1
    stored = json.loads(records[0].read_text())
    assert len(stored) == len(anatomy.targets_mm)

    def unreachable(*args, **kwargs):
        raise AssertionError("checked again instead of read")

    reach._checked_path_intrusions.cache_clear()  # as in a new process
    with monkeypatch.context() as patch:
        patch.setattr(reach, "target_reachability", unreachable)
        np.testing.assert_array_equal(
            reachable_targets(anatomy, grid=coarse, cache_dir=tmp_path), first
        )
        np.testing.assert_array_equal(
            reachable_targets(anatomy, grid=coarse, tolerance_mm=0.0, cache_dir=tmp_path),
            [k for k, p in enumerate(stored) if p <= 0.0],
        )
    for damage in (
        "{not json",
        "[1.0]",
        json.dumps(["x"] * len(stored)),
        "[NaN" + ", 1" * (len(stored) - 1) + "]",
    ):
        records[0].write_text(damage)
        reach._checked_path_intrusions.cache_clear()
        np.testing.assert_array_equal(
            reachable_targets(anatomy, grid=coarse, cache_dir=tmp_path), first
        )
        assert json.loads(records[0].read_text()) == stored
    other = ReachGrid(insertion_step_mm=7.0, bend_step_rad=math.radians(15.0))
    reachable_targets(anatomy, grid=other, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("reach_*.json"))) == 2
    reach._checked_path_intrusions.cache_clear()
    reachable_targets(anatomy, grid=coarse)  # no cache_dir: checked, not written
    assert len(list(tmp_path.glob("reach_*.json"))) == 2
