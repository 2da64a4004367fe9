"""Per-call cost of the chain's dynamics: pybullet's calls against the compiled ones.

For the default scope chain (40 revolute joints) at seeded random joint states, it times what
one substep needs, through the package's own call sites: the mass matrix
(``PhysicsClient.mass_matrix`` against ``ChainModel.mass_matrix``), the bias torques
(``PhysicsClient.bias_forces`` against ``ChainModel.bias_torques``), and the step (pybullet's
torques, ``stepSimulation`` and joint-state read against the compiled ``euler_step``, which
includes its own mass matrix). The calls alternate in blocks, so both see the same load.

Run: ``python benchmarks/bench_chain_dynamics.py`` (``--calls``, ``--blocks``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from fbg_env.sim.chain_dynamics import ChainModel, bias_torques, euler_step
from fbg_env.sim.scope import MAX_JOINT_SPEED
from fbg_env.sim.simulator import ScopeSimulator


def _per_call_us(call: Callable[[int], object], calls: int) -> float:
    start = time.perf_counter()
    for k in range(calls):
        call(k)
    return 1e6 * (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--calls", type=int, default=500, help="calls per block")
    parser.add_argument("--blocks", type=int, default=5, help="alternation rounds")
    args = parser.parse_args()
    if args.calls < 1 or args.blocks < 1:
        parser.error("--calls and --blocks must be >= 1")
    sim = ScopeSimulator()
    client, scope = sim.client, sim.scope
    model: ChainModel = scope.model
    arrays = model.arrays
    rng = np.random.default_rng(0)
    q = rng.normal(0.0, 0.05, (args.calls, model.dof))
    qd = rng.normal(0.0, 0.5, (args.calls, model.dof))
    torque = rng.normal(0.0, 10.0, (args.calls, model.dof))
    h = sim.config.physics_timestep_s

    def pybullet_step(k: int) -> object:
        scope.set_torques(torque[k])
        client.step()
        return scope.joint_state()

    def compiled_step(k: int) -> object:
        bias = bias_torques(q[k], qd[k], *arrays)
        return euler_step(q[k], qd[k], torque[k], bias, h, MAX_JOINT_SPEED, *arrays)

    rows = {
        "mass matrix": (
            lambda k: client.mass_matrix(scope.name, q[k]),
            lambda k: model.mass_matrix(q[k]),
        ),
        "bias torques": (
            lambda k: client.bias_forces(scope.name, q[k], qd[k]),
            lambda k: model.bias_torques(q[k], qd[k]),
        ),
        "step (torques, step, state)": (pybullet_step, compiled_step),
    }
    totals = {name: [0.0, 0.0] for name in rows}
    for pair in rows.values():  # warm up (compiled code, caches)
        for call in pair:
            _per_call_us(call, min(args.calls, 20))
    for _ in range(args.blocks):
        for name, pair in rows.items():
            for i, call in enumerate(pair):
                totals[name][i] += _per_call_us(call, args.calls) / args.blocks
    print(f"{'per call (us)':<30}{'pybullet':>10}{'compiled':>10}{'ratio':>8}")
    for name, (pybullet_us, compiled_us) in totals.items():
        print(
            f"{name:<30}{pybullet_us:>10.1f}{compiled_us:>10.1f}{pybullet_us / compiled_us:>7.1f}x"
        )
    sim.close()


if __name__ == "__main__":
    main()
