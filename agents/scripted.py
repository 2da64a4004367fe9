"""A scripted, force-aware steering controller that sees only the observation vector.

:class:`ForceAwareController` maps an ``"estimate"`` observation of ``FBGUreteroscope-v0`` (see
:mod:`fbg_env.envs.observation`)
to an action in ``[-1, 1]^3`` (insertion, roll, bend rates). It never
reads ground truth: whatever the estimator gets wrong, the controller gets wrong too, which is
what the ablation (:mod:`agents.ablation`) measures.

How it steers
-------------
The bending section is modelled as a constant-curvature arc of length ``L`` (40 mm) behind a
straight shaft, in the tube base frame (z along the tube's insertion axis, the tendon bending the
tip toward +x of the frame; rolling the scope by ``+d`` turns the frame so a fixed point's
azimuth decreases by ``d``). Each step:

1. **Roll** so the target's lateral direction (its azimuth about z in the base frame) lies in the
   bending plane, on the +x side (bend > 0) or the -x side (bend < 0), whichever is nearer; the
   side is kept once the tip is bent (hysteresis), so the scope never rolls through a full bend.
2. **Inverse kinematics** of the arc: the lateral reach ``L (1 - cos t) / t`` of a bend ``t``
   must equal the target's distance from the axis. That has two solutions, a forward one
   (< 133 deg) and a retroflexed one (> 133 deg, the tip pointing back). Each fixes the extra
   insertion that brings the tip to the target's height; the controller prefers the solution
   that needs *more* insertion as long as it fits in the remaining insertion range, because the
   shorter one bends the tube inside the narrow ureter (which is what a lower-pole calyx behind
   the pelvis forces: bends of 150-200 deg). The difference between the estimated tip and the
   arc model's tip is fed back (the target is shifted by it), so model error is corrected in
   closed loop.
3. **Schedule**: the bend is ramped in with the insertion progress (a bend taken deep in the
   ureter only presses the wall), and is held while the roll is still far from aligned.
4. **Force back-off**: with ``u`` = estimated force / force limit, the action blends linearly
   from the steering command (``u <= backoff_start``) to a full retreat (``u >= backoff_full``):
   insertion -1 and the bend relaxed toward straight.

Estimators without a force estimate put 0 in the force slot (the observation maps NaN to 0); the
controller then also treats the estimated contact flag as ``contact_force_fraction`` of the limit.
``"raw"`` observations carry no tip estimate: the controller rejects them (ValueError).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np

from agents.rollout import base_env
from fbg_env.envs.observation import EstimatedObservation, ObservationType
from fbg_env.envs.task import TaskConfig
from fbg_env.sim.scope_config import ScopeConfig

__all__ = ["ControllerConfig", "ForceAwareController"]

#: Bend angle of the arc's largest lateral reach: the root of t sin t = 1 - cos t, rad.
_PEAK_BEND_RAD = 2.3311223704144226


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of :class:`ForceAwareController` (units in the names).

    Attributes:
        force_limit_n: the task's contact-force limit, N (the env's ``force_limit_n``).
        backoff_start: fraction of the limit at which backing off begins (estimated force).
        backoff_full: fraction of the limit at which the action is a full retreat.
        contact_force_fraction: force fraction assumed when the estimator flags contact but gives
            no force (shape-only estimators); 0 disables.
        roll_gain_per_rad: roll rate action per rad of azimuth error (saturates at 1).
        roll_hold_rad: azimuth error above which the bend is held (not increased), rad.
        bend_gain_per_rad: bend rate action per rad of bend error (saturates at 1).
        insertion_gain_per_mm: insertion rate action per mm of insertion error (saturates at 1).
        ramp_exponent: bend ramp = (insertion progress) ** this; 1 is linear.
        ramp_floor: bend fraction allowed before the ramp starts (0..1).
        ramp_start_mm: insertion (mm) from which the insertion progress of the ramp counts; the
            tube starts 5 mm before the renal pelvis, so below ~10 mm most of the bending
            section is still in the narrow ureter, where bending only presses on its wall.
        retreat_speed: retraction speed of a full retreat, fraction of the insertion rate limit
            (0..1; the insertion action is ``-retreat_speed``). Pressure from bending inside the
            ureter is relieved by relaxing the bend rather than pulling more tube into it.
        side_lock_bend_rad: |bend| above which the bending side (sign) no longer flips, rad.
        min_lateral_mm: targets closer than this to the axis are approached straight, mm.
        model_feedback: fraction (0..1) of the arc model's tip error fed back into the IK target.
        insertion_margin_mm: insertion range kept in reserve when choosing the IK branch, mm.
    """

    force_limit_n: float = TaskConfig.force_limit_n
    backoff_start: float = 0.6
    backoff_full: float = 0.9
    contact_force_fraction: float = 0.0
    roll_gain_per_rad: float = 3.0
    roll_hold_rad: float = 0.35
    bend_gain_per_rad: float = 2.0
    insertion_gain_per_mm: float = 0.3
    ramp_exponent: float = 1.0
    ramp_floor: float = 0.1
    ramp_start_mm: float = 0.0
    retreat_speed: float = 1.0
    side_lock_bend_rad: float = 0.3
    min_lateral_mm: float = 1.0
    model_feedback: float = 1.0
    insertion_margin_mm: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)) or value < 0:
                raise ValueError(
                    f"ControllerConfig.{f.name} must be finite and >= 0, got {value!r}"
                )
        if self.force_limit_n <= 0:
            raise ValueError("ControllerConfig.force_limit_n must be > 0")
        if not self.backoff_start < self.backoff_full:
            raise ValueError(
                "ControllerConfig: backoff_start must be below backoff_full, got "
                f"{self.backoff_start} >= {self.backoff_full}"
            )
        for name in ("ramp_floor", "model_feedback", "contact_force_fraction", "retreat_speed"):
            if getattr(self, name) > 1:
                raise ValueError(f"ControllerConfig.{name} must be within [0, 1]")


