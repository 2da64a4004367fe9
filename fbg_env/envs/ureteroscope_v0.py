"""FBGUreteroscope-v0: force-aware reaching inside a kidney with FBG-estimated observations."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from fbg_env.anatomy.clinical_kidney import KidneyConfig, sample_kidney
from fbg_env.anatomy.reachability import DEFAULT_TOLERANCE_MM, ReachGrid, reachable_targets
from fbg_env.envs.observation import ObservationScales, ObservationType, make_observation
from fbg_env.envs.task import (
    DEFAULT_CONTROL_PERIOD_S,
    ReachTargetTask,
    TaskConfig,
    point_distance_mm,
    task_config_from,
)
from fbg_env.estimation import registry as estimator_registry
from fbg_env.estimation.interface import Estimate, Estimator
from fbg_env.rendering.renderer import SceneRenderer
from fbg_env.sensing.fiber_layout import FiberLayout
from fbg_env.sensing.in_situ_calibration import CalibrationFixture
from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator
from fbg_env.utils.validation import checked_bool, checked_int

#: Target sets an episode's target can be drawn from: all calyces, one calyx group, or the
#: calyces the scope can reach kinematically (:mod:`fbg_env.anatomy.reachability`).
TARGET_GROUPS = ("any", "upper", "middle", "lower", "reachable")


def actuator_targets(
    current: np.ndarray, actions: np.ndarray, max_rates: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The actuator targets (..., 3) of finite ``actions`` (..., 3) (fractions of
    ``max_rates``, mm/s and rad/s, held for ``period_s`` s) from the ``current`` states
    (..., 3) (insertion mm, roll rad, bend rad), and each row's count of components clipped to
    [-1, 1] (...)."""
    clipped = np.count_nonzero(np.abs(actions) > 1.0, axis=-1)
    return current + actions.clip(-1.0, 1.0) * max_rates * period_s, clipped


def check_target_group(target_group: str) -> str:
    """``target_group`` if it is one of :data:`TARGET_GROUPS`, else a ``ValueError`` naming them."""
    if target_group not in TARGET_GROUPS:
        raise ValueError(f"target_group must be one of {TARGET_GROUPS}, got {target_group!r}")
    return target_group


