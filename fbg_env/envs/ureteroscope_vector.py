"""FBGUreteroscope-v0 as a native Gymnasium vector env: N scopes stepped together.

``gym.make_vec("FBGUreteroscope-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``
makes a :class:`FBGUreteroscopeVectorEnv`. Sub-env ``i`` is an
:class:`~fbg_env.envs.ureteroscope_v0.FBGUreteroscopeEnv` (its state, task, reward and info
are the single env's own code), and a step runs the pieces of the single env's ``step`` for all
N with the expensive ones batched:

* the physics of all N control steps in lockstep (:class:`~fbg_env.sim.batched.BatchedPhysics`:
  with the default ``dynamics="compiled"``, one compiled call per control step for every scope,
  every substep's actuation, contact, implicit solve and the chain's step itself, pybullet's
  ``stepSimulation`` reproduced to rounding by :mod:`fbg_env.sim.chain_dynamics`; with
  ``dynamics="pybullet"`` one compiled call per substep for contact and solve, and pybullet
  steps each scope's own world);
* the ground truth of all N in one compiled call (:meth:`BatchedPhysics.ground_truths
  <fbg_env.sim.batched.BatchedPhysics.ground_truths>`: kinematics and merged contacts);
* the actions turned into actuator targets and step plans as (N, 3) arrays, the base rotations
  and poses as stacked 3x3 products;
* every sensor measured in one call (:class:`~fbg_env.sensing.sensor_batch.SensorBatch`: each
  device's strain operators stacked, each generator's own draws);
* one estimator call on the (N, M) strains (a stateless estimator is shared by all sub-envs; a
  stateful one, ``+kalman``, keeps one instance per sub-env and is called per sub-env);
* the observations encoded in one call (the observation type's ``encode_rows``) into one
  (N, D) buffer, and the infos gathered once per key.

Each batched piece computes what the single env's own code computes, with the same floating
point operations in the same order (numpy's stacked products are its matrix-by-matrix
products), so the tests hold sub-env ``i`` to a single env with the same ``dynamics`` bit for
bit; reward, task and info values are the sub-envs' own code.

Seeding, episodes and numbers are the single env's: sub-env ``i`` reset with seed ``s`` and
driven with the same actions reproduces ``gym.make("FBGUreteroscope-v0")`` reset with ``s``
(the tests hold them equal to float tolerance across the two dynamics, and bit for bit with the
same ``dynamics``), with the single env's ``max_episode_steps`` time limit applied here.
``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (as Gymnasium's ``SyncVectorEnv`` does), and
a list of N seeds (``None`` entries allowed) seeds them one by one.

Autoreset (``autoreset_mode``, also in ``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default,
Gymnasium's): the step after an episode's end resets that sub-env and returns its first
observation with reward 0; ``SAME_STEP``: the ending step resets at once, the ended episode's
last observation and info in ``info["final_obs"]`` / ``info["final_info"]`` (what SB3 needs,
:mod:`agents.sb3.vector`); ``DISABLED``: reset sub-envs with ``reset(options={"reset_mask":
mask})``. ``info`` follows the vector API: every key of the single env's info holds an array
over sub-envs with a boolean mask ``info["_key"]`` of the sub-envs that reported it.
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fbg_env.envs.ureteroscope_v0 import FBGUreteroscopeEnv, actuator_targets
from fbg_env.estimation.interface import Estimate, Estimator
from fbg_env.sensing.sensor_batch import SensorBatch
from fbg_env.sim.batched import BatchedPhysics
from fbg_env.sim.ground_truth import GroundTruth
from fbg_env.utils.validation import checked_int

#: The single env's episode step limit (the registered ``max_episode_steps``).
DEFAULT_MAX_EPISODE_STEPS = 400


class FBGUreteroscopeVectorEnv(VectorEnv):
    """``num_envs`` FBGUreteroscope-v0 envs stepped as one batch (see the module docstring).

    Args:
        num_envs: sub-envs, >= 1.
        max_episode_steps: steps after which an episode is truncated (None: no limit).
        autoreset_mode: an :class:`~gymnasium.vector.AutoresetMode` or its value string.
        estimator: as the single env's (a registry name or an
            :class:`~fbg_env.estimation.interface.Estimator`; a stateful instance can serve only
            ``num_envs=1``).
        dynamics: as the single env's; here ``"compiled"`` by default (pybullet's step
            reproduced in the batched compiled call, equal to it to rounding and 1.8-2.0x as
            fast as ``"pybullet"`` for N=16, see ``benchmarks/bench_vector_env.py``).
        **env_kwargs: the single env's other constructor arguments (``render_mode`` excepted:
            the vector env does not render).
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = DEFAULT_MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        estimator: str | Estimator = "oracle",
        dynamics: str = "compiled",
        **env_kwargs: Any,
    ) -> None:
        num_envs = checked_int(num_envs, "num_envs", minimum=1)
        max_episode_steps = checked_int(
            max_episode_steps, "max_episode_steps", minimum=1, allow_none=True
        )
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError as error:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, "
                f"got {autoreset_mode!r}"
            ) from error
        if env_kwargs.get("render_mode") is not None:
            raise ValueError("the vector env does not render; use the single env to render")
        env_kwargs.pop("render_mode", None)
        env_kwargs["dynamics"] = dynamics
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        first = FBGUreteroscopeEnv(estimator=estimator, **env_kwargs)
        shared = first.estimator is not None and not first.estimator.stateful
        if first.estimator is not None and first.estimator.stateful and self.num_envs > 1:
            if isinstance(estimator, Estimator):
                raise ValueError(
                    f"a stateful Estimator instance ({estimator.name}) can serve one env only; "
                    "pass its registry name so that each sub-env gets its own"
                )
        rest = [
            FBGUreteroscopeEnv(estimator=first.estimator if shared else estimator, **env_kwargs)
            for _ in range(self.num_envs - 1)
        ]
        #: The sub-envs (single envs, never stepped on their own by this class).
        self.envs: list[FBGUreteroscopeEnv] = [first, *rest]
        #: The estimator all sub-envs share, called once per step (None: per sub-env or raw).
        self.shared_estimator: Estimator | None = first.estimator if shared else None
        self.physics = BatchedPhysics([env.sim for env in self.envs])
        self._sensors = SensorBatch([env.sensor for env in self.envs])
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self.control_period_s = first.control_period_s
        self._max_rates = first.scope_config.max_rates
        self._observations = np.zeros(
            (self.num_envs, *self.single_observation_space.shape), dtype=np.float32
        )
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = np.zeros(self.num_envs, dtype=np.bool_)
        #: Per sub-env, the info dict of the last ``reset`` or ``step`` that the vector ``info``
        #: holds at its index ({} where it holds none), and the ended episode's last info
        #: (``info["final_info"]``'s, SAME_STEP mode; None where none ended): the same values,
        #: for an adapter that wants per-env dicts (SB3, :mod:`agents.sb3.vector`).
        self.sub_env_infos: list[dict[str, Any]] = []
        self.final_sub_env_infos: list[dict[str, Any] | None] = []
        self._clear_sub_env_infos()

    # ------------------------------------------------------------------ vector API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-envs (all, or those of ``options["reset_mask"]``, a (N,) bool array);
        ``seed``: an int (sub-env i gets ``seed + i``), a list of N seeds or None. Other
        ``options`` go to every reset sub-env (the single env's ``anatomy`` / ``target``)."""
        seeds = sub_env_seeds(seed, self.num_envs)
        options = dict(options) if options is not None else {}
        mask = checked_reset_mask(options.pop("reset_mask", None), self.num_envs)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        infos: dict[str, Any] = {}
        self._clear_sub_env_infos()
        for i in np.flatnonzero(mask):
            self._observations[i], info = self._reset_one(int(i), seeds[i], options or None)
            infos = self._add_info(infos, info, int(i))
            self.sub_env_infos[int(i)] = info
        return self._observations.copy(), infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its row of ``actions`` (N, 3) (see the module docstring for
        what happens at an episode's end in each autoreset mode)."""
        actions = checked_actions(actions, self.num_envs, self.single_action_space.shape)
        if not self._started.all():
            raise RuntimeError("call reset() before step()")
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        truncated = np.zeros(self.num_envs, dtype=np.bool_)
        infos: dict[str, Any] = {}
        stepping = np.ones(self.num_envs, dtype=np.bool_)
        self._clear_sub_env_infos()
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            stepping = ~self._autoreset
            for i in np.flatnonzero(self._autoreset):
                self._observations[i], info = self._reset_one(int(i), None, None)
                infos = self._add_info(infos, info, int(i))
                self.sub_env_infos[int(i)] = info
        elif self.autoreset_mode is AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                f"sub-envs {np.flatnonzero(self._autoreset).tolist()} ended their episodes: reset "
                "them with reset(options={'reset_mask': mask}) (autoreset is disabled)"
            )
        results = self._step_batch(np.flatnonzero(stepping), actions)
        entries: list[tuple[int, dict[str, Any]]] = []
        for i, (obs, reward, term, trunc, info) in results.items():
            self._elapsed[i] += 1
            if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                trunc = True
            self._observations[i] = obs
            rewards[i], terminated[i], truncated[i] = reward, term, trunc
            if self.autoreset_mode is AutoresetMode.SAME_STEP and (term or trunc):
                entries.append((i, {"final_obs": obs, "final_info": info}))
                self.final_sub_env_infos[i] = info
                self._observations[i], info = self._reset_one(i, None, None)
            entries.append((i, info))
            self.sub_env_infos[i] = info
        infos = self._add_infos(infos, entries)
        ended = terminated | truncated
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            self._autoreset[:] = False
        else:
            self._autoreset = ended
        return self._observations.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ sub-env access
    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``getattr(sub_env, name)`` of every sub-env, called with the arguments if callable."""
        return tuple(self.call_at(range(self.num_envs), name, *args, **kwargs))

    def call_at(self, indices: Sequence[int], name: str, *args: Any, **kwargs: Any) -> list[Any]:
        """:meth:`call` for the sub-envs ``indices`` only, in their order."""
        return [call_attribute(self.envs[int(i)], name, args, kwargs) for i in indices]

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute ``name`` of every sub-env."""
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any | Sequence[Any]) -> None:
        """Set attribute ``name`` of the sub-envs: one value for all, or a list of N."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr needs {self.num_envs} values, got {len(values)}")
        for env, value in zip(self.envs, values, strict=True):
            setattr(env, name, value)

    def set_attr_at(self, indices: Sequence[int], name: str, value: Any) -> None:
        """Set attribute ``name`` of the sub-envs ``indices`` to ``value``."""
        for i in indices:
            setattr(self.envs[int(i)], name, value)

    # ------------------------------------------------------------------ internals
    def _clear_sub_env_infos(self) -> None:
        self.sub_env_infos = [{} for _ in range(self.num_envs)]
        self.final_sub_env_infos = [None] * self.num_envs

    def _add_info(
        self, vector_infos: dict[str, Any], env_info: dict[str, Any], env_num: int
    ) -> dict[str, Any]:
        """Gymnasium's ``VectorEnv._add_info`` to the same arrays, masks and dtypes, without
        its fresh zero mask per key and call; the test holds the two equal."""
        return self._add_infos(vector_infos, [(env_num, env_info)])

    def _add_infos(
        self, vector_infos: dict[str, Any], entries: list[tuple[int, dict[str, Any]]]
    ) -> dict[str, Any]:
        """:meth:`_add_info` of every ``(env_num, info)`` of ``entries`` in their order (a
        later entry's value for the same key and sub-env wins), each key's values written
        into its array in one assignment: the same arrays, masks, dtypes and key order as one
        call per entry."""
        n = self.num_envs
        if not entries:
            return vector_infos
        keys = entries[0][1].keys()
        envs = [env_num for env_num, _ in entries]
        if all(env_info.keys() == keys for _, env_info in entries):
            # Every entry has the same keys (a step's sub-envs): gather each key's values once.
            per_key = {key: [env_info[key] for _, env_info in entries] for key in keys}
            env_nums = {key: envs for key in keys}
        else:
            per_key, env_nums = {}, {}
            for env_num, env_info in entries:
                for key, value in env_info.items():
                    per_key.setdefault(key, []).append(value)
                    env_nums.setdefault(key, []).append(env_num)
        everyone = list(range(n))
        for key, values in per_key.items():
            rows = env_nums[key]
            # every sub-env in order (a step's): a slice, no index list to convert
            index = slice(None) if rows == everyone else rows
            first = values[0]
            array = vector_infos.get(key)
            if key == "final_obs":
                if array is None:
                    array = np.full(n, fill_value=None, dtype=object)
                for env_num, value in zip(rows, values, strict=True):
                    array[env_num] = value
            elif isinstance(first, dict):
                array = self._add_infos(
                    vector_infos.get(key, {}), list(zip(rows, values, strict=True))
                )
            else:
                if array is None:
                    kind = type(first)
                    if kind in (int, float, bool) or issubclass(kind, np.number):
                        array = np.zeros(n, dtype=kind)
                    elif isinstance(first, np.ndarray):
                        array = np.zeros((n, *first.shape), dtype=first.dtype)
                    else:
                        array = np.full(n, fill_value=None, dtype=object)
                if array.dtype == object or len(values) == 1:
                    for env_num, value in zip(rows, values, strict=True):
                        array[env_num] = value
                elif isinstance(first, np.ndarray):
                    array[index] = np.stack(values)
                else:
                    array[index] = values
            mask = vector_infos.get(f"_{key}")
            if mask is None:
                mask = np.zeros(n, dtype=np.bool_)
            mask[index] = True
            vector_infos[key], vector_infos[f"_{key}"] = array, mask
        return vector_infos

    def _reset_one(
        self, i: int, seed: int | None, options: dict[str, Any] | None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        self._elapsed[i] = 0
        self._autoreset[i] = False
        self._started[i] = True
        return self.envs[i].reset(seed=seed, options=options)

    def _step_batch(
        self, rows: np.ndarray, actions: np.ndarray
    ) -> dict[int, tuple[np.ndarray, float, bool, bool, dict[str, Any]]]:
        """The single env's ``step`` for sub-envs ``rows``: physics and estimator batched."""
        rows = [int(i) for i in rows]
        if not rows:
            return {}
        # The single env's prepare_step for all rows at once: the same arithmetic per row.
        before = self.physics.actuator_rows(rows)
        targets, clipped = actuator_targets(
            before, actions[rows], self._max_rates, self.control_period_s
        )
        clipped_of = dict(zip(rows, clipped.tolist(), strict=True))
        before_of = dict(zip(rows, before, strict=True))
        for i in rows:
            self.envs[i].start_step(clipped_of[i], before_of[i])
        self.physics.step(rows, targets, self.control_period_s)
        results: dict[int, tuple] = {}
        good: list[int] = []
        truths: list[GroundTruth] = []
        read = self.physics.ground_truths(rows)
        for i in rows:
            env = self.envs[i]
            truth = env.read_truth(read[i])
            if truth is None:
                results[i] = env._fault(clipped_of[i])
                continue
            good.append(i)
            truths.append(truth)
        strains = self._measure(good, truths)
        actuators = self.physics.actuator_rows(good)  # the state now: estimator and observation
        rows_read = None  # the state and its change, for a shared estimator that reads them
        if self.shared_estimator is not None and self.shared_estimator.uses_actuators:
            changes = actuators - np.array([before_of[i] for i in good]).reshape(-1, 3)
            rows_read = np.hstack([actuators, changes])
        estimates = self._estimates(good, strains, truths, rows_read)
        observations = self._encode(good, estimates, strains, actuators)
        for row, (i, truth) in enumerate(zip(good, truths, strict=True)):
            estimate, index = estimates[row]
            results[i] = self.envs[i].complete_step(
                truth, estimate, index, clipped_of[i], observations[row]
            )
        return dict(sorted(results.items()))

    def _measure(self, rows: list[int], truths: list[GroundTruth]) -> np.ndarray:
        """The strains (len(rows), M) µε of the sub-envs ``rows`` measured of ``truths``, every
        sensor in one :meth:`SensorBatch.measure
        <fbg_env.sensing.sensor_batch.SensorBatch.measure>` call (each row the bits the
        sub-env's own ``measure`` draws), kept by each sub-env."""
        if not rows:
            return np.zeros((0, self.envs[0].sensor.num_samples))
        held = self._sensors.sensors
        if any(env.sensor is not sensor for env, sensor in zip(self.envs, held, strict=True)):
            self._sensors = SensorBatch([env.sensor for env in self.envs])  # a sensor was swapped
        strains = self._sensors.measure(
            rows, [truth.profile for truth in truths], self.control_period_s,
            [self.envs[i].np_random for i in rows],
        )  # fmt: skip
        for i, truth, row in zip(rows, truths, strains, strict=True):
            self.envs[i].record_measurement(truth, row)
        return strains

    def _encode(
        self,
        rows: list[int],
        estimates: list[tuple[Estimate | None, int]],
        strains: np.ndarray,
        actuators: np.ndarray,
    ) -> list[np.ndarray | None]:
        """The observations of the stepped sub-envs ``rows`` in one call of the observation's
        ``encode_rows`` (each row the bits the sub-env's own encoding gives it); None for a
        sub-env that encodes its own (one with its own stateful estimator)."""
        if not rows:
            return []
        if self.shared_estimator is None and self.envs[rows[0]].estimator is not None:
            return [None] * len(rows)
        positions, rotations = self.physics.base_pose_rows(rows)
        targets = np.stack([self.envs[i].scene.target_mm for i in rows])
        # The single env's rotation.T @ (target - position) for each sub-env: numpy's 3x3
        # products matrix by matrix, the same bits stacked.
        relative = np.matmul(np.swapaxes(rotations, 1, 2), (targets - positions)[:, :, None])
        observer = self.envs[rows[0]].observer
        batch = estimates[0][0]
        encoded = observer.encode_rows(
            strains, batch, relative[:, :, 0], observer.actuator_rows(actuators),
            np.array([index for _, index in estimates]),
        )  # fmt: skip
        return list(encoded)

    def _estimates(
        self,
        rows: list[int],
        strains: np.ndarray,
        truths: list[GroundTruth],
        actuators: np.ndarray | None,
    ) -> list[tuple[Estimate | None, int]]:
        """Per stepped sub-env, its estimate batch and row in it: one call for all with a shared
        estimator, one per sub-env otherwise (``strains``: (len(rows), M) µε; ``actuators``:
        (len(rows), 6), the state now and its change over the step, for a shared estimator
        that reads it, :meth:`FBGUreteroscopeEnv.actuator_row`; None for one that does not)."""
        if not rows:
            return []
        if self.shared_estimator is not None:
            batch = self.shared_estimator.estimate_with_actuators(strains, actuators, truths)
            return [(batch, row) for row in range(len(rows))]
        return [
            (self.envs[i].estimate(s[None, :], [t]), 0)
            for i, s, t in zip(rows, strains, truths, strict=True)
        ]


def sub_env_seeds(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """Each sub-env's reset seed: None for all, ``seed + i`` for an int, or a list of
    ``num_envs`` seeds (None entries allowed) taken as they are."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, Integral) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(num_envs)]
    if isinstance(seed, (list, tuple, np.ndarray)):
        if len(seed) != num_envs:
            raise ValueError(f"a list of seeds needs num_envs={num_envs} entries, got {len(seed)}")
        return [None if s is None else int(s) for s in seed]
    raise TypeError(f"seed must be an int, a list of ints or None, got {type(seed).__name__}")


def checked_reset_mask(mask: Any, num_envs: int) -> np.ndarray | None:
    """``options["reset_mask"]``: None (every sub-env), or a (num_envs,) bool array that selects
    at least one (ValueError otherwise)."""
    if mask is None:
        return None
    if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (num_envs,)):
        raise ValueError(f"options['reset_mask'] must be a bool array of shape ({num_envs},)")
    if not mask.any():
        raise ValueError("options['reset_mask'] must select at least one sub-env")
    return mask


def call_attribute(env: Any, name: str, args: tuple, kwargs: dict[str, Any]) -> Any:
    """``getattr(env, name)``, called with ``args`` and ``kwargs`` if it is callable."""
    attribute = getattr(env, name)
    return attribute(*args, **kwargs) if callable(attribute) else attribute


def checked_actions(actions: np.ndarray, num_envs: int, shape: tuple[int, ...]) -> np.ndarray:
    """``actions`` as float64 of shape ``(num_envs, *shape)``, finite (ValueError naming the
    sub-envs that are not)."""
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape != (num_envs, *shape):
        raise ValueError(
            f"actions must have shape ({num_envs}, {', '.join(map(str, shape))}), "
            f"got {actions.shape}"
        )
    if not np.all(np.isfinite(actions)):
        bad = np.flatnonzero(~np.all(np.isfinite(actions), axis=1)).tolist()
        raise ValueError(f"actions must be finite (sub-envs {bad} are not)")
    return actions


def make_vector_env(num_envs: int = 1, num_workers: int = 1, **kwargs: Any) -> gym.vector.VectorEnv:
    """The ``vector_entry_point`` of FBGUreteroscope-v0 (``gym.make_vec`` passes ``num_envs``,
    the spec's ``max_episode_steps`` and the keyword arguments): the in-process
    :class:`FBGUreteroscopeVectorEnv`, or with ``num_workers`` > 1 the
    :class:`~fbg_env.envs.sharded_vector.ShardedVectorEnv` of that many shards (this process and
    ``num_workers - 1`` worker processes)."""
    if checked_int(num_workers, "num_workers") == 1:
        return FBGUreteroscopeVectorEnv(num_envs=num_envs, **kwargs)
    from fbg_env.envs.sharded_vector import ShardedVectorEnv

    return ShardedVectorEnv(num_envs=num_envs, num_workers=num_workers, **kwargs)
