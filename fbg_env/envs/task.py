"""The task: reach a calyx target with the tip while keeping every contact force below a limit.

Reward and cost come from the ground truth (the agent only ever observes estimates).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from fbg_env.sim.ground_truth import GroundTruth

#: Simulated time per env step, s: the env's default ``control_period_s``, and the control
#: period of the generated kidney and dynamic data sets.
DEFAULT_CONTROL_PERIOD_S = 0.05


def point_distance_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance between points ``a`` and ``b`` (3,), mm: the value of
    ``np.linalg.norm(a - b)`` (the square root of the dot product) without its checks."""
    d = a - b
    return math.sqrt(d.dot(d))


@dataclass(frozen=True)
class TaskConfig:
    """Reward shaping and limits of the reach task.

    Attributes:
        force_limit_n: contact force above which a step costs 1 (the paper's validated 0.5 N), N.
        success_radius_mm: tip-to-target distance that counts as reached, mm.
        progress_weight_per_mm: reward per mm the tip gets closer to the target.
        force_penalty_per_n: penalty per N of the largest contact force above the limit.
        success_bonus: reward on reaching the target (the episode then terminates).
        time_penalty: cost of every step (prefers short episodes).
    """

    force_limit_n: float = 0.5
    success_radius_mm: float = 3.0
    progress_weight_per_mm: float = 0.1
    force_penalty_per_n: float = 2.0
    success_bonus: float = 10.0
    time_penalty: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)) or value < 0:
                raise ValueError(f"TaskConfig.{f.name} must be finite and >= 0, got {value!r}")
        for name in ("force_limit_n", "success_radius_mm"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TaskConfig.{name} must be > 0")


def task_config_from(value: object) -> object:
    """A mapping of :class:`TaskConfig` fields as a ``TaskConfig`` (``ValueError`` naming an
    unknown field); anything else unchanged (the caller type-checks it)."""
    if not isinstance(value, Mapping):
        return value
    known = {f.name for f in fields(TaskConfig)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"task_config: unknown field(s) {unknown}; TaskConfig has {sorted(known)}")
    return TaskConfig(**value)


@dataclass(frozen=True)
class TaskStep:
    """The task's verdict on one step."""

    reward: float
    reward_terms: dict[str, float]
    cost: float
    success: bool
    distance_mm: float
    max_force_n: float


class ReachTargetTask:
    """Reward = progress + force penalty + success bonus + time; cost = force over the limit."""

    def __init__(self, config: TaskConfig | None = None) -> None:
        self.config = config if config is not None else TaskConfig()
        # Both set by reset(): no target, no episode before it.
        self._previous_distance_mm: float | None = None
        self.target_mm: np.ndarray | None = None

    def reset(self, truth: GroundTruth, target_world_mm: np.ndarray) -> float:
        """Start an episode toward ``target_world_mm`` (a finite (3,) world point, mm; a
        ValueError otherwise); returns the initial distance (mm)."""
        try:
            target = np.array(target_world_mm, dtype=np.float64)
        except (TypeError, ValueError):
            target = None
        if target is None or target.shape != (3,) or not np.isfinite(target).all():
            raise ValueError(
                f"target_world_mm must be a finite (3,) point in mm, got {target_world_mm!r}"
            )
        self.target_mm = target
        self._previous_distance_mm = self.distance_mm(truth)
        return self._previous_distance_mm

    def distance_mm(self, truth: GroundTruth) -> float:
        """Distance from the true tip to the target, mm (RuntimeError before :meth:`reset`)."""
        if self.target_mm is None:
            raise RuntimeError("ReachTargetTask: call reset(truth, target_world_mm) first")
        return point_distance_mm(truth.tip_position_world_mm, self.target_mm)

    def evaluate(self, truth: GroundTruth) -> TaskStep:
        """The reward, cost and success of the step that reached ``truth`` (RuntimeError
        before :meth:`reset`)."""
        c = self.config
        distance = self.distance_mm(truth)
        force = truth.max_contact_force_n
        success = distance <= c.success_radius_mm
        terms = {
            "progress": c.progress_weight_per_mm * (self._previous_distance_mm - distance),
            "force_penalty": -c.force_penalty_per_n * max(0.0, force - c.force_limit_n),
            "success": c.success_bonus if success else 0.0,
            "time": -c.time_penalty,
        }
        self._previous_distance_mm = distance
        return TaskStep(
            reward=float(sum(terms.values())),
            reward_terms=terms,
            cost=1.0 if force > c.force_limit_n else 0.0,
            success=success,
            distance_mm=distance,
            max_force_n=force,
        )