class FBGUreteroscopeEnv(gym.Env):
    """Steer a flexible ureteroscope to a calyx target without excess contact force.

    ## Description
    A 120 mm sensing tube (the distal part of a ureteroscope) is simulated in pybullet as a chain of
    capsules on spring-damper joints inside a procedural kidney collecting system (ureter with an
    access sheath, renal pelvis, upper/middle/lower calyces). A helically wrapped single-core FBG
    fiber measures 40 strains along the tube (with noise, temperature drift and a randomised device
    calibration); an *estimator* turns them into shape and contact-force estimates, and the agent
    observes only those. Reward and cost are computed from the simulator's ground truth.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: insertion rate, roll rate and tendon bend rate, as fractions of
    their limits (10 mm/s, 90 deg/s, 90 deg/s by default). Non-finite actions raise ValueError;
    out-of-range actions are clipped and counted in ``info["action_clipped"]``.

    ## Observation Space
    A flat float32 ``Box`` of the :class:`~fbg_env.envs.observation.ObservationType` that
    :func:`~fbg_env.envs.observation.make_observation` picks (see its module table): estimated
    tip position and direction, an 8-bin curvature profile, estimated contact force, location and
    flag, the target relative to the estimated tip and the actuator state
    (31 values). ``force_profile_bins=P`` appends a coarse force profile (the largest value of
    the estimate's force distribution in each of P arc bins: 31 + P values).
    ``estimator="raw"`` puts the 40 strains in place of the estimate (46 values).

    ## Rewards
    ``progress`` (0.1 per mm closer), ``force_penalty`` (-2 per N of the largest contact force
    above the limit), ``success`` (+10 on reaching the target) and ``time`` (-0.01 per step); each
    is in ``info["reward_terms"]``. ``info["cost"]`` is 1.0 on steps whose largest contact force
    exceeds ``force_limit_n`` (Safety-Gymnasium convention).

    ## Starting State
    The tube lies straight in the ureter with its tip 5 mm before the ureteropelvic junction
    (the access sheath ends 15 mm before it), zero roll and bend; the anatomy (of
    ``num_anatomies``, drawn from clinical measurements by
    :mod:`fbg_env.anatomy.clinical_kidney`) and the target calyx are drawn from the env's seeded
    generator (by default from every calyx; ``target_group`` restricts them to a group, or to
    the calyces with a free-space path, ``"reachable"``, see
    :mod:`fbg_env.anatomy.reachability`); the sensor draws its temperature offset (and, with
    ``randomize_device``, a new device calibration).

    ## Episode End
    Terminated when the true tip is within ``success_radius_mm`` of the target. Truncated by the
    time limit (``max_episode_steps``, 400 steps = 20 s by default) or by a physics fault
    (``info["physics_fault"] = True``; the next reset recovers).

    ## Arguments
    See ``__init__``: ``estimator``, ``render_mode``, ``anatomy_seed``, ``num_anatomies``,
    ``target_group``, ``sensor_noise``, ``randomize_device``, ``force_limit_n``,
    ``control_period_s``, ``success_radius_mm``, ``scope_config``, ``kidney_config``,
    ``task_config``, ``voxel_mm``, ``reachable_tolerance_mm``.

    ## Version History
    * v0: initial version; later within v0: SDF tissue contact (compliant walls), then kidneys
      drawn from clinical measurements with every calyx group reachable under the force limit
      (the default task, ``target_group="any"``, became feasible).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(
        self,
        estimator: str | Estimator = "oracle",
        render_mode: str | None = None,
        anatomy_seed: int = 0,
        num_anatomies: int = 1,
        target_group: str = "any",
        sensor_noise: SensorNoiseConfig | None = None,
        randomize_device: bool = True,
        force_limit_n: float | None = None,
        control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
        success_radius_mm: float | None = None,
        scope_config: ScopeConfig | None = None,
        kidney_config: KidneyConfig | None = None,
        task_config: TaskConfig | Mapping[str, float] | None = None,
        voxel_mm: float = 0.75,
        reachable_tolerance_mm: float = DEFAULT_TOLERANCE_MM,
        dynamics: str = "pybullet",
        force_profile_bins: int = 0,
        in_situ_calibration: bool | None = None,
    ) -> None:
        """Create the environment.

        Args:
            estimator: a registry name (``"oracle"``, ``"raw"`` for strains, and the learned or
                model-based estimators of :mod:`estimators`, resolved through
                :mod:`fbg_env.estimation.registry`) or an
                :class:`~fbg_env.estimation.interface.Estimator` instance.
            render_mode: ``"rgb_array"`` (headless) or ``"human"`` (pybullet GUI).
            anatomy_seed: seed of the first procedural anatomy.
            num_anatomies: anatomies built into the world (seeds ``anatomy_seed + i``); each reset
                draws one.
            target_group: ``"any"``, ``"upper"``, ``"middle"`` or ``"lower"`` calyces, or
                ``"reachable"``: calyces whose kinematic path intrusion is at most
                ``reachable_tolerance_mm`` (:func:`fbg_env.reachability.reachable_targets`).
            sensor_noise: noise/temperature/dropout settings (default: the realistic defaults).
            randomize_device: draw a new device calibration at every reset.
            force_limit_n: contact force above which a step costs 1, N (default:
                ``task_config``'s, i.e. :class:`~fbg_env.envs.task.TaskConfig`'s 0.5 N).
            control_period_s: simulated time per step, s.
            success_radius_mm: distance of tip to target that counts as reached, mm.
            scope_config: the scope chain's configuration.
            kidney_config: the clinical distributions anatomies are drawn from
                (:class:`~fbg_env.clinical_kidney.KidneyConfig`).
            task_config: reward weights, a :class:`~fbg_env.envs.task.TaskConfig` or a mapping
                of its fields (e.g. ``{"force_penalty_per_n": 0.0}`` from a YAML or JSON
                config such as rl_zoo3's ``env_kwargs``); its force limit and radius are
                overridden by the two arguments above.
            voxel_mm: wall mesh resolution, mm.
            reachable_tolerance_mm: wall intrusion allowed on the way to a ``"reachable"``
                target, mm.
            dynamics: who integrates the chain, ``"pybullet"`` (the default, the reference)
                or ``"compiled"`` (pybullet's step reproduced in compiled code, equal to it to
                rounding: :mod:`fbg_env.sim.chain_dynamics`; the faster choice in the vector env).
            force_profile_bins: P > 0 appends a coarse force profile to the ``"estimate"``
                observation: the largest value of the estimate's force distribution in each of
                P arc bins (:mod:`fbg_env.envs.observation`). 0 (default): the observation
                carries the dominant contact only. Not with ``estimator="raw"``.
            in_situ_calibration: run the in-situ calibration routine on every device at reset
                and observe the strains it corrects to the nominal device's
                (:mod:`fbg_env.sensing.in_situ_calibration`). None (default): when the
                estimator expects such strains (its ``in_situ_strains``, e.g. a network trained
                on a ``--in-situ-calibration`` data set).
        """
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        check_target_group(target_group)
        task_config = task_config_from(task_config)
        for name, value, kind in (
            ("scope_config", scope_config, ScopeConfig),
            ("kidney_config", kidney_config, KidneyConfig),
            ("task_config", task_config, TaskConfig),
            ("sensor_noise", sensor_noise, SensorNoiseConfig),
        ):
            if value is not None and not isinstance(value, kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")
        if not isinstance(estimator, (str, Estimator)):
            raise TypeError(
                f"estimator must be a registry name or an Estimator, got {type(estimator).__name__}"
            )
        num_anatomies = checked_int(num_anatomies, "num_anatomies", minimum=1)
        if not control_period_s > 0:
            raise ValueError(f"control_period_s must be > 0, got {control_period_s}")
        scales = ObservationScales(force_profile_bins=force_profile_bins)  # checks P
        if force_profile_bins and estimator == estimator_registry.RAW:
            raise ValueError(
                f"force_profile_bins={force_profile_bins} needs an estimator: the 'raw' "
                "observation carries no force estimate"
            )
        self.render_mode = render_mode
        self.control_period_s = float(control_period_s)
        self.target_group = target_group
        if not reachable_tolerance_mm >= 0:
            raise ValueError(f"reachable_tolerance_mm must be >= 0, got {reachable_tolerance_mm!r}")
        self.reachable_tolerance_mm = float(reachable_tolerance_mm)
        self._candidates: dict[int, np.ndarray] = {}
        self._teachers: dict[str, tuple[Estimator, ObservationType]] = {}
        self.scope_config = scope_config if scope_config is not None else ScopeConfig()
        base_task = task_config if task_config is not None else TaskConfig()
        overrides = {
            name: value
            for name, value in (
                ("force_limit_n", force_limit_n),
                ("success_radius_mm", success_radius_mm),
            )
            if value is not None
        }
        self.task = ReachTargetTask(TaskConfig(**{**vars(base_task), **overrides}))
        self.sensor = FBGSensor(
            layout=FiberLayout.for_scope(self.scope_config),
            noise=sensor_noise,
            randomize_calibration=randomize_device,
        )
        anatomies = [
            sample_kidney(np.random.default_rng(anatomy_seed + i), kidney_config, self.scope_config)
            for i in range(num_anatomies)
        ]
        self.scene = KidneyScene(
            anatomies, voxel_mm=voxel_mm, tube_length_mm=self.scope_config.tube_length_mm
        )
        self.sim = ScopeSimulator(
            self.scope_config,
            self.scene,
            node_arc_mm=np.asarray(self.sensor.layout.axial_positions_mm),
            gui=render_mode == "human",
            dynamics=dynamics,
        )
        self.estimator_name, self.estimator = self._resolve_estimator(estimator)
        in_situ_calibration = checked_bool(
            in_situ_calibration, "in_situ_calibration", allow_none=True
        )
        if in_situ_calibration is None:
            in_situ_calibration = bool(getattr(self.estimator, "in_situ_strains", False))
        if in_situ_calibration:
            self.sensor.in_situ = CalibrationFixture()
        kind = "raw" if self.estimator is None else "estimate"
        #: The observation type (its ``space``, ``encode`` and ``decode``).
        self.observer: ObservationType = make_observation(
            kind,
            self.sensor.num_samples,
            self.scope_config,
            scales,
        )
        self.observation_space = self.observer.space
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._max_rates = self.scope_config.max_rates
        self._renderer = None
        self._last_obs: np.ndarray | None = None
        self._truth: GroundTruth | None = None
        self._estimate: Estimate | None = None
        self._estimate_row = 0
        self._strains: np.ndarray | None = None
        self._clipped_total = 0
        self._needs_reset = True
        self._actuators_before = np.zeros(3)  # the state before the last control step

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        anatomy = options.get("anatomy")
        if anatomy is None:
            allowed = self.anatomy_candidates()
            anatomy = int(allowed[self.np_random.integers(len(allowed))])
        candidates = self.target_candidates(int(anatomy))
        target = options.get("target")
        if target is None:
            target = int(candidates[self.np_random.integers(len(candidates))])
        self.scene.select(int(anatomy), int(target))
        self.sim.reset(ActuatorState(insertion_mm=self.scope_config.insertion_range_mm[0]))
        self._actuators_before = self.sim.actuators.as_array()
        self.sensor.reset(self.np_random)
        if self.estimator is not None:
            self.estimator.reset()
        for teacher, _ in self._teachers.values():
            teacher.reset()
        self._clipped_total = 0
        self._needs_reset = False
        truth = self.sim.ground_truth()
        self.task.reset(truth, self.scene.target_mm)
        obs = self._observe(truth)
        return obs, self._info(truth, reward_terms=None, cost=0.0, fault=False, clipped=0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        target, clipped = self.prepare_step(action)
        self.sim.step(target, self.control_period_s)
        truth = self.read_truth()
        if truth is None:
            return self._fault(clipped)
        strains = self.measure(truth)
        return self.complete_step(truth, self.estimate(strains[None, :], [truth]), 0, clipped)

    # The pieces of step(), in order; the native vector env (ureteroscope_vector) runs the
    # physics and the estimator of many envs in one batch between them.
    def prepare_step(self, action: np.ndarray) -> tuple[ActuatorState, int]:
        """Check ``action`` and turn it into the actuator target of this step; returns the
        target and the number of clipped components."""
        self._require_reset()
        a = self._checked_action(action)
        current = self.sim.actuators.as_array()
        target, clipped = actuator_targets(current, a, self._max_rates, self.control_period_s)
        self.start_step(int(clipped), current)
        return ActuatorState.from_array(target), int(clipped)

    def start_step(self, clipped: int, actuators_before: np.ndarray) -> None:
        """Start a step whose action had ``clipped`` components clipped, from the actuator
        state ``actuators_before`` (3,) (insertion mm, roll rad, bend rad; :meth:`prepare_step`,
        or the native vector env, which computes all its sub-envs' targets at once with
        :func:`actuator_targets`): RuntimeError before a reset, else the count is kept for
        ``info["action_clipped_total"]`` and the state for the actuators' change that an
        estimator reading it gets (:meth:`actuator_row`)."""
        self._require_reset()
        self._clipped_total += clipped
        self._actuators_before = actuators_before

    def _require_reset(self) -> None:
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (and after a physics fault)")

    def read_truth(self, truth: GroundTruth | None = None) -> GroundTruth | None:
        """The ground truth after the physics of a step, None on a physics fault; ``truth``:
        the simulator's ground truth when the caller has read it already (the vector env reads
        all its scopes' in one call)."""
        if truth is None:
            truth = self.sim.ground_truth()
        if self.sim.physics_fault or not truth.is_finite():
            return None
        return truth

    def measure(self, truth: GroundTruth) -> np.ndarray:
        """The sensor's strains (M,) µε of ``truth`` (drawn from the env's generator)."""
        return self.record_measurement(
            truth, self.sensor.measure(truth.profile, self.control_period_s, self.np_random)
        )

    def record_measurement(self, truth: GroundTruth, strains: np.ndarray) -> np.ndarray:
        """Keep ``truth`` and the strains (M,) µε its sensor measured of it (:meth:`measure`, or
        the native vector env, which measures all its sub-envs' sensors in one call,
        :class:`~fbg_env.sensing.sensor_batch.SensorBatch`); returns the strains."""
        self._truth = truth
        self._strains = strains
        return strains

    def estimate(self, strains: np.ndarray, truth: list[GroundTruth]) -> Estimate | None:
        """The estimator's output for (B, M) strains (None for ``"raw"``); an estimator that
        reads the actuator state (``uses_actuators``) gets the scope's now."""
        if self.estimator is None:
            return None
        if not self.estimator.uses_actuators:
            return self.estimator.estimate(strains, truth=truth)
        return self.estimator.estimate_with_actuators(strains, self.actuator_row(), truth)

    def actuator_row(self) -> np.ndarray:
        """The actuator row an estimator reads (``uses_actuators``), (1, 6): the state now
        (insertion mm, roll rad, bend rad) and its change over the last control step (mm, rad,
        rad; zero after a reset)."""
        now = self.sim.actuators.as_array()
        return np.concatenate([now, now - self._actuators_before])[None, :]

    def complete_step(
        self,
        truth: GroundTruth,
        estimate: Estimate | None,
        row: int,
        clipped: int,
        observation: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Observation (from row ``row`` of ``estimate``), reward, flags and info of a step;
        ``observation``: the observation when the caller encoded it already (the native vector
        env encodes all its sub-envs' in one ``encode_rows`` call)."""
        if observation is None:
            obs = self._encode(estimate, row)
        else:
            self._estimate, self._estimate_row = estimate, row
            obs = self._last_obs = observation
        verdict = self.task.evaluate(truth)
        info = self._info(
            truth, verdict.reward_terms, verdict.cost, False, clipped, verdict.distance_mm
        )
        info["is_success"] = verdict.success
        return obs, verdict.reward, verdict.success, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        if self._renderer is None:
            self._renderer = SceneRenderer(self.sim, force_limit_n=self.task.config.force_limit_n)
        truth = self._truth if self._truth is not None else self.sim.ground_truth()
        image = self._renderer.render(truth)
        return image if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------ helpers
    def _resolve_estimator(self, estimator: str | Estimator) -> tuple[str, Estimator | None]:
        """``(name, estimator)``; ``(RAW, None)`` for the raw-strain observation."""
        if isinstance(estimator, Estimator):
            return estimator.name, estimator
        if estimator == estimator_registry.RAW:
            return estimator_registry.RAW, None
        return estimator, estimator_registry.make(estimator, num_nodes=self.sensor.num_samples)

    def target_candidates(self, anatomy_index: int) -> np.ndarray:
        """Indices of the targets of anatomy ``anatomy_index`` that ``target_group`` allows
        (ValueError if there are none)."""
        if not 0 <= anatomy_index < len(self.scene.anatomies):
            raise ValueError(
                f"anatomy index must be in [0, {len(self.scene.anatomies)}), got {anatomy_index}"
            )
        indices = self._group_indices(anatomy_index)
        if indices.size == 0:
            raise ValueError(f"anatomy {anatomy_index} has no {self.target_group} calyx")
        return indices

    def anatomy_candidates(self) -> np.ndarray:
        """Indices of the anatomies with at least one allowed target (ValueError if none)."""
        keep = [i for i in range(len(self.scene.anatomies)) if self._group_indices(i).size]
        if not keep:
            raise ValueError(
                f"no anatomy has a {self.target_group} target (anatomy_seed, num_anatomies or "
                "reachable_tolerance_mm)"
            )
        return np.asarray(keep, dtype=np.int64)

    def _group_indices(self, anatomy_index: int) -> np.ndarray:
        cached = self._candidates.get(anatomy_index)
        if cached is not None:
            return cached
        anatomy = self.scene.anatomies[anatomy_index]
        if self.target_group == "any":
            indices = np.arange(len(anatomy.targets_mm))
        elif self.target_group == "reachable":
            indices = reachable_targets(
                anatomy,
                self.scope_config,
                success_radius_mm=self.task.config.success_radius_mm,
                tolerance_mm=self.reachable_tolerance_mm,
                grid=ReachGrid(tip_start_mm=self.scene.tip_start_mm),
                cache_dir=self.scene.mesh_dir,  # beside the anatomy's meshes and grids
            )
        else:
            indices = np.asarray(anatomy.target_indices(self.target_group), dtype=np.int64)
        self._candidates[anatomy_index] = indices
        return indices

    def _checked_action(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a}")
        return a

    def _target_in_base_frame(self) -> np.ndarray:
        position, rotation = self.sim.base_pose(self.sim.actuators)
        return rotation.T @ (self.scene.target_mm - position)

    def _observe(self, truth: GroundTruth) -> np.ndarray:
        strains = self.measure(truth)
        return self._encode(self.estimate(strains[None, :], [truth]), 0)

    def _encode(self, estimate: Estimate | None, row: int) -> np.ndarray:
        """The observation of the latest strains and row ``row`` of ``estimate``."""
        a = self.sim.actuators
        actuators = self.observer.actuator_block(a.insertion_mm, a.roll_rad, a.bend_rad)
        target_base = self._target_in_base_frame()
        self._estimate, self._estimate_row = estimate, row
        obs = self.observer.encode(self._strains, estimate, target_base, actuators, row)
        self._last_obs = obs
        return obs

    def _fault(self, clipped: int):
        """A physics blow-up: truncate with the last good observation, never NaN."""
        self._needs_reset = True
        obs = self._last_obs if self._last_obs is not None else self.observation_space.low.copy()
        terms = {"progress": 0.0, "force_penalty": 0.0, "success": 0.0, "time": 0.0}
        info = self._info(self._truth, terms, 0.0, True, clipped)
        info["is_success"] = False
        return obs, 0.0, False, True, info

    def _info(
        self,
        truth: GroundTruth | None,
        reward_terms,
        cost: float,
        fault: bool,
        clipped: int,
        distance_mm: float | None = None,
    ) -> dict[str, Any]:
        """The step's ``info``; ``distance_mm`` is the tip's distance to the target when the
        task has just measured it (the same value; else measured here)."""
        info: dict[str, Any] = {
            "reward_terms": dict(reward_terms) if reward_terms is not None else {},
            "cost": float(cost),
            "physics_fault": bool(fault),
            "action_clipped": int(clipped),
            "action_clipped_total": int(self._clipped_total),
            "target_mm": self.scene.target_mm.copy(),
            "anatomy": int(self.scene.anatomy_index),
            "target": int(self.scene.target_index),
            "estimator": self.estimator_name,
        }
        if truth is not None:
            dominant = truth.dominant_contact
            info.update(
                tip_mm=truth.tip_position_world_mm.copy(),
                node_positions_mm=truth.node_positions_world_mm.copy(),
                distance_mm=(
                    distance_mm
                    if distance_mm is not None
                    else point_distance_mm(truth.tip_position_world_mm, self.scene.target_mm)
                ),
                contact_force_n=truth.max_contact_force_n,
                contact_location_mm=dominant.arc_mm if dominant else 0.0,
                contacts=[
                    {
                        "force_n": c.force_n,
                        "arc_mm": c.arc_mm,
                        "body": c.body,
                        "point_mm": c.point_world_mm.copy(),
                    }
                    for c in truth.contacts
                ],
            )
        if self._strains is not None:
            info["strains_ue"] = self._strains.copy()
        return info

    @property
    def refined_steps(self) -> int:
        """Control steps the simulator redid with refined substeps since the env was made (a
        robustness statistic, :attr:`ScopeSimulator.refined_steps
        <fbg_env.sim.simulator.ScopeSimulator.refined_steps>`)."""
        return self.sim.refined_steps

    @property
    def ground_truth(self) -> GroundTruth | None:
        """The latest ground truth (for evaluation only; never part of the observation)."""
        return self._truth

    @property
    def last_estimate(self) -> Estimate | None:
        """The estimator's latest output for this env, a batch of one (None for ``"raw"``)."""
        if self._estimate is None or self._estimate.batch_size == 1:
            return self._estimate
        return self._estimate.row(self._estimate_row)

    def privileged_observation(self, estimator: str = "oracle") -> np.ndarray:
        """This step's observation as ``estimator`` would have made it from the same strains,
        state and target: a teacher's view for teacher-student training (e.g. a scripted
        demonstrator on oracle estimates labelling a ``"raw"`` student). The env never uses it;
        estimators with memory (``+kalman``) keep their state between calls and are reset with
        the env. Call after ``reset``/``step``.
        """
        if self._truth is None or self._strains is None:
            raise RuntimeError("call reset() before privileged_observation()")
        if estimator == estimator_registry.RAW:
            raise ValueError("privileged_observation needs an estimator name, not 'raw'")
        teacher = self._teachers.get(estimator)
        if teacher is None:
            _, model = self._resolve_estimator(estimator)
            builder = make_observation(
                "estimate", self.sensor.num_samples, self.scope_config, ObservationScales()
            )
            teacher = self._teachers[estimator] = (model, builder)
        model, builder = teacher
        a = self.sim.actuators
        actuators = builder.actuator_block(a.insertion_mm, a.roll_rad, a.bend_rad)
        estimate = model.estimate_with_actuators(
            self._strains[None, :], self.actuator_row(), [self._truth]
        )
        return builder.from_estimate(estimate, 0, self._target_in_base_frame(), actuators)
