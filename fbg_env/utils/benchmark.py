"""Throughput measurements of the simulator and the environment (scripts in ``benchmarks/``).

Machines here are shared and noisy: every figure is reported together with a ratio measured in
the same run (a control step against the bare ``stepSimulation`` calls it contains), and nothing
here is asserted by tests.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import fbg_env  # noqa: F401  (registers the ids gym.make uses below)
from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator


@dataclass(frozen=True)
class Throughput:
    """One measurement: ``count`` operations in ``seconds``."""

    label: str
    count: int
    seconds: float

    @property
    def per_second(self) -> float:
        return self.count / self.seconds if self.seconds > 0 else float("nan")

    @property
    def microseconds_each(self) -> float:
        return 1e6 * self.seconds / self.count if self.count else float("nan")


@dataclass
class Tally:
    """Accumulated time and counts of one workload of an alternating benchmark."""

    steps: int = 0
    seconds: float = 0.0
    physics_s: float = 0.0
    estimator_s: float = 0.0
    in_contact: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def per_second(self) -> float:
        return self.steps / self.seconds if self.seconds else float("nan")


class Timed:
    """Wraps a callable, adding up the seconds spent in it (and counting the calls)."""

    def __init__(self, call: Callable) -> None:
        self.call = call
        self.seconds = 0.0
        self.calls = 0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.call(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start
            self.calls += 1


def make_panda() -> gym.Env:
    """panda-gym's ``PandaReach-v3``, reset with seed 0 (the reference of the env benchmarks;
    ImportError naming the extra if panda-gym is missing)."""
    try:
        import panda_gym  # noqa: F401
    except ImportError as error:
        raise ImportError('PandaReach-v3 needs panda-gym: pip install -e ".[bench]"') from error
    panda = gym.make("PandaReach-v3")
    panda.reset(seed=0)
    return panda


def panda_block(env: gym.Env, steps: int, rng: np.random.Generator, tally: Tally) -> None:
    """``steps`` steps of ``env`` with uniform random actions from ``rng``, resetting at episode
    ends; only the ``step`` calls are timed, into ``tally``."""
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, 3).astype(np.float32)
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        tally.seconds += time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    tally.steps += steps


def median_seconds(fn: Callable[[], object], number: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time of ``number`` calls of ``fn``, s (one call first
    warms caches and compiled kernels)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return statistics.median(times)


def _time(label: str, count: int, body: Callable[[], None]) -> Throughput:
    start = time.perf_counter()
    body()
    return Throughput(label, count, time.perf_counter() - start)


def scripted_actions(rng: np.random.Generator, steps: int) -> np.ndarray:
    """A plausible operator: advance, bend toward a calyx, roll a little; random wobble on top."""
    t = np.arange(steps)
    plan = np.stack(
        [np.where(t < steps // 2, 0.6, -0.2), 0.3 * np.sin(t / 15.0), 0.8 * np.cos(t / 40.0)],
        axis=1,
    )
    return np.clip(plan + rng.normal(0.0, 0.2, size=plan.shape), -1.0, 1.0)


class _TimedStep:
    """Wraps ``PhysicsClient.step`` to add up the time spent inside ``stepSimulation``."""

    def __init__(self, step: Callable[[], None]) -> None:
        self._step = step
        self.seconds = 0.0
        self.calls = 0

    def __call__(self) -> None:
        start = time.perf_counter()
        self._step()
        self.seconds += time.perf_counter() - start
        self.calls += 1


def actuate(sim: ScopeSimulator, action: np.ndarray, control_period_s: float = 0.05) -> None:
    """One control step of ``sim`` under a normalised action (rates as fractions of the scope's
    limits, like the env's)."""
    c = sim.config
    rates = c.max_rates
    target = sim.actuators.as_array() + np.asarray(action) * rates * control_period_s
    sim.step(ActuatorState.from_array(target), control_period_s)


def trace(
    sim: ScopeSimulator, actions: np.ndarray, control_period_s: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Tip path (K, 3) world mm and largest contact force (K,) N of ``sim`` under ``actions``."""
    tips, forces = [], []
    for action in actions:
        actuate(sim, action, control_period_s)
        truth = sim.ground_truth()
        tips.append(truth.tip_position_world_mm)
        forces.append(truth.max_contact_force_n)
    return np.array(tips), np.array(forces)


def simulator_throughput(
    steps: int = 400, seed: int = 0, control_period_s: float = 0.05, scene: str = "kidney"
) -> dict[str, Throughput]:
    """Control steps/s and physics substeps/s of the default chain in a kidney (or free space)
    under scripted operator actions, and the time spent in the bare ``stepSimulation`` calls
    inside them."""
    if scene not in ("kidney", "free"):
        raise ValueError(f"scene must be 'kidney' or 'free', got {scene!r}")
    world = KidneyScene(sample_kidney(np.random.default_rng(seed))) if scene == "kidney" else None
    sim = ScopeSimulator(scene=world)
    sim.reset()
    actions = scripted_actions(np.random.default_rng(seed), steps)
    sim.step(sim.actuators, control_period_s)  # warm up: compiled kernels load or compile
    sim.reset()
    timed = _TimedStep(sim.client.step)
    sim.client.step = timed  # type: ignore[method-assign]

    def control() -> None:
        for action in actions:
            actuate(sim, action, control_period_s)
            sim.ground_truth()
            if sim.physics_fault:
                sim.reset()

    control_run = _time("control step (chain + contacts + ground truth)", steps, control)
    sim.close()
    return {
        "control": control_run,
        "substep": Throughput("physics substep (all of it)", timed.calls, control_run.seconds),
        "bare": Throughput("bare stepSimulation", timed.calls, timed.seconds),
    }


def force_traces(
    steps: int = 200, seed: int = 0, control_period_s: float = 0.05
) -> dict[str, np.ndarray]:
    """Largest contact force (N) per control step of one scripted actuation in a seeded
    kidney, with the SDF tissue contact (``"sdf"``) and with pybullet's mesh contact
    (``"mesh"``, 10 ms substeps as it needs); also the tip paths (``"sdf_tip"``,
    ``"mesh_tip"``, world mm)."""
    actions = scripted_actions(np.random.default_rng(seed), steps)
    out: dict[str, np.ndarray] = {}
    for contact in ("sdf", "mesh"):
        scene = KidneyScene(sample_kidney(np.random.default_rng(seed)))
        if contact == "mesh":  # the first version's settings: 10 ms substeps, M every 50 ms
            config = ScopeConfig(physics_timestep_s=0.01)
            sim = ScopeSimulator(config, scene, contact="mesh", mass_matrix_every=5)
        else:
            sim = ScopeSimulator(scene=scene)
        sim.reset()
        out[f"{contact}_tip"], out[contact] = trace(sim, actions, control_period_s)
        sim.close()
    return out


def env_throughput(estimator: str, steps: int = 400, seed: int = 0) -> Throughput:
    """Env steps/s with ``estimator`` in the loop, scripted operator actions."""
    env = gym.make("FBGUreteroscope-v0", estimator=estimator)
    env.reset(seed=seed)
    actions = scripted_actions(np.random.default_rng(seed), steps)

    def run() -> None:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    result = _time(f"env step ({estimator})", steps, run)
    env.close()
    return result


def env_profile(estimator: str = "oracle", steps: int = 200, top: int = 12) -> str:
    """cProfile of env steps: where the time goes (sorted by own time)."""
    env = gym.make("FBGUreteroscope-v0", estimator=estimator)
    env.reset(seed=0)
    actions = scripted_actions(np.random.default_rng(0), steps)
    profiler = cProfile.Profile()
    profiler.enable()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    profiler.disable()
    env.close()
    out = io.StringIO()
    pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def sensor_share(steps: int = 200, repeats: int = 2000) -> tuple[float, float]:
    """(sensor measurement time, env step time) in s, oracle env with scripted actions: the
    share of a control step the FBG sensor model costs."""
    env = gym.make("FBGUreteroscope-v0", estimator="oracle")
    env.reset(seed=0)
    step = env_throughput("oracle", steps=steps)
    inner = env.unwrapped
    profile = inner.sim.ground_truth().profile
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(repeats):
        inner.sensor.measure(profile, 0.05, rng)
    per_measurement = (time.perf_counter() - start) / repeats
    env.close()
    return per_measurement, step.seconds / step.count
