"""Env steps/s in the kidney, with contact, as a ratio to panda-gym's PandaReach-v3.

Blocks of steps of PandaReach-v3 (random actions) and of FBGUreteroscope-v0 (per estimator: the
scripted force-aware controller, which presses on the walls, and uniform random actions) are
alternated in one process, so both see the same machine load; the ratios are what to read. Only
the envs' ``step`` calls are timed (not the agent choosing the action, nor resets).
Every block of our env runs twice: as it is (``steps/s`` and ``x Panda``) and with timers on
the physics (two ways) and the estimator (the ratios below; the timers' own calls cost a few
per cent, so those steps are not in the throughput). It also counts steps in contact and
refined redos. ``step/physics`` is a whole env step over ``ScopeSimulator.step``
(lenient: that includes the simulator's own Python glue). ``step/(pb+contact)`` is a whole env
step over the time inside pybullet's functions (every call through the package's facade,
:mod:`fbg_env.sim.physics_client`) plus the compiled contact and implicit-solve kernels the
simulator calls per substep, timed at their Python call sites (``substep_torques`` in
:mod:`fbg_env.sim.simulator`; the separate kernels in :mod:`fbg_env.sim.sdf_contact` and
:mod:`fbg_env.sim.scope` where the fused call does not apply). Issue 10's targets read off the
table: a whole env step at most 1.5x its physics (strictly: ``step/(pb+contact)``; with
``--dynamics compiled`` the compiled mass matrix, bias torques and step stand in for pybullet's),
``estimator adds`` (the estimator's time over the rest of the step) at most 25 %, and
``x Panda`` at least 1.0x (aim 2x); ``estimator %`` is its share of the whole step.

Run: ``pip install -e ".[bench]"`` then ``python benchmarks/bench_env.py`` (``--steps``,
``--blocks``, ``--estimators``). One run on a shared machine: read the ratios.
"""

from __future__ import annotations

import argparse
import time
import types

import gymnasium as gym
import numpy as np

import fbg_env  # noqa: F401  (registers the id)
import fbg_env.sim.chain_dynamics as chain_dynamics
import fbg_env.sim.physics_client as physics_client
import fbg_env.sim.scope as scope_module
import fbg_env.sim.sdf_contact as sdf_contact
import fbg_env.sim.simulator as simulator
from agents.scripted import ForceAwareController
from fbg_env.utils.benchmark import Tally, Timed, make_panda, panda_block

#: The compiled contact and solve kernels the simulator calls per substep, by module (the
#: fused substep where it applies, else the separate contact and solve kernels).
_KERNELS = {
    simulator: ("substep_torques",),
    sdf_contact: (
        "wall_and_sheath_contact",
        "wall_and_sheath_depths",
        "element_forces",
        "contact_matrices",
    ),
    scope_module: ("implicit_torques", "euler_step"),
    # dynamics="compiled": the chain's mass matrix, bias torques and step (pybullet's own work).
    chain_dynamics: ("mass_matrix", "bias_torques"),
}


class StrictPhysics:
    """Adds up the seconds spent inside pybullet's functions (as the facade calls them) and
    inside the compiled contact and solve kernels, process-wide (read as differences)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._swaps: list[tuple[object, str, object, object]] = []

    def _timed(self, call):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start

        return timed

    def prepare(self) -> None:
        """Make the timed stand-ins: the facade's ``pb`` through timed wrappers, and the
        kernels' names (switched on and off with :meth:`switch`)."""
        pybullet = physics_client.pb
        wrapped = types.SimpleNamespace()
        for name in dir(pybullet):
            value = getattr(pybullet, name)
            setattr(wrapped, name, self._timed(value) if callable(value) else value)
        self._swaps = [(physics_client, "pb", pybullet, wrapped)]
        for module, names in _KERNELS.items():
            for name in names:
                call = getattr(module, name)
                self._swaps.append((module, name, call, self._timed(call)))

    def switch(self, on: bool) -> None:
        """Time the physics (``on``) or run it as it is."""
        for owner, name, original, timed in self._swaps:
            setattr(owner, name, timed if on else original)


STRICT = StrictPhysics()


