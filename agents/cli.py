"""The ``fbg`` command line: one entry point, one subcommand per job.

Subcommands import their modules lazily, so ``fbg --help`` is instant and a subcommand only pays
for what it uses. Run ``fbg <subcommand> --help`` for its options.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from fbg_env.utils.cli_args import positive_int


def _render(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="fbg render",
        description="Render a procedural kidney with the bent scope inside (headless) to a PNG.",
    )
    parser.add_argument("--out", type=Path, default=Path("kidney.png"), help="PNG to write")
    parser.add_argument("--seed", type=int, default=0, help="anatomy seed")
    parser.add_argument("--bend-deg", type=float, default=None, help="tendon bend, deg (+-270)")
    parser.add_argument("--insertion-mm", type=float, default=None, help="insertion, mm")
    parser.add_argument("--width", type=positive_int, default=480, help="image width, px")
    parser.add_argument("--height", type=positive_int, default=360, help="image height, px")
    args = parser.parse_args(list(argv))
    from fbg_env import rendering

    bend = rendering.DEFAULT_BEND_DEG if args.bend_deg is None else args.bend_deg
    if abs(bend) > 270:
        parser.error(f"--bend-deg must be within +-270, got {bend}")
    insertion = rendering.DEFAULT_INSERTION_MM if args.insertion_mm is None else args.insertion_mm
    path = rendering.render_kidney_png(
        args.out,
        seed=args.seed,
        bend_deg=bend,
        insertion_mm=insertion,
        width=args.width,
        height=args.height,
    )
    print(f"wrote {path}")
    return 0


def _dataset(argv: Sequence[str]) -> int:
    from estimators.data import main_dataset

    return main_dataset(list(argv))


def _train_estimator(argv: Sequence[str]) -> int:
    from estimators.training import main_train

    return main_train(list(argv))


def _evaluate_estimators(argv: Sequence[str]) -> int:
    from estimators.evaluation.report import main_evaluate

    return main_evaluate(list(argv))


def _ablate(argv: Sequence[str]) -> int:
    from agents.ablation import main_ablate

    return main_ablate(list(argv))


def _train_agent(argv: Sequence[str]) -> int:
    from agents.sb3.cli import main_train_agent

    return main_train_agent(list(argv))


def _bench(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="fbg bench",
        description="Simulator and env throughput, as ratios from one run (benchmarks/ has the "
        "same measurements as scripts).",
    )
    parser.add_argument("--steps", type=positive_int, default=300, help="control steps per run")
    parser.add_argument("--estimators", nargs="+", default=["oracle", "raw"])
    parser.add_argument("--profile", action="store_true", help="print where env time goes")
    args = parser.parse_args(list(argv))
    from fbg_env.utils.benchmark import (
        env_profile,
        env_throughput,
        sensor_share,
        simulator_throughput,
    )

    for scene in ("free", "kidney"):
        result = simulator_throughput(steps=args.steps, scene=scene)
        control, bare = result["control"], result["bare"]
        print(
            f"[{scene}] control steps/s {control.per_second:.1f}, physics substeps/s "
            f"{result['substep'].per_second:.1f}, control step / bare stepSimulation "
            f"{control.seconds / bare.seconds:.2f}x"
        )
    for name in args.estimators:
        print(f"env steps/s with {name}: {env_throughput(name, steps=args.steps).per_second:.1f}")
    sensor_s, step_s = sensor_share(steps=args.steps)
    print(f"sensor model: {100 * sensor_s / step_s:.1f} % of an env step")
    if args.profile:
        print(env_profile("oracle", steps=min(args.steps, 200)))
    return 0


SUBCOMMANDS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    "render": (_render, "render the kidney and the bent scope to a PNG (headless)"),
    "dataset": (_dataset, "generate a simulated strain data set (static / dynamic / kidney)"),
    "train-estimator": (_train_estimator, "train an FC / LSTM / Conv1D estimator"),
    "evaluate-estimators": (_evaluate_estimators, "tables of estimator accuracy (paper format)"),
    "ablate": (_ablate, "every controller under every estimator: success, force, CIs"),
    "train-agent": (_train_agent, "train an SB3 PPO / SAC agent (resumable, Lagrangian cost)"),
    "bench": (_bench, "simulator / env throughput and where the time goes"),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``fbg <subcommand> [options]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    width = max(len(name) for name in SUBCOMMANDS)
    listing = "\n".join(f"  {name:<{width}}  {text}" for name, (_, text) in SUBCOMMANDS.items())
    usage = f"usage: fbg <subcommand> [options]\n\nsubcommands:\n{listing}\n"
    if not args or args[0] in ("-h", "--help"):
        print(usage)
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"fbg: unknown subcommand {name!r}\n\n{usage}", file=sys.stderr)
        return 2
    return SUBCOMMANDS[name][0](rest)


if __name__ == "__main__":
    raise SystemExit(main())
