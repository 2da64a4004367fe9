"""``fbg dataset``: generate a static, dynamic or kidney strain data set and save it (.npz)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path

from estimators.data.container import KINDS, StrainDataset
from estimators.data.generation import generate_dynamic, generate_kidney, generate_static
from fbg_env.utils.cli_args import non_negative_int, positive_int

# ---------------------------------------------------------------------- CLI
_DEFAULT_COUNTS = {"static": 6224, "dynamic": 20, "kidney": 8}
_DEFAULT_SEEDS = {"static": 0, "dynamic": 1, "kidney": 2}


def build_parser() -> argparse.ArgumentParser:
    """The ``fbg dataset`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="fbg dataset",
        description="Generate a simulated strain data set (static / dynamic / kidney) to a .npz.",
    )
    parser.add_argument("kind", choices=KINDS, help="which data set to generate")
    parser.add_argument("--out", required=True, type=Path, help="output file (.npz)")
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help="samples (static) or trajectories (dynamic, kidney); default "
        + ", ".join(f"{k} {v}" for k, v in _DEFAULT_COUNTS.items()),
    )
    parser.add_argument(
        "--seed",
        type=non_negative_int,
        default=None,
        help="root seed; default " + ", ".join(f"{k} {v}" for k, v in _DEFAULT_SEEDS.items()),
    )
    parser.add_argument(
        "--workers", type=positive_int, default=None, help="worker processes (default: all cores)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


_GENERATORS: dict[str, Callable[..., StrainDataset]] = {
    "static": generate_static,
    "dynamic": generate_dynamic,
    "kidney": generate_kidney,
}


def main_dataset(argv: Sequence[str] | None = None) -> int:
    """``fbg dataset static|dynamic|kidney --out PATH [--samples N] [--seed S] [--workers W]``.

    Generates, saves atomically, prints timing and statistics as JSON; returns 0.
    """
    args = build_parser().parse_args(None if argv is None else list(argv))
    count = args.samples if args.samples is not None else _DEFAULT_COUNTS[args.kind]
    seed = args.seed if args.seed is not None else _DEFAULT_SEEDS[args.kind]
    dataset = _GENERATORS[args.kind](
        count, seed=seed, workers=args.workers, progress=not args.no_progress
    )
    path = dataset.save(args.out)
    report = {
        "out": str(path),
        "timing": dataset.metadata["timing"],
        "diagnostics": dataset.metadata["diagnostics"],
        "stats": dataset.metadata["stats"],
    }
    print(json.dumps(report, indent=2))
    return 0
