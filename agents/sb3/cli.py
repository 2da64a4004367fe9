"""``fbg train-agent``: its argument parser and entry point."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from agents.sb3.config import ALGOS, VEC_ENVS, AgentTrainConfig, valid_estimators
from agents.sb3.evaluation import evaluate_policy_stats
from agents.sb3.seeds import train_seeds
from agents.sb3.training import train_agent
from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS
from fbg_env.utils.cli_args import non_negative_int, positive_int
from fbg_env.utils.execution import (
    TaskFailures,
    add_backend_arguments,
    check_backend_arguments,
)


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``fbg train-agent`` argument parser."""
    d = AgentTrainConfig()
    p = argparse.ArgumentParser(
        prog="fbg train-agent",
        description="Train an SB3 PPO/SAC agent on FBGUreteroscope-v0 (resumable; writes "
        "model.zip, checkpoints, learning_curve.csv/png into --out).",
    )
    p.add_argument("--algo", choices=ALGOS, default=d.algo)
    p.add_argument("--estimator", default=d.estimator, help="estimator name, or 'raw' (strains)")
    p.add_argument("--timesteps", type=positive_int, default=d.total_timesteps, help="env steps")
    p.add_argument("--envs", type=positive_int, default=d.n_envs, help="parallel envs")
    p.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        default=d.vec_env,
        help="native: the batched env, the scopes stepped together in one process (default); "
        "subproc: one process per env (SubprocVecEnv); dummy: envs one after another",
    )
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, default=d.seed, help="training seed (one run)")
    seeds.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        metavar="S",
        help="one training per seed, each into --out/seed<S>/ (with --backend/--workers)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="with --seeds: trainings at once (default 1 locally; "
        "Ray: every core of a local instance, no cap on a cluster)",
    )
    add_backend_arguments(p)
    p.add_argument("--out", type=Path, default=Path("agent"), help="output directory")
    p.add_argument("--net", type=positive_int, nargs="+", default=d.net_arch, help="layer sizes")
    p.add_argument("--lr", type=_positive_float, default=d.learning_rate, help="learning rate")
    p.add_argument("--n-steps", type=positive_int, default=d.n_steps, help="PPO rollout per env")
    p.add_argument("--batch-size", type=positive_int, default=d.batch_size)
    p.add_argument("--eval-every", type=non_negative_int, default=d.eval_every, help="timesteps")
    p.add_argument("--eval-episodes", type=positive_int, default=d.eval_episodes)
    p.add_argument("--checkpoint-every", type=non_negative_int, default=d.checkpoint_every)
    p.add_argument("--max-episode-steps", type=positive_int, default=None)
    p.add_argument("--anatomies", type=positive_int, default=d.num_anatomies)
    p.add_argument(
        "--bc-episodes",
        type=non_negative_int,
        default=d.bc_episodes,
        help="scripted episodes to behaviour-clone before PPO (0: none)",
    )
    p.add_argument("--bc-epochs", type=positive_int, default=d.bc_epochs)
    p.add_argument("--bc-dagger-iterations", type=non_negative_int, default=d.bc_dagger_iterations)
    p.add_argument("--bc-dagger-episodes", type=positive_int, default=d.bc_dagger_episodes)
    p.add_argument("--bc-log-std", type=float, default=d.bc_log_std)
    p.add_argument(
        "--target-group",
        choices=TARGET_GROUPS,
        default=d.target_group,
        help=(
            "calyces targets are drawn from (default: any, the env's default task; see "
            "fbg_env.anatomy.reachability for 'reachable')"
        ),
    )
    p.add_argument(
        "--cost-penalty",
        type=_non_negative_float,
        default=None,
        help="reward subtracted per step over the force limit (initial lambda)",
    )
    p.add_argument("--lagrangian", action="store_true", help="dual-ascent update of lambda")
    p.add_argument(
        "--cost-limit",
        type=_non_negative_float,
        default=d.cost_limit,
        help="per-step cost budget of the dual ascent",
    )
    p.add_argument("--lambda-lr", type=_non_negative_float, default=d.lambda_lr)
    p.add_argument("--tensorboard", default=None, help="TensorBoard log dir (if installed)")
    p.add_argument("--no-resume", action="store_true", help="ignore checkpoints in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--final-eval",
        type=non_negative_int,
        default=0,
        help="episodes of a final deterministic evaluation (0: none)",
    )
    return p


def main_train_agent(argv: Sequence[str]) -> int:
    """``fbg train-agent``: parse ``argv``, train, print where the model went."""
    parser = build_parser()
    args = parser.parse_args(list(argv))
    check_backend_arguments(parser, args)
    if args.seeds is None and (args.backend != "local" or args.workers is not None):
        parser.error(
            "--backend ray and --workers distribute one training per seed: give --seeds S1 S2 ..."
        )
    valid = valid_estimators()
    if args.estimator not in valid:
        parser.error(f"unknown estimator {args.estimator!r}; valid names: {', '.join(valid)}")
    config = AgentTrainConfig(
        algo=args.algo,
        estimator=args.estimator,
        total_timesteps=args.timesteps,
        n_envs=args.envs,
        vec_env=args.vec_env,
        seed=args.seed,
        net_arch=list(args.net),
        learning_rate=args.lr,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every,
        max_episode_steps=args.max_episode_steps,
        num_anatomies=args.anatomies,
        target_group=args.target_group,
        bc_episodes=args.bc_episodes,
        bc_epochs=args.bc_epochs,
        bc_dagger_iterations=args.bc_dagger_iterations,
        bc_dagger_episodes=args.bc_dagger_episodes,
        bc_log_std=args.bc_log_std,
        tensorboard_dir=args.tensorboard,
        cost_penalty=args.cost_penalty,
        lagrangian=args.lagrangian,
        cost_limit=args.cost_limit,
        lambda_lr=args.lambda_lr,
    )
    try:
        config.validate()
    except ValueError as error:
        parser.error(str(error))
    if args.seeds is not None:
        return _train_seeds(parser, args, config)
    path = train_agent(config, args.out, resume=not args.no_resume, progress=not args.no_progress)
    print(f"wrote {path}")
    if args.final_eval > 0:
        stats = evaluate_policy_stats(
            path,
            config.estimator,
            args.final_eval,
            seed=config.seed + 20_000,
            max_episode_steps=config.max_episode_steps,
            num_anatomies=config.num_anatomies,
            target_group=config.target_group,
        )
        print(json.dumps(stats, indent=1))
    return 0


def _train_seeds(
    parser: argparse.ArgumentParser, args: argparse.Namespace, config: AgentTrainConfig
) -> int:
    """``fbg train-agent --seeds ...``: one training per seed (exit 1 if any failed)."""
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds must be distinct, got {args.seeds}")
    workers = args.workers
    if workers is None and args.backend == "local":
        workers = 1
    try:
        summaries = train_seeds(
            config,
            args.seeds,
            args.out,
            resume=not args.no_resume,
            final_eval=args.final_eval,
            backend=args.backend,
            workers=workers,
            ray_address=args.ray_address,
            progress=not args.no_progress,
        )
    except TaskFailures as error:
        print(f"fbg train-agent: {error}", file=sys.stderr)
        return 1
    except ValueError as error:  # e.g. more --envs than a Ray node has CPUs
        parser.error(str(error))
    for summary in summaries:
        print(f"seed {summary['seed']}: wrote {summary['model']}")
        if "final_eval" in summary:
            print(json.dumps(summary["final_eval"], indent=1))
    return 0
