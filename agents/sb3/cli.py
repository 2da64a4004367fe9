"""``fbg train-agent``: its argument parser and entry point."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from agents.sb3.config import ALGOS, VEC_ENVS, AgentTrainConfig
from agents.sb3.evaluation import evaluate_policy_stats
from agents.sb3.hyperparams import (
    config_from_hyperparams,
    read_hyperparams,
    tuned_hyperparams_path,
)
from agents.sb3.seeds import train_seeds
from agents.sb3.training import train_agent
from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS
from fbg_env.sim.scope import DYNAMICS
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


#: ``fbg train-agent`` flags that override the (tuned) recipe: argparse dest -> config field.
_OVERRIDES = {
    "timesteps": "total_timesteps",
    "envs": "n_envs",
    "net": "net_arch",
    "lr": "learning_rate",
    "n_steps": "n_steps",
    "batch_size": "batch_size",
    "n_epochs": "n_epochs",
    "gamma": "gamma",
    "gae_lambda": "gae_lambda",
    "ent_coef": "ent_coef",
    "log_std_init": "log_std_init",
    "learning_starts": "learning_starts",
    "train_freq": "train_freq",
    "gradient_steps": "gradient_steps",
    "normalize_obs": "normalize_obs",
    "normalize_reward": "normalize_reward",
    "estimator": "estimator",
    "anatomies": "num_anatomies",
    "target_group": "target_group",
    "max_episode_steps": "max_episode_steps",
    "force_penalty": "force_penalty_per_n",
    "dynamics": "dynamics",
    "force_profile_bins": "force_profile_bins",
    "cost_penalty": "cost_penalty",
    "lagrangian": "lagrangian",
    "cost_limit": "cost_limit",
    "lambda_lr": "lambda_lr",
}


def _tunable(
    p: argparse.ArgumentParser, flag: str, kind, default, text: str, nargs: str | None = None
) -> None:
    """A flag that overrides the recipe: parsed as None when absent, so ``--tuned`` values
    survive (the help shows the untuned default)."""
    p.add_argument(
        flag,
        type=kind,
        nargs=nargs,
        default=None,
        help=f"{text} (default {default}; --tuned: from the file)",
    )


def config_from_arguments(args: argparse.Namespace) -> AgentTrainConfig:
    """The run's config: the defaults, or the rl_zoo3 recipe of ``--tuned`` / ``--hyperparams``,
    then every flag given on the command line (``ValueError`` on a bad value or file)."""
    config = AgentTrainConfig(algo=args.algo)
    if args.tuned and args.hyperparams is not None:
        raise ValueError("give --tuned or --hyperparams FILE, not both")
    recipe = tuned_hyperparams_path(args.algo) if args.tuned else args.hyperparams
    if recipe is not None:
        config = config_from_hyperparams(read_hyperparams(recipe), config)
    overrides = {
        field: getattr(args, dest)
        for dest, field in _OVERRIDES.items()
        if getattr(args, dest) is not None
    }
    if "net_arch" in overrides:
        overrides["net_arch"] = list(overrides["net_arch"])
    return replace(
        config,
        **overrides,
        vec_env=args.vec_env,
        env_workers=args.env_workers,
        seed=args.seed,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every,
        bc_episodes=args.bc_episodes,
        bc_epochs=args.bc_epochs,
        bc_dagger_iterations=args.bc_dagger_iterations,
        bc_dagger_episodes=args.bc_dagger_episodes,
        bc_log_std=args.bc_log_std,
        tensorboard_dir=args.tensorboard,
    ).validate()


def build_parser() -> argparse.ArgumentParser:
    """The ``fbg train-agent`` argument parser."""
    d = AgentTrainConfig()
    p = argparse.ArgumentParser(
        prog="fbg train-agent",
        description="Train an SB3 PPO/SAC agent on FBGUreteroscope-v0 (resumable; writes "
        "model.zip, checkpoints, learning_curve.csv/png into --out).",
    )
    p.add_argument("--algo", choices=ALGOS, default=d.algo)
    _tunable(p, "--estimator", str, d.estimator, "estimator name, or 'raw' (strains)")
    p.add_argument(
        "--tuned",
        action="store_true",
        help="start from the tuned rl_zoo3 recipe of --algo (agents/hyperparams/<algo>.yml); "
        "flags given here win",
    )
    p.add_argument(
        "--hyperparams",
        type=Path,
        default=None,
        metavar="FILE",
        help="start from another rl_zoo3 YAML file (its FBGUreteroscope-v0 entry)",
    )
    _tunable(p, "--timesteps", positive_int, d.total_timesteps, "env steps")
    _tunable(p, "--envs", positive_int, d.n_envs, "parallel envs")
    p.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        default=d.vec_env,
        help="native: the batched env, the scopes stepped together in one process (default); "
        "subproc: one process per env (SubprocVecEnv); dummy: envs one after another",
    )
    p.add_argument(
        "--env-workers",
        type=positive_int,
        default=d.env_workers,
        help="processes stepping the native env's scopes, this one and W-1 workers, each its "
        "share (default 1: all in this process; 2 on 2 cores: see benchmarks/bench_vector_env.py)",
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
    _tunable(p, "--net", positive_int, d.net_arch, "layer sizes", nargs="+")
    _tunable(p, "--lr", _positive_float, d.learning_rate, "learning rate")
    _tunable(p, "--n-steps", positive_int, d.n_steps, "PPO rollout per env")
    _tunable(p, "--batch-size", positive_int, d.batch_size, "minibatch size")
    _tunable(p, "--n-epochs", positive_int, d.n_epochs, "PPO epochs per rollout")
    _tunable(p, "--gamma", _positive_float, d.gamma, "discount per step")
    _tunable(p, "--gae-lambda", _positive_float, d.gae_lambda, "PPO GAE lambda")
    _tunable(p, "--ent-coef", _non_negative_float, d.ent_coef, "PPO entropy coefficient")
    _tunable(p, "--log-std-init", float, d.log_std_init, "PPO initial log std of the policy")
    _tunable(p, "--learning-starts", non_negative_int, d.learning_starts, "SAC warm-up steps")
    _tunable(p, "--train-freq", positive_int, d.train_freq, "SAC vector steps per update")
    _tunable(p, "--gradient-steps", positive_int, d.gradient_steps, "SAC steps per update")
    for flag, what in (("--normalize-obs", "observations"), ("--normalize-reward", "reward")):
        p.add_argument(
            flag,
            action=argparse.BooleanOptionalAction,
            default=None,
            help=f"VecNormalize the {what} (default off; --tuned: from the file)",
        )
    p.add_argument("--eval-every", type=non_negative_int, default=d.eval_every, help="timesteps")
    p.add_argument("--eval-episodes", type=positive_int, default=d.eval_episodes)
    p.add_argument("--checkpoint-every", type=non_negative_int, default=d.checkpoint_every)
    p.add_argument("--max-episode-steps", type=positive_int, default=None)
    _tunable(p, "--anatomies", positive_int, d.num_anatomies, "procedural anatomies per env")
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
        default=None,
        help=(
            "calyces targets are drawn from (default: any, the env's default task; see "
            "fbg_env.anatomy.reachability for 'reachable')"
        ),
    )
    p.add_argument(
        "--dynamics",
        choices=DYNAMICS,
        default=None,
        help="who integrates the scope chain (default: the env's: compiled in the native "
        "vector env, pybullet in single envs)",
    )
    p.add_argument(
        "--force-profile-bins",
        type=non_negative_int,
        default=None,
        help="append a coarse force profile of this many arc bins to the observation (the "
        "estimate's force distribution; default 0: the dominant contact only)",
    )
    p.add_argument(
        "--force-penalty",
        type=_non_negative_float,
        default=None,
        help="the env's reward penalty per N above the force limit (default: the env's 2; "
        "--tuned PPO-Lagrangian: 0, the limit enters through the cost only)",
    )
    p.add_argument(
        "--cost-penalty",
        type=_non_negative_float,
        default=None,
        help="reward subtracted per step over the force limit (initial lambda)",
    )
    p.add_argument(
        "--lagrangian",
        action="store_true",
        default=None,
        help="dual-ascent update of lambda",
    )
    _tunable(
        p, "--cost-limit", _non_negative_float, d.cost_limit, "per-step cost budget of the dual"
    )
    _tunable(p, "--lambda-lr", _non_negative_float, d.lambda_lr, "dual ascent step per episode")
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
    try:
        config = config_from_arguments(args)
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
