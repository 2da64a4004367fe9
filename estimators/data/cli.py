"""``fbg dataset``: generate a static, dynamic or kidney strain data set and save it (.npz)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from estimators.data.container import KINDS, StrainDataset
from estimators.data.generation import (
    MOTIONS,
    generate_dynamic,
    generate_kidney,
    generate_static,
)
from estimators.data.protocols import SWEEPS
from fbg_env.sensing.sensor_noise import SensorNoiseConfig
from fbg_env.utils.cli_args import non_negative_int, positive_int
from fbg_env.utils.execution import (
    TaskFailures,
    add_backend_arguments,
    check_backend_arguments,
)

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
        "--workers",
        type=positive_int,
        default=None,
        help="worker processes (default: all cores; with --ray-address: no cap)",
    )
    parser.add_argument(
        "--device-seed",
        type=non_negative_int,
        default=None,
        help="one device for every sample/trajectory, its calibration drawn from this seed (the "
        "paper's platform); default: a new device per sample (static, kidney) or trajectory",
    )
    parser.add_argument(
        "--in-situ-calibration",
        action="store_true",
        help="run the in-situ calibration routine on every device (a few known bends before "
        "use) and record the strains corrected to the nominal device's",
    )
    parser.add_argument(
        "--max-force",
        type=float,
        default=None,
        help="largest probe force, N (static and dynamic only; default: the task's 0.5 N force "
        "limit, the paper's sensing range)",
    )
    parser.add_argument(
        "--sweep",
        choices=SWEEPS,
        default=None,
        help="dynamic only: turn-back (the default) bends back where the contact passes "
        "--max-force, keeping the forces in the static range as the paper's dynamic setups; "
        "full always sweeps to 270 deg and back against the held probe",
    )
    kidney = parser.add_argument_group("kidney only")
    kidney.add_argument(
        "--motion",
        choices=MOTIONS,
        default=None,
        help="sweeps (insert, bend out and back; the default) or random waypoints over the "
        "whole actuator range with force-aware back-offs (the kidney-domain training set)",
    )
    kidney.add_argument(
        "--anatomies", type=positive_int, default=None, help="kidneys drawn from --seed (4)"
    )
    kidney.add_argument(
        "--waypoints", type=positive_int, default=None, help="waypoints per trajectory (8)"
    )
    spread = parser.add_argument_group(
        "devices outside the training range (robustness sets; static and kidney only)"
    )
    spread.add_argument(
        "--transfer-std",
        type=float,
        default=None,
        help="per-grating strain-transfer spread, relative (default 0.08)",
    )
    spread.add_argument(
        "--angle-std-deg", type=float, default=None, help="grating angle spread, deg (default 3)"
    )
    spread.add_argument(
        "--temperature-std-c",
        type=float,
        default=None,
        help="temperature offset spread, degC (default 1; any kind)",
    )
    add_backend_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


_GENERATORS: dict[str, Callable[..., StrainDataset]] = {
    "static": generate_static,
    "dynamic": generate_dynamic,
    "kidney": generate_kidney,
}


def main_dataset(argv: Sequence[str] | None = None) -> int:
    """``fbg dataset static|dynamic|kidney --out PATH [--samples N] [--seed S] [--workers W]
    [--backend local|ray [--ray-address HOST:PORT]]``.

    Generates, saves atomically (the driver writes; workers return rows), prints timing and
    statistics as JSON; returns 0 (1 if a task failed: then nothing is written).
    """
    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    check_backend_arguments(parser, args)
    count = args.samples if args.samples is not None else _DEFAULT_COUNTS[args.kind]
    seed = args.seed if args.seed is not None else _DEFAULT_SEEDS[args.kind]
    options = {} if args.device_seed is None else {"device_seed": args.device_seed}
    if args.in_situ_calibration:
        options["in_situ_calibration"] = True
    kidney_only = {  # flag: (generate_kidney argument, value)
        "--motion": ("motion", args.motion),
        "--anatomies": ("num_anatomies", args.anatomies),
        "--waypoints": ("num_waypoints", args.waypoints),
    }
    given = {flag: pair for flag, pair in kidney_only.items() if pair[1] is not None}
    if given and args.kind != "kidney":
        parser.error(f"{', '.join(given)} apply to kidney data sets only")
    options.update(dict(given.values()))
    angle = None if args.angle_std_deg is None else math.radians(args.angle_std_deg)
    device = {"transfer_std_rel": args.transfer_std, "angle_std_rad": angle}
    device = {k: v for k, v in device.items() if v is not None}
    if device and args.kind == "dynamic":
        parser.error("--transfer-std and --angle-std-deg apply to static and kidney sets")
    options.update(device)
    if args.sweep is not None:
        if args.kind != "dynamic":
            parser.error("--sweep applies to dynamic sets only")
        options["sweep"] = args.sweep
    if args.max_force is not None:
        if args.kind == "kidney":
            parser.error("--max-force applies to static and dynamic sets")
        options["max_force_n"] = args.max_force
    try:
        if args.temperature_std_c is not None:
            options["noise"] = SensorNoiseConfig(temperature_offset_std_c=args.temperature_std_c)
        dataset = _GENERATORS[args.kind](
            count,
            seed=seed,
            workers=args.workers,
            progress=not args.no_progress,
            backend=args.backend,
            ray_address=args.ray_address,
            **options,
        )
    except ValueError as error:  # bad values: a one-line usage error, nothing written
        parser.error(str(error))
    except TaskFailures as error:
        print(f"fbg dataset: {error}\nnothing was written", file=sys.stderr)
        return 1
    path = dataset.save(args.out)
    report = {
        "out": str(path),
        "timing": dataset.metadata["timing"],
        "diagnostics": dataset.metadata["diagnostics"],
        "stats": dataset.metadata["stats"],
    }
    print(json.dumps(report, indent=2))
    return 0
