"""ReachTargetTask on hand-built ground truths: exact reward terms, cost and success boundaries.

Every expected value is written out from the task's definition (module docstring of
``fbg_env.envs.task`` and the env's "Rewards" section), never recomputed with the task's own code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbg_env.envs.task import ReachTargetTask, TaskConfig, TaskStep, task_config_from
from fbg_env.sim.ground_truth import Contact, CurvatureProfile, GroundTruth


def contact(force_n: float) -> Contact:
    return Contact(
        force_n=force_n,
        point_world_mm=np.zeros(3),
        normal_world=np.array([1.0, 0.0, 0.0]),
        arc_mm=60.0,
        link_index=3,
        body="wall",
        force_world_n=np.array([force_n, 0.0, 0.0]),
    )


def truth(tip_world_mm, forces: tuple[float, ...] = ()) -> GroundTruth:
    """A ground truth with the tip at ``tip_world_mm`` and contacts of ``forces`` (largest first,
    as the simulator sorts them)."""
    m = 4
    zeros = np.zeros(m)
    return GroundTruth(
        node_arc_mm=np.linspace(10.0, 100.0, m),
        node_positions_base_mm=np.zeros((m, 3)),
        node_positions_world_mm=np.zeros((m, 3)),
        curvature_vector_per_m=np.zeros((m, 2)),
        curvature_per_m=zeros,
        bend_direction_rad=zeros,
        twist_rate_rad_per_m=zeros,
        axial_strain=zeros,
        tip_position_world_mm=np.asarray(tip_world_mm, dtype=float),
        tip_position_base_mm=np.asarray(tip_world_mm, dtype=float),
        tip_orientation_world=np.array([0.0, 0.0, 0.0, 1.0]),
        base_position_world_mm=np.zeros(3),
        base_orientation_world=np.array([0.0, 0.0, 0.0, 1.0]),
        contacts=tuple(contact(f) for f in forces),
        profile=CurvatureProfile.constant(120.0),
        time_s=0.0,
    )


TARGET = np.array([30.0, 40.0, 0.0])  # 50 mm from the origin


def started(config: TaskConfig | None = None, tip=(0.0, 0.0, 0.0)) -> ReachTargetTask:
    task = ReachTargetTask(config)
    task.reset(truth(tip), TARGET)
    return task


def test_default_weights_are_the_documented_ones() -> None:
    c = TaskConfig()
    assert (c.force_limit_n, c.success_radius_mm) == (0.5, 3.0)
    assert (c.progress_weight_per_mm, c.force_penalty_per_n) == (0.1, 2.0)
    assert (c.success_bonus, c.time_penalty) == (10.0, 0.01)
    assert ReachTargetTask().config == c


def test_reset_returns_the_initial_distance_and_keeps_the_target() -> None:
    task = ReachTargetTask()
    assert task.reset(truth([0.0, 0.0, 0.0]), [30, 40, 0]) == 50.0
    np.testing.assert_array_equal(task.target_mm, TARGET)
    assert task.target_mm.dtype == np.float64
    assert task.distance_mm(truth([30.0, 40.0, 12.0])) == 12.0


def test_progress_is_weighted_signed_and_measured_from_the_previous_step() -> None:
    task = started()
    # 50 mm -> 40 mm: +0.1 per mm closer.
    step = task.evaluate(truth([6.0, 8.0, 0.0]))
    assert step.distance_mm == pytest.approx(40.0)
    assert step.reward_terms == pytest.approx(
        {"progress": 1.0, "force_penalty": 0.0, "success": 0.0, "time": -0.01}
    )
    assert step.reward == pytest.approx(1.0 - 0.01)
    assert step.cost == 0.0 and not step.success and step.max_force_n == 0.0
    # Back to 50 mm: progress is measured from 40 (the previous step), not from the reset.
    back = task.evaluate(truth([0.0, 0.0, 0.0]))
    assert back.reward_terms["progress"] == pytest.approx(-1.0)
    assert back.reward == pytest.approx(-1.01)
    # Standing still earns no progress, only the time penalty.
    still = task.evaluate(truth([0.0, 0.0, 0.0]))
    assert still.reward_terms["progress"] == 0.0
    assert still.reward == pytest.approx(-0.01)


def test_reset_restarts_the_progress_reference() -> None:
    task = started()
    task.evaluate(truth([6.0, 8.0, 0.0]))  # now at 40 mm
    task.reset(truth([0.0, 0.0, 0.0]), TARGET)  # new episode at 50 mm
    step = task.evaluate(truth([0.0, 0.0, 0.0]))
    assert step.reward_terms["progress"] == 0.0


def test_force_penalty_is_per_newton_above_the_limit_of_the_largest_contact() -> None:
    task = started()
    step = task.evaluate(truth([0.0, 0.0, 0.0], forces=(0.8, 0.3)))
    # -2 per N above 0.5 N of the largest contact: -2 * 0.3
    assert step.reward_terms["force_penalty"] == pytest.approx(-0.6)
    assert step.reward == pytest.approx(-0.6 - 0.01)
    assert step.max_force_n == 0.8 and step.cost == 1.0
    below = task.evaluate(truth([0.0, 0.0, 0.0], forces=(0.4,)))
    assert below.reward_terms["force_penalty"] == 0.0 and below.cost == 0.0
    assert below.max_force_n == 0.4


@pytest.mark.parametrize(
    ("force", "cost"),
    [(0.0, 0.0), (0.5 - 1e-9, 0.0), (0.5, 0.0), (0.5 + 1e-9, 1.0), (3.0, 1.0)],
)
def test_cost_is_one_strictly_above_the_limit(force: float, cost: float) -> None:
    step = started().evaluate(truth([0.0, 0.0, 0.0], forces=(force,)))
    assert step.cost == cost
    assert step.reward_terms["force_penalty"] == pytest.approx(-2.0 * max(0.0, force - 0.5))


def test_a_custom_config_changes_every_term() -> None:
    config = TaskConfig(
        force_limit_n=0.2,
        success_radius_mm=45.0,
        progress_weight_per_mm=0.5,
        force_penalty_per_n=4.0,
        success_bonus=7.0,
        time_penalty=0.25,
    )
    task = started(config)
    step = task.evaluate(truth([6.0, 8.0, 0.0], forces=(0.3,)))  # 40 mm: inside 45 mm
    assert step.reward_terms == pytest.approx(
        {"progress": 5.0, "force_penalty": -0.4, "success": 7.0, "time": -0.25}
    )
    assert step.reward == pytest.approx(5.0 - 0.4 + 7.0 - 0.25)
    assert step.success and step.cost == 1.0
    # 0.2 N is the limit here: at it no cost, just above it cost.
    assert task.evaluate(truth([6.0, 8.0, 0.0], forces=(0.2,))).cost == 0.0
    assert task.evaluate(truth([6.0, 8.0, 0.0], forces=(0.2 + 1e-9,))).cost == 1.0


@pytest.mark.parametrize(
    ("distance", "success"), [(3.0 - 1e-9, True), (3.0, True), (3.0 + 1e-9, False)]
)
def test_success_radius_boundary(distance: float, success: bool) -> None:
    task = ReachTargetTask()
    target = np.array([distance, 0.0, 0.0])
    task.reset(truth([0.0, 0.0, 0.0]), target)
    step = task.evaluate(truth([0.0, 0.0, 0.0]))
    assert step.success is success
    assert step.reward_terms["success"] == (10.0 if success else 0.0)
    assert step.reward == pytest.approx((10.0 if success else 0.0) - 0.01)
    assert step.distance_mm == distance


def test_task_step_is_a_plain_record() -> None:
    step = started().evaluate(truth([6.0, 8.0, 0.0]))
    assert isinstance(step, TaskStep)
    assert isinstance(step.reward, float) and isinstance(step.distance_mm, float)
    assert set(step.reward_terms) == {"progress", "force_penalty", "success", "time"}


@pytest.mark.parametrize(
    "name",
    [
        "force_limit_n",
        "success_radius_mm",
        "progress_weight_per_mm",
        "force_penalty_per_n",
        "success_bonus",
        "time_penalty",
    ],
)
@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf, "1.0", None])
def test_config_rejects_negative_non_finite_and_non_numbers(name: str, bad) -> None:
    with pytest.raises(ValueError, match=rf"^TaskConfig\.{name} must be finite and >= 0, got "):
        TaskConfig(**{name: bad})


@pytest.mark.parametrize("name", ["force_limit_n", "success_radius_mm"])
def test_limit_and_radius_must_be_positive(name: str) -> None:
    with pytest.raises(ValueError, match=rf"^TaskConfig\.{name} must be > 0$"):
        TaskConfig(**{name: 0.0})


def test_zero_weights_are_allowed() -> None:
    config = TaskConfig(
        progress_weight_per_mm=0.0, force_penalty_per_n=0, success_bonus=0.0, time_penalty=0.0
    )
    step = started(config).evaluate(truth([6.0, 8.0, 0.0], forces=(1.0,)))
    assert step.reward == 0.0 and step.cost == 1.0


def test_task_config_from_a_mapping_names_unknown_fields() -> None:
    assert task_config_from({"force_penalty_per_n": 0.0}) == TaskConfig(force_penalty_per_n=0.0)
    assert task_config_from({}) == TaskConfig()
    config = TaskConfig(force_limit_n=0.3)
    assert task_config_from(config) is config  # not a mapping: unchanged
    assert task_config_from(None) is None
    with pytest.raises(ValueError) as error:
        task_config_from({"force_limit_n": 0.3, "nope": 1})
    message = str(error.value)
    assert "unknown field(s) ['nope']" in message
    assert "'force_limit_n'" in message and "'force_penalty_per_n'" in message


def test_a_task_without_a_target_refuses_to_score() -> None:
    task = ReachTargetTask()
    assert task.target_mm is None
    with pytest.raises(RuntimeError, match="call reset"):
        task.evaluate(truth([0.0, 0.0, 0.0]))
    with pytest.raises(RuntimeError, match="call reset"):
        task.distance_mm(truth([0.0, 0.0, 0.0]))


@pytest.mark.parametrize("target", [[1.0, 2.0], [[1.0, 2.0, 3.0]], [0.0, np.nan, 0.0], "abc"])
def test_reset_names_a_bad_target(target) -> None:
    with pytest.raises(ValueError, match=r"target_world_mm must be a finite \(3,\) point"):
        ReachTargetTask().reset(truth([0.0, 0.0, 0.0]), target)


def test_the_target_is_the_tasks_own_copy() -> None:
    target = TARGET.copy()
    task = ReachTargetTask()
    task.reset(truth([0.0, 0.0, 0.0]), target)
    target[0] = 0.0  # the caller's array changes later; the episode's target does not
    assert task.distance_mm(truth([0.0, 0.0, 0.0])) == 50.0
    first = task.evaluate(truth([6.0, 8.0, 0.0]))  # 40 mm away: 10 mm of progress
    assert first.reward_terms["progress"] == pytest.approx(1.0)
