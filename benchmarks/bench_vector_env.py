"""Env steps/s of the native vector env (N scopes stepped together) against PandaReach-v3.

Blocks of PandaReach-v3 steps (random actions, one env), of the native
``FBGUreteroscope-v0`` vector env (``--num-envs`` sub-envs, ``--estimator``, in the kidney with
contact: seeded random actions that keep inserting, and the scripted force-aware controller per
sub-env) and of the single env (random actions) are alternated in one process, so all see the
same machine load; the ratios are what to read. Only the ``step`` calls are timed. Env steps
count every sub-env: a vector step of N sub-envs is N env steps.

Each in-process vector workload runs every block twice: as it is (the throughput columns) and
with timers on the parts of its step (the shares; the timers' own calls cost a few per cent,
so those steps are not counted in the throughput). The timers take (shares of the step): the
batched physics
(``BatchedPhysics.step``) and within it the pybullet calls (``stepSimulation``, joint states,
torques, bias forces, mass matrices) and the one compiled contact-and-solve call per substep;
the ground-truth read-out (``BatchedPhysics.ground_truths``, all sub-envs in one compiled
call); the estimator call; the sensor model (strains and noise of all sub-envs' sensors in
one :class:`~fbg_env.sensing.sensor_batch.SensorBatch` call);
each sub-env's output (``complete_step``: its reward and ``info``); the rest (actions checked
and turned into actuator targets, the observations of all sub-envs in one ``encode_rows``
call, the vector ``info`` and autoreset, glue).
The vector env runs with each ``dynamics``: ``"pybullet"`` (each scope's pybullet world steps
it) and ``"compiled"`` (the vector env's default: the step in the compiled call,
:mod:`fbg_env.sim.chain_dynamics`), and compiled in ``--workers`` shards
(:mod:`fbg_env.envs.sharded_vector`: shard 0 in this process, the others in worker processes;
the parts are not timed there, but the uncounted steps run there too, so that every row's
episodes go through the same states). The single env runs with its default, pybullet.

``--one-world`` first compares stepping N bare chains in one pybullet world against N one-chain
worlds (why each scope keeps its own client, :mod:`fbg_env.sim.batched`).

Run: ``pip install -e ".[bench]"`` then
``OMP_NUM_THREADS=1 python benchmarks/bench_vector_env.py`` (``--num-envs``, ``--blocks``,
``--steps``, ``--estimator``, ``--one-world``).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import fbg_env  # noqa: F401  (registers the id)
from agents.scripted import ForceAwareController
from fbg_env.sim.physics_client import PhysicsClient
from fbg_env.sim.scope import ScopeChain
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.utils.benchmark import Tally, Timed, make_panda, panda_block

#: The pybullet facade's methods a substep calls (timed together as "pybullet").
PYBULLET_CALLS = ("step", "joint_states", "set_joint_torques", "bias_forces", "mass_matrix")


class VectorWorkload:
    """The vector env driven by ``"random"`` actions (seeded, inserting) or ``"scripted"`` (one
    force-aware controller per sub-env), with timers on the parts of its step."""

    def __init__(
        self,
        num_envs: int,
        estimator: str,
        policy: str,
        seed: int = 0,
        workers: int = 1,
        reference: gym.Env | None = None,
        dynamics: str = "compiled",
    ) -> None:
        self.env = gym.make_vec(
            "FBGUreteroscope-v0",
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode="SameStep",
            estimator=estimator,
            target_group="reachable",
            num_workers=workers,
            dynamics=dynamics,
        )
        self.num_envs = num_envs
        self.policy = policy
        self.workers = workers
        self.rng = np.random.default_rng(seed)
        self.timers: dict[str, Timed] = {}
        # (object, attribute, the original and the timed callable) for each timed part
        self._swaps: list[tuple[object, str, object, object]] = []
        if workers == 1:  # the parts are timed in this process only
            self.timers = {
                name: Timed(lambda: None)
                for name in ("physics", "truth", "estimator", "sensor", "output")
            }
            self.timers["pybullet"] = Timed(lambda: None)
            self.timers["kernel"] = Timed(self.env.physics.kernel)
            self._instrument()
        if policy == "scripted":
            # The controllers read observations only; a sharded env's sub-envs live in its
            # workers, so they are made for an env of the same configuration (``reference``).
            subs = self.env.envs if workers == 1 else [reference] * num_envs
            self.controllers = [ForceAwareController.for_env(sub) for sub in subs]
        else:
            self.controllers = None
        self.obs, _ = self.env.reset(seed=seed)
        self.reset_counts()

    def reset_counts(self) -> None:
        """Forget the steps run so far (after the warm-up)."""
        self.tally = Tally()
        self.shares = dict.fromkeys(self.timers, 0.0)
        self.timed_seconds = 0.0
        self.contact_steps = self.all_steps = 0

    def _instrument(self) -> None:
        """Prepare the timed versions of the step's parts (switched on by ``run(timed=True)``)."""
        env = self.env
        physics = env.physics
        self.timers["physics"].call = physics.step
        swaps = [
            (env.physics, "step", self.timers["physics"]),
            (env.physics, "kernel", self.timers["kernel"]),
            (
                env.physics,
                "ground_truths",
                _shared(self.timers["truth"], env.physics.ground_truths),
            ),
            (env, "_measure", _shared(self.timers["sensor"], env._measure)),
        ]
        for sub in env.envs:
            swaps.append((sub, "complete_step", _shared(self.timers["output"], sub.complete_step)))
            for name in PYBULLET_CALLS:
                call = getattr(sub.sim.client, name)
                swaps.append((sub.sim.client, name, _shared(self.timers["pybullet"], call)))
        if env.shared_estimator is not None:
            estimator = env.shared_estimator
            swaps.append(
                (estimator, "estimate", _shared(self.timers["estimator"], estimator.estimate))
            )
        self._swaps = [(owner, name, getattr(owner, name), timed) for owner, name, timed in swaps]

    def _timed(self, on: bool) -> None:
        for owner, name, original, timed in self._swaps:
            setattr(owner, name, timed if on else original)

    def run(self, steps: int, timed: bool = False) -> None:
        """``steps`` vector steps; ``timed``: with the timers on the parts (their shares), and
        the throughput not counted (the timers' own calls cost a few per cent)."""
        self._timed(timed)
        try:
            self._run(steps, timed)
        finally:
            self._timed(False)

    def _run(self, steps: int, timed: bool) -> None:
        tally = Tally() if timed else self.tally
        before = {name: t.seconds for name, t in self.timers.items()}
        for _ in range(steps):
            if self.controllers is not None:
                actions = np.stack([c(o) for c, o in zip(self.controllers, self.obs, strict=True)])
            else:
                actions = self.rng.uniform(-1.0, 1.0, (self.num_envs, 3))
                actions[:, 0] = np.abs(actions[:, 0])
            start = time.perf_counter()
            self.obs, _, terminated, truncated, info = self.env.step(actions)
            tally.seconds += time.perf_counter() - start
            force = np.array(info["contact_force_n"])
            if "final_info" in info:  # an ended episode's step info (the reset's is on top)
                ended = info["_final_info"]
                force[ended] = info["final_info"]["contact_force_n"][ended]
            self.contact_steps += int(np.sum(force > 0.0))
            if self.controllers is not None:
                for i in np.flatnonzero(terminated | truncated):
                    self.controllers[i].reset()
        tally.steps += steps * self.num_envs
        self.all_steps += steps * self.num_envs
        if timed:
            self.timed_seconds += tally.seconds
            for name, t in self.timers.items():
                self.shares[name] += t.seconds - before[name]


