"""Simulator throughput: physics substeps/s, control steps/s, and the share of bare pybullet.

Run: ``python benchmarks/bench_simulator.py [--steps N]``. Figures are from one run on a shared
machine: compare the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse

from fbg_env.utils.benchmark import simulator_throughput


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=400, help="control steps to time")
    args = parser.parse_args()
    for scene in ("free", "kidney"):
        result = simulator_throughput(steps=args.steps, scene=scene)
        control, substep, bare = result["control"], result["substep"], result["bare"]
        print(f"[{scene}]")
        print(f"  control steps/s            {control.per_second:10.1f}")
        print(
            f"  physics substeps/s         {substep.per_second:10.1f}  ({substep.count} substeps)"
        )
        print(f"  bare stepSimulation/s      {bare.per_second:10.1f}")
        print(
            f"  control step / its bare stepSimulation calls: {control.seconds / bare.seconds:.2f}x"
        )


if __name__ == "__main__":
    main()
