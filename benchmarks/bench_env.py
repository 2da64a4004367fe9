"""Env steps/s per estimator (single process) against the bare physics inside, plus a profile.

Run: ``python benchmarks/bench_env.py [--steps N] [--estimators oracle raw ...] [--profile]``.
One run on a shared machine: read the ratios.
"""

from __future__ import annotations

import argparse

from fbg_env.benchmark import env_profile, env_throughput, sensor_share, simulator_throughput


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--estimators", nargs="+", default=["oracle", "raw"])
    parser.add_argument("--profile", action="store_true", help="print a cProfile of oracle steps")
    args = parser.parse_args()
    physics = simulator_throughput(steps=args.steps)
    bare_per_step = physics["bare"].seconds / args.steps
    print(f"{'estimator':<16}{'env steps/s':>12}{'step / bare physics':>22}")
    for name in args.estimators:
        result = env_throughput(name, steps=args.steps)
        ratio = (result.seconds / args.steps) / bare_per_step
        print(f"{name:<16}{result.per_second:>12.1f}{ratio:>21.2f}x")
    print(
        f"{'(simulator only)':<16}{physics['control'].per_second:>12.1f}"
        f"{physics['control'].seconds / physics['bare'].seconds:>21.2f}x"
    )
    sensor_s, step_s = sensor_share(steps=args.steps)
    print(
        f"FBG sensor model: {1e6 * sensor_s:.1f} us per measurement = "
        f"{100 * sensor_s / step_s:.1f} % of an oracle env step"
    )
    if args.profile:
        print(env_profile("oracle", steps=min(args.steps, 200)))


if __name__ == "__main__":
    main()