class Workload:
    """One env and how it is driven: ``"scripted"`` (the force-aware controller on the env's
    own observations) or ``"random"`` (seeded uniform actions)."""

    def __init__(self, estimator: str, policy: str, dynamics: str, seed: int = 0) -> None:
        self.env = gym.make(
            "FBGUreteroscope-v0", estimator=estimator, target_group="reachable", dynamics=dynamics
        )
        inner = self.env.unwrapped
        self.physics = Timed(inner.sim.step)
        self._swaps = [(inner.sim, "step", inner.sim.step, self.physics)]
        self.estimate = None
        if inner.estimator is not None:
            self.estimate = Timed(inner.estimator.estimate)
            estimate = inner.estimator.estimate
            self._swaps.append((inner.estimator, "estimate", estimate, self.estimate))
        self.policy = policy
        self.rng = np.random.default_rng(seed)
        self.controller = ForceAwareController.for_env(self.env) if policy == "scripted" else None
        self.obs, _ = self.env.reset(seed=seed)
        self.tally = Tally()
        self.timed = Tally()

    def run(self, steps: int, timed: bool = False) -> None:
        """``steps`` env steps; ``timed``: with timers on the physics and the estimator (their
        ratios, into ``self.timed``), else as it is (the throughput, into ``self.tally``)."""
        for owner, name, original, wrapper in self._swaps:
            setattr(owner, name, wrapper if timed else original)
        STRICT.switch(timed)
        try:
            self._run(steps, self.timed if timed else self.tally)
        finally:
            STRICT.switch(False)
            for owner, name, original, _ in self._swaps:
                setattr(owner, name, original)

    def _run(self, steps: int, tally: Tally) -> None:
        physics0 = self.physics.seconds
        strict0 = STRICT.seconds
        estimate0 = self.estimate.seconds if self.estimate else 0.0
        for _ in range(steps):
            if self.controller is not None:
                action = self.controller(self.obs)
            else:
                action = self.rng.uniform(-1.0, 1.0, 3)
            start = time.perf_counter()  # the env's step only, not the agent's
            self.obs, _, terminated, truncated, info = self.env.step(action)
            tally.seconds += time.perf_counter() - start
            tally.in_contact += info["contact_force_n"] > 0.0
            if terminated or truncated:
                self.obs, _ = self.env.reset()
                if self.controller is not None:
                    self.controller.reset()
        tally.steps += steps
        tally.physics_s += self.physics.seconds - physics0
        tally.extra["strict_s"] = tally.extra.get("strict_s", 0.0) + (STRICT.seconds - strict0)
        if self.estimate:
            tally.estimator_s += self.estimate.seconds - estimate0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200, help="steps per block")
    parser.add_argument("--blocks", type=int, default=5, help="alternation rounds")
    parser.add_argument("--estimators", nargs="+", default=["oracle", "conv1d"])
    parser.add_argument(
        "--dynamics",
        nargs="+",
        default=["pybullet", "compiled"],
        choices=["pybullet", "compiled"],
        help="who integrates the chain (the env's dynamics argument)",
    )
    args = parser.parse_args()
    if args.steps < 1 or args.blocks < 1:
        parser.error("--steps and --blocks must be >= 1")
    try:
        panda = make_panda()
    except ImportError as error:
        parser.error(str(error))
    STRICT.prepare()
    panda_rng = np.random.default_rng(0)
    panda_tally = Tally()
    workloads = {
        (name, policy, dynamics): Workload(name, policy, dynamics)
        for dynamics in args.dynamics
        for name in args.estimators
        for policy in ("scripted", "random")
    }
    for load in workloads.values():  # warm up (compiled kernels, caches)
        load.run(20)
        load.run(5, timed=True)
        load.tally, load.timed = Tally(), Tally()
    panda_block(panda, 20, panda_rng, Tally())
    for _ in range(args.blocks):
        panda_block(panda, args.steps, panda_rng, panda_tally)
        for load in workloads.values():
            load.run(args.steps)  # the throughput
            load.run(args.steps, timed=True)  # the same kind of steps with the timers on
    print(f"PandaReach-v3 (random actions): {panda_tally.per_second:.0f} steps/s")
    header = (
        f"{'dynamics':<10}{'estimator':<18}{'actions':<10}{'steps/s':>9}{'x Panda':>9}"
        f"{'in contact':>12}"
        f"{'step/physics':>14}{'step/(pb+contact)':>19}{'estimator %':>13}"
        f"{'estimator adds':>16}{'refined %':>11}"
    )
    print(header)
    for (name, policy, dynamics), load in workloads.items():
        u, t = load.tally, load.timed
        refined = load.env.unwrapped.sim.refined_steps
        total_steps = u.steps + t.steps + 25
        print(
            f"{dynamics:<10}{name:<18}{policy:<10}{u.per_second:>9.0f}"
            f"{u.per_second / panda_tally.per_second:>8.2f}x"
            f"{100 * (u.in_contact + t.in_contact) / (u.steps + t.steps):>11.0f}%"
            f"{t.seconds / t.physics_s:>13.2f}x"
            f"{t.seconds / t.extra['strict_s']:>18.2f}x"
            f"{100 * t.estimator_s / t.seconds:>12.1f}%"
            f"{100 * t.estimator_s / (t.seconds - t.estimator_s):>15.1f}%"
            f"{100 * refined / total_steps:>10.2f}%"
        )


if __name__ == "__main__":
    main()
