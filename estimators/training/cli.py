"""``fbg train-estimator``: its argument parser and entry point."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from estimators.data import load_datasets
from estimators.networks import DEFAULT_HYPERPARAMETERS, HEADS, KINDS
from estimators.training.config import FORCE_TARGETS, LR_SCHEDULES, TrainConfig
from estimators.training.loop import train_estimator
from fbg_env.utils.cli_args import non_negative_int, positive_int


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """The ``fbg train-estimator`` argument parser."""
    defaults = TrainConfig()
    parser = argparse.ArgumentParser(
        prog="fbg train-estimator",
        description="Train a learned shape/force estimator (paper Sec. III) on a strain data set.",
    )
    parser.add_argument("--kind", required=True, choices=KINDS, help="encoder")
    parser.add_argument(
        "--data",
        required=True,
        type=Path,
        nargs="+",
        help="StrainDataset file(s) (.npz); several are concatenated in order",
    )
    parser.add_argument("--out", required=True, type=Path, help="output checkpoint (.pt)")
    parser.add_argument("--head", choices=HEADS, default="paper", help="shape head variant")
    parser.add_argument(
        "--epochs", type=positive_int, default=defaults.max_epochs, help="maximum epochs"
    )
    parser.add_argument(
        "--patience", type=positive_int, default=defaults.patience, help="early-stop patience"
    )
    parser.add_argument("--seed", type=non_negative_int, default=defaults.seed, help="seed")
    parser.add_argument("--batch-size", type=positive_int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr, help="Adam learning rate")
    parser.add_argument(
        "--lr-schedule",
        choices=LR_SCHEDULES,
        default=defaults.lr_schedule,
        help="learning rate over training: constant (default: the paper's) or cosine (from "
        "--lr down to 0 at --epochs; TrainConfig.lr_schedule)",
    )
    parser.add_argument(
        "--shape-weight",
        type=float,
        default=defaults.shape_weight,
        help="weight of the shape loss against the two force losses (default 1: the paper's)",
    )
    parser.add_argument(
        "--location-weight",
        type=float,
        default=defaults.location_weight,
        help="weight of the scale-free force-location loss (TrainConfig.location_weight; "
        "default 0: the paper's recipe)",
    )
    parser.add_argument(
        "--sigma-nodes",
        type=float,
        default=defaults.sigma_nodes,
        help="width of the force-distribution target's Gaussian in node spacings "
        f"(TrainConfig.sigma_nodes; default {defaults.sigma_nodes:g}: the paper's)",
    )
    parser.add_argument(
        "--force-target",
        choices=FORCE_TARGETS,
        default=defaults.force_target,
        help="force-distribution target: the dominant contact's Gaussian (default: the "
        "paper's) or the envelope of every recorded contact's (TrainConfig.force_target)",
    )
    parser.add_argument(
        "--kernel-size",
        type=positive_int,
        default=None,
        help="Conv1D kernel size, odd (default "
        f"{DEFAULT_HYPERPARAMETERS['conv1d']['kernel_size']}; the paper gives none); "
        "--kind conv1d only",
    )
    parser.add_argument(
        "--actuator-inputs",
        action="store_true",
        help="the network also reads the actuator state (insertion, roll, bend) beside the "
        "strains (estimators/actuator_inputs.py); --kind conv1d only",
    )
    parser.add_argument(
        "--actuator-motion",
        action="store_true",
        help="as --actuator-inputs, and the actuators' change over the last control step too "
        "(the data must know it: StrainDataset.actuator_change); --kind conv1d only",
    )
    parser.add_argument(
        "--threads", type=positive_int, default=defaults.num_threads, help="torch CPU threads"
    )
    parser.add_argument("--no-resume", action="store_true", help="ignore a <out>.latest.pt")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main_train(argv: Sequence[str] | None = None) -> int:
    """``fbg train-estimator --kind K --data PATH --out PATH [--epochs N] [--seed S] ...``.

    Prints the validation metrics as JSON and returns 0; argument, data or configuration errors
    exit with status 2 and a one-line message.
    """
    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    missing = [str(path) for path in args.data if not path.is_file()]
    if missing:
        parser.error(f"--data: no such file {', '.join(missing)}")
    hyperparameters = {}
    if args.kernel_size is not None:
        if args.kind != "conv1d":
            parser.error(f"--kernel-size is for --kind conv1d, got --kind {args.kind}")
        hyperparameters["kernel_size"] = args.kernel_size
    for flag, level in (("actuator_inputs", 1), ("actuator_motion", 2)):
        if getattr(args, flag):
            if args.kind != "conv1d":
                name = "--" + flag.replace("_", "-")
                parser.error(f"{name} is for --kind conv1d, got --kind {args.kind}")
            hyperparameters["actuator_inputs"] = level  # the higher level wins (checked last)
    try:
        config = TrainConfig(
            kind=args.kind,
            head=args.head,
            max_epochs=args.epochs,
            patience=args.patience,
            seed=args.seed,
            batch_size=args.batch_size,
            lr=args.lr,
            lr_schedule=args.lr_schedule,
            shape_weight=args.shape_weight,
            location_weight=args.location_weight,
            sigma_nodes=args.sigma_nodes,
            force_target=args.force_target,
            hyperparameters=hyperparameters,
            num_threads=args.threads,
        )
        dataset = load_datasets(args.data)
        result = train_estimator(
            dataset, config, args.out, resume=not args.no_resume, progress=not args.no_progress
        )
    except ValueError as error:
        parser.error(str(error))
    report = {
        "out": str(result.checkpoint_path),
        "epochs_run": result.epochs_run,
        "best_epoch": result.best_epoch,
        "stopped_early": result.stopped_early,
        "train_time_s": round(result.train_time_s, 2),
        "metrics": result.metrics,
    }
    json.dump(report, sys.stdout, indent=2, default=float)
    print()
    return 0