def _wrap(angle: float) -> float:
    """``angle`` wrapped into [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class ForceAwareController:
    """Steers the estimated tip to the target; backs off as the estimated force nears the limit.

    Args:
        observer: the env's :class:`~fbg_env.envs.observation.ObservationType`
            (``env.unwrapped.observer``); must be an ``"estimate"`` one
            (:class:`~fbg_env.envs.observation.EstimatedObservation`), whose public
            :meth:`~fbg_env.envs.observation.EstimatedObservation.decode` reads the vector.
        config: the controller's :class:`ControllerConfig`.

    The controller is deterministic and stateless apart from the bending side it has chosen
    (cleared by :meth:`reset`). Call it as ``controller(obs)`` or ``controller.act(obs)``.
    """

    def __init__(self, observer: ObservationType, config: ControllerConfig | None = None) -> None:
        if not isinstance(observer, ObservationType):
            raise TypeError(f"observer must be an ObservationType, got {type(observer).__name__}")
        if config is not None and not isinstance(config, ControllerConfig):
            raise TypeError(f"config must be a ControllerConfig, got {type(config).__name__}")
        if not isinstance(observer, EstimatedObservation):
            raise ValueError(
                f"ForceAwareController needs an 'estimate' observation (tip, force, ...), got "
                f"kind {observer.kind!r}: raw strains carry no tip estimate; use an estimator "
                "(e.g. estimator='model') or a learned policy for the end-to-end baseline"
            )
        self.config = config if config is not None else ControllerConfig()
        self.observer: EstimatedObservation = observer
        self.scope: ScopeConfig = observer.scope
        self.size = observer.size
        self._side = 0.0

    @classmethod
    def for_env(cls, env: gym.Env, config: ControllerConfig | None = None) -> ForceAwareController:
        """A controller for a (possibly wrapped) FBGUreteroscope env; the force limit is taken
        from the env's task unless ``config`` is given."""
        base = base_env(env)
        if config is None:
            config = ControllerConfig(force_limit_n=base.task.config.force_limit_n)
        return cls(base.observer, config)

    def reset(self) -> None:
        """Forget the bending side (call at the start of every episode)."""
        self._side = 0.0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)

    # ------------------------------------------------------------------ control law
    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action (3,) float32 in [-1, 1] for one observation vector."""
        o = np.asarray(obs, dtype=np.float64)
        if o.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {o.shape}")
        if not np.all(np.isfinite(o)):
            raise ValueError("observation must be finite")
        c, sc = self.config, self.scope
        seen = self.observer.decode(o)
        tip, target = seen.tip_mm, seen.target_base_mm
        force_n, contact = seen.force_n, seen.contact
        insertion_mm, bend, roll = seen.insertion_mm, seen.bend_rad, seen.roll_rad
        low, high = sc.insertion_range_mm

        # 1. roll: put the target's azimuth on the bending side.
        lateral = math.hypot(target[0], target[1])
        azimuth = math.atan2(target[1], target[0])
        if abs(bend) > c.side_lock_bend_rad and self._side != 0.0:
            side = self._side
        else:
            side = 1.0 if abs(azimuth) <= math.pi / 2 else -1.0
        self._side = side
        roll_error = _wrap(azimuth if side > 0 else azimuth - math.pi)
        if lateral < c.min_lateral_mm:
            roll_error = 0.0
        # keep the roll inside its range: go the other way round if the short way is blocked
        if not sc.roll_range_rad[0] <= roll + roll_error <= sc.roll_range_rad[1]:
            roll_error -= math.copysign(2.0 * math.pi, roll_error)
        roll_action = c.roll_gain_per_rad * roll_error

        # 2. arc inverse kinematics with the model's tip error fed back.
        arc_start = sc.tube_length_mm - sc.bending_length_mm
        model_lat, model_ax = self._arc_tip(abs(bend), arc_start)  # in the bending plane
        if bend * side < 0:
            model_lat = -model_lat  # bent away from the target's side
        tip_lateral = float(np.dot(tip[:2], [math.cos(azimuth), math.sin(azimuth)]))
        error_lat = (tip_lateral if lateral >= c.min_lateral_mm else 0.0) - model_lat
        error_ax = tip[2] - model_ax
        goal_lat = max(0.0, lateral - c.model_feedback * error_lat)
        goal_ax = target[2] - c.model_feedback * error_ax
        remaining_mm = max(0.0, high - insertion_mm - c.insertion_margin_mm)
        bend_goal, insert_mm = self._inverse(goal_lat, goal_ax - arc_start, remaining_mm)

        # 3. schedule: ramp the bend in with insertion, hold it while rolling.
        start_mm = low + c.ramp_start_mm
        total_mm = insertion_mm + insert_mm - start_mm
        progress = 1.0 if total_mm <= 1e-6 else (insertion_mm - start_mm) / total_mm
        ramp = c.ramp_floor + (1.0 - c.ramp_floor) * min(1.0, max(0.0, progress)) ** max(
            c.ramp_exponent, 1e-6
        )
        bend_cmd = side * bend_goal * ramp
        if abs(roll_error) > c.roll_hold_rad and abs(bend_cmd) > abs(bend):
            bend_cmd = bend
        bend_action = c.bend_gain_per_rad * (bend_cmd - bend)
        insert_action = c.insertion_gain_per_mm * insert_mm
        if abs(roll_error) > c.roll_hold_rad:
            insert_action = min(insert_action, 0.0)

        action = np.clip([insert_action, roll_action, bend_action], -1.0, 1.0)

        # 4. force back-off (estimated force only).
        fraction = force_n / c.force_limit_n
        if contact:
            fraction = max(fraction, c.contact_force_fraction)
        w = (fraction - c.backoff_start) / (c.backoff_full - c.backoff_start)
        w = min(1.0, max(0.0, w))
        if w > 0.0:
            relax = -math.copysign(1.0, bend) if abs(bend) > 1e-3 else 0.0
            retreat = np.array([-c.retreat_speed, 0.0, relax])
            action = (1.0 - w) * action + w * retreat
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ arc model
    def _arc_tip(self, bend_rad: float, arc_start_mm: float) -> tuple[float, float]:
        """(lateral, axial) tip of the arc model at bend ``bend_rad`` >= 0, mm."""
        length = self.scope.bending_length_mm
        if bend_rad < 1e-6:
            return 0.0, arc_start_mm + length
        return (
            length * (1.0 - math.cos(bend_rad)) / bend_rad,
            arc_start_mm + length * math.sin(bend_rad) / bend_rad,
        )

    def _inverse(self, lateral_mm: float, height_mm: float, remaining_mm: float):
        """Bend (rad, >= 0) and extra insertion (mm) putting the arc tip at ``lateral_mm`` from
        the axis and ``height_mm`` above the arc's current start.

        Of the two bends reaching ``lateral_mm`` (forward and retroflexed), the one needing more
        insertion is taken when that insertion fits in ``remaining_mm``; beyond the arc's reach
        the bend of largest reach is used.
        """
        length = self.scope.bending_length_mm
        max_bend = self.scope.max_bend_rad
        reach_max = length * (1.0 - math.cos(_PEAK_BEND_RAD)) / _PEAK_BEND_RAD
        if lateral_mm >= reach_max:
            candidates = [_PEAK_BEND_RAD]
        else:
            candidates = [
                self._solve_reach(lateral_mm, 1e-6, _PEAK_BEND_RAD),
                self._solve_reach(lateral_mm, _PEAK_BEND_RAD, max_bend),
            ]
        options = []
        for t in candidates:
            axial = length * math.sin(t) / t if t > 1e-6 else length
            options.append((t, height_mm - axial))
        options.sort(key=lambda tc: tc[1])  # by insertion needed
        feasible = [tc for tc in options if tc[1] <= remaining_mm]
        return feasible[-1] if feasible else options[0]

    def _solve_reach(self, lateral_mm: float, lo: float, hi: float) -> float:
        """Bend in [lo, hi] whose arc reach L (1 - cos t) / t is ``lateral_mm`` (bisection; the
        reach is monotonic on either side of its peak). Clamped to the interval's ends."""
        length = self.scope.bending_length_mm

        def reach(t: float) -> float:
            return length * (1.0 - math.cos(t)) / t

        f_lo, f_hi = reach(lo) - lateral_mm, reach(hi) - lateral_mm
        if f_lo * f_hi > 0:
            return lo if abs(f_lo) < abs(f_hi) else hi
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            f_mid = reach(mid) - lateral_mm
            if f_mid * f_lo <= 0:
                hi = mid
            else:
                lo, f_lo = mid, f_mid
        return 0.5 * (lo + hi)