def _shared(timer: Timed, call):
    """``call`` timed into ``timer`` (several callables add into one timer)."""

    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return call(*args, **kwargs)
        finally:
            timer.seconds += time.perf_counter() - start
            timer.calls += 1

    return timed


class SingleWorkload:
    """The single env on seeded random actions that keep inserting."""

    def __init__(self, estimator: str, seed: int = 0) -> None:
        self.env = gym.make("FBGUreteroscope-v0", estimator=estimator, target_group="reachable")
        self.rng = np.random.default_rng(seed)
        self.env.reset(seed=seed)
        self.tally = Tally()

    def run(self, steps: int) -> None:
        for _ in range(steps):
            action = self.rng.uniform(-1.0, 1.0, 3)
            action[0] = abs(action[0])
            start = time.perf_counter()
            _, _, terminated, truncated, _ = self.env.step(action)
            self.tally.seconds += time.perf_counter() - start
            if terminated or truncated:
                self.env.reset()
        self.tally.steps += steps


def one_world_check(num_chains: int, steps: int, rounds: int = 3) -> tuple[float, float]:
    """Seconds per substep of ``num_chains`` bare chains in one pybullet world and in one world
    each (random torques, alternated ``rounds`` times)."""
    config = ScopeConfig()
    rng = np.random.default_rng(0)
    shared = PhysicsClient(config.physics_timestep_s)
    together = [ScopeChain(shared, config, name=f"scope{i}") for i in range(num_chains)]
    apart = []
    for _ in range(num_chains):
        client = PhysicsClient(config.physics_timestep_s)
        apart.append((client, ScopeChain(client, config)))
    torques = rng.normal(0.0, 1.0, (steps, 2 * together[0].kinematics.num_joints))
    one = separate = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        for k in range(steps):
            for chain in together:
                chain.set_torques(torques[k])
            shared.step()
        one += time.perf_counter() - start
        start = time.perf_counter()
        for k in range(steps):
            for client, chain in apart:
                chain.set_torques(torques[k])
                client.step()
        separate += time.perf_counter() - start
    for client in [shared, *(c for c, _ in apart)]:
        client.close()
    return one / (rounds * steps), separate / (rounds * steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--num-envs", type=int, default=16, help="sub-envs of the vector env")
    parser.add_argument("--estimator", default="conv1d")
    parser.add_argument("--steps", type=int, default=200, help="env steps per block (per env)")
    parser.add_argument("--blocks", type=int, default=5, help="alternation rounds")
    parser.add_argument("--one-world", action="store_true", help="also time one shared world")
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes of the sharded rows (num_workers: this one and W-1 workers; 1: none)",
    )
    args = parser.parse_args()
    if args.steps < 1 or args.blocks < 1 or args.num_envs < 1:
        parser.error("--steps, --blocks and --num-envs must be >= 1")
    if not 1 <= args.workers <= args.num_envs:
        parser.error("--workers must be in [1, --num-envs]")
    try:
        panda = make_panda()
    except ImportError as error:
        parser.error(str(error))
    if args.one_world:
        one, separate = one_world_check(args.num_envs, 100)
        print(
            f"{args.num_envs} chains, one substep: one world {1e6 * one:.0f} us, "
            f"{args.num_envs} worlds {1e6 * separate:.0f} us ({one / separate:.2f}x)"
        )
    panda_rng = np.random.default_rng(0)
    panda_tally = Tally()
    single = SingleWorkload(args.estimator)
    vector = {
        (p, d, 1): VectorWorkload(args.num_envs, args.estimator, p, dynamics=d)
        for d in ("pybullet", "compiled")
        for p in ("random", "scripted")
    }
    if args.workers > 1:
        for p in ("random", "scripted"):
            vector[p, "compiled", args.workers] = VectorWorkload(
                args.num_envs, args.estimator, p, workers=args.workers, reference=single.env
            )
    vector_steps = max(1, args.steps // args.num_envs)
    if args.blocks * vector_steps < 100:
        # The sub-envs start and end their episodes together, so a vector step's cost moves with
        # the episodes' phase (5.4 ms where half the sub-envs touch a wall, 6.8 ms where all do,
        # for N=16 here): a short run reads the phase it hits (README, Performance).
        print(
            f"note: {args.blocks * vector_steps} counted vector steps a row; runs of fewer than "
            "100 read the episodes' phase more than the env (the README uses --blocks 6 "
            "--steps 400)"
        )
    for load in vector.values():  # warm up (compiled kernels, caches, the workers)
        load.run(30)
        load.run(5, timed=True)
        load.reset_counts()
    single.run(20)
    single.tally = Tally()
    panda_block(panda, 20, panda_rng, Tally())
    for _ in range(args.blocks):
        panda_block(panda, args.steps, panda_rng, panda_tally)
        single.run(args.steps)
        for load in vector.values():
            load.run(vector_steps)
            # Steps not counted in the throughput, with the parts timed (in-process rows); the
            # sharded rows run them too, so that every row's episodes go through the same states.
            load.run(vector_steps, timed=True)
    reference = panda_tally.per_second
    print(f"PandaReach-v3 (random actions): {reference:.0f} steps/s")
    print(
        f"single env, {args.estimator}, random: {single.tally.per_second:.0f} steps/s "
        f"({single.tally.per_second / reference:.2f}x Panda)"
    )
    header = (
        f"{'vector env':<36}{'env steps/s':>12}{'x Panda':>9}{'x single':>10}{'contact':>9}"
        f"{'physics':>9}{'pybullet':>10}{'kernel':>8}{'truth':>7}{'estim.':>8}{'sensor':>8}"
        f"{'output':>8}{'rest':>7}"
    )
    print(header)
    for (policy, dynamics, workers), load in vector.items():
        t, s = load.tally, load.shares
        label = f"N={args.num_envs} {policy}, {dynamics}"
        label += f", {workers} processes" if workers > 1 else ""
        row = (
            f"{label:<36}{t.per_second:>12.0f}"
            f"{t.per_second / reference:>8.2f}x{t.per_second / single.tally.per_second:>9.2f}x"
            f"{100 * load.contact_steps / load.all_steps:>8.0f}%"
        )
        if workers == 1:
            s, seconds = load.shares, load.timed_seconds
            parts = ("physics", "truth", "estimator", "sensor", "output")
            rest = seconds - sum(s[name] for name in parts)
            row += "".join(
                f"{100 * v / seconds:>{w}.0f}%"
                for v, w in (
                    (s["physics"], 8),
                    (s["pybullet"], 9),
                    (s["kernel"], 7),
                    (s["truth"], 6),
                    (s["estimator"], 7),
                    (s["sensor"], 7),
                    (s["output"], 7),
                    (rest, 6),
                )
            )
        print(row)
    refined = sum(sum(load.env.get_attr("refined_steps")) for load in vector.values())
    print(f"refined redos: {refined} of {sum(v.all_steps for v in vector.values())} env steps")
    for load in vector.values():
        load.env.close()


if __name__ == "__main__":
    main()
