"""The estimator ablation: every controller under every estimator on the same paired episodes.

A *cell* is one (controller, estimator, episode seed). Seeds are paired across estimators: the
episode with seed ``s`` resets with ``reset(seed=s, options={"anatomy": a, "target": t})`` where
``(a, t)`` is drawn from ``numpy.random.default_rng(s)`` among the anatomies and targets the
env's ``target_group`` allows (default ``"any"``, the env's: every calyx; ``"reachable"``: those
with a free-space path,
see :mod:`fbg_env.anatomy.reachability`), so every estimator (and controller) faces the same
anatomy, target and sensor draw. Cells are tasks of :func:`fbg_env.utils.execution.map_unordered`
(``backend="local"``: processes here; ``"ray"``: one Ray task per cell, on a local instance or a
cluster). A task returns its record; the driver alone writes it, atomically, to
``out_dir/cells/<controller>__<estimator>__seed<s>.json`` as it arrives; a rerun (on either
backend) skips cells whose file exists (an interrupted sweep resumes), then aggregates. A failing
cell is reported by its key; the others are kept and the sweep raises
:class:`~fbg_env.utils.execution.TaskFailures` at the end.

Per episode: success, time to target (s; NaN if not reached), mean and max true contact force
(N), fraction of steps over the force limit (``info["cost"]``), mean estimation tip error (mm,
estimator tip vs. ground truth, base frame) and mean force error (mN, where the estimator gives
force; NaN otherwise). Aggregates per (controller, estimator): mean and a 95% percentile-bootstrap
confidence interval (2000 resamples, ``numpy.random.default_rng(0)``; a single episode gives a
degenerate interval).

Outputs: ``ablation.md`` (Markdown table), ``ablation.csv`` and ``ablation.png`` (success rate and
over-limit fraction per estimator with CI error bars). Command line: ``fbg ablate --help``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from contextlib import closing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from agents.ablation_report import (
    METRICS,
    SCRIPTED,
    aggregate,
    bootstrap_ci,
    markdown_table,
    write_reports,
)
from agents.pretrained import pretrained_policies, resolve_policy
from agents.rollout import (
    Episode,
    Policy,
    base_env,
    deterministic,
    env_estimator_choices,
    load_policy,
    make_env,
    make_policy_env,
)
from agents.rollout import run_episode as run_rollout
from agents.scripted import ForceAwareController
from estimators.registry import available_estimators, default_estimators
from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS, check_target_group
from fbg_env.estimation.registry import RAW
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.cli_args import non_negative_int, positive_int
from fbg_env.utils.execution import (
    TaskFailures,
    add_backend_arguments,
    check_backend,
    check_backend_arguments,
    describe_error,
    map_unordered,
)
from fbg_env.utils.paths import PathArg, as_path
from fbg_env.utils.validation import checked_int


@dataclass(frozen=True)
class Cell:
    """One episode of the sweep: ``controller`` (``"scripted"`` or a policy path) under
    ``estimator`` with episode ``seed``."""

    controller: str
    estimator: str
    seed: int
    num_anatomies: int = 1
    max_steps: int | None = None
    target_group: str = "any"
    anatomy_seed: int = 0

    @property
    def key(self) -> str:
        name = "scripted" if self.controller == SCRIPTED else "policy-" + Path(self.controller).stem
        safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in self.estimator)
        group = "" if self.target_group == "any" else f"__{self.target_group}"
        anatomy = "" if self.anatomy_seed == 0 else f"__anatomy{self.anatomy_seed}"
        return f"{name}__{safe}{group}{anatomy}__seed{self.seed}"


def _shipped_labels() -> list[str]:
    return [f"{name} under {p.estimator}" for name, p in pretrained_policies().items()]


def controller_label(controller: str) -> str:
    """Short display name: ``scripted`` or ``policy:<file stem>``."""
    return SCRIPTED if controller == SCRIPTED else f"policy:{Path(controller).stem}"


# ---------------------------------------------------------------------------- one episode
def episode_options(seed: int, env) -> dict[str, int]:
    """The (anatomy, target) of episode ``seed``: a pure function of the seed and the env's
    anatomies and ``target_group`` (paired across estimators and controllers)."""
    rng = np.random.default_rng(seed)
    base = base_env(env)
    anatomies = base.anatomy_candidates()
    anatomy = int(anatomies[rng.integers(len(anatomies))])
    targets = base.target_candidates(anatomy)
    return {"anatomy": anatomy, "target": int(targets[rng.integers(len(targets))])}


def run_paired_episode(env: gym.Env, act: Policy | None, seed: int, **kwargs: Any) -> Episode:
    """Episode ``seed`` on its paired anatomy and target (:func:`episode_options`), as the
    ablation runs it (for scripts that replay the ablation's episodes):
    :func:`agents.rollout.run_episode` with ``kwargs`` (``on_reset``, ``max_steps``, ...)."""
    return run_rollout(env, act, seed=seed, options=episode_options(seed, env), **kwargs)


def run_episode(cell: Cell) -> dict[str, Any]:
    """Run one cell's episode and return its per-episode record (JSON-serialisable)."""
    env_kwargs = {
        "estimator": cell.estimator,
        "anatomy_seed": cell.anatomy_seed,
        "num_anatomies": cell.num_anatomies,
        "target_group": cell.target_group,
    }
    model = None if cell.controller == SCRIPTED else load_policy(cell.controller)
    # a policy's env has its own observation layout (e.g. a force profile), stored in its zip
    env = (
        make_env(**env_kwargs)
        if model is None
        else make_policy_env(model, cell.controller, **env_kwargs)
    )
    try:
        base = base_env(env)
        if model is None:
            controller = ForceAwareController.for_env(env)
            act, on_reset = controller, controller.reset
        else:
            act, on_reset = deterministic(model), None
        options = episode_options(cell.seed, env)  # recorded with the episode
        episode = run_rollout(
            env,
            act,
            seed=cell.seed,
            options=options,
            on_reset=on_reset,
            max_steps=cell.max_steps,
            track_estimates=True,
        )
        forces, costs = episode.forces_n, episode.costs
        tip_errors, force_errors = episode.tip_errors_mm, episode.force_errors_mn
        return {
            "controller": controller_label(cell.controller),
            "estimator": cell.estimator,
            "seed": cell.seed,
            "target_group": cell.target_group,
            "anatomy": options["anatomy"],
            "target": options["target"],
            "steps": episode.steps,
            "success": float(episode.success),
            "time_to_target_s": (
                episode.steps * base.control_period_s if episode.success else math.nan
            ),
            "mean_force_n": float(np.mean(forces)) if forces else 0.0,
            "max_force_n": float(np.max(forces)) if forces else 0.0,
            "over_limit_fraction": float(np.mean(costs)) if costs else 0.0,
            "tip_error_mm": float(np.mean(tip_errors)) if tip_errors else math.nan,
            "force_error_mn": float(np.mean(force_errors)) if force_errors else math.nan,
            "force_limit_n": base.task.config.force_limit_n,
            "physics_fault": episode.physics_fault,
            "wall_time_s": episode.wall_time_s,
        }
    finally:
        env.close()


# ---------------------------------------------------------------------------- files
def _write_json_atomic(path: Path, record: dict[str, Any]) -> None:
    atomic_write(path, lambda s: json.dump(record, s, allow_nan=True, indent=1), binary=False)


def cell_record(cell: Cell) -> dict[str, Any]:
    """The task of one cell, wherever it runs: its episode's record plus the cell itself (what
    resume compares). Writes nothing; the driver stores it (:func:`_store_cell`)."""
    record = run_episode(cell)
    record["cell"] = asdict(cell)
    return record


def _store_cell(path: Path, record: dict[str, Any]) -> None:
    """The driver's write of one finished cell (atomic: an interrupted sweep leaves whole files)."""
    _write_json_atomic(path, record)


# ---------------------------------------------------------------------------- the sweep
def _check_estimators(estimators: Sequence[str]) -> list[str]:
    valid = env_estimator_choices()
    unknown = [e for e in estimators if e not in valid]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; valid names: {', '.join(valid)}")
    return list(dict.fromkeys(estimators))


def build_cells(
    estimators: Sequence[str],
    controllers: Sequence[str],
    seeds: Sequence[int],
    num_anatomies: int = 1,
    max_steps: int | None = None,
    target_group: str = "any",
    anatomy_seed: int = 0,
    pinned: Sequence[tuple[str, str]] = (),
) -> list[Cell]:
    """Every (controller, estimator, seed), then every (policy, its estimator, seed) of
    ``pinned``; ``scripted`` × ``raw`` is skipped (the scripted controller needs an estimated
    tip, see :mod:`agents.scripted`)."""
    pairs = [
        (controller, estimator)
        for controller in controllers
        for estimator in estimators
        if not (controller == SCRIPTED and estimator == RAW)
    ]
    pairs += [pair for pair in pinned if pair not in pairs]
    return [
        Cell(
            controller,
            estimator,
            int(seed),
            num_anatomies,
            max_steps,
            target_group,
            int(anatomy_seed),
        )
        for controller, estimator in pairs
        for seed in seeds
    ]


def run_ablation(
    estimators: Sequence[str],
    controllers: Sequence[str] = (SCRIPTED,),
    seeds: Sequence[int] | None = None,
    episodes: int = 10,
    anatomies: int = 1,
    workers: int | None = 1,
    out_dir: PathArg = "ablation",
    quick: bool = False,
    max_steps: int | None = None,
    target_group: str = "any",
    anatomy_seed: int = 0,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    pinned: Sequence[tuple[str, str]] = (),
) -> dict[str, Any]:
    """Run (or resume) the sweep and write its reports.

    Every unfinished cell is one task of :func:`fbg_env.utils.execution.map_unordered`; this
    process (the driver) alone writes each returned record to ``out_dir/cells/<key>.json``,
    atomically, as it arrives, so an interrupted sweep (any backend) resumes with only the cells
    that have no file, on any backend.

    Args:
        estimators: estimator names (``available_estimators()``, plus ``"raw"`` for policies).
        controllers: ``"scripted"`` and/or paths to SB3 PPO/SAC zips.
        seeds: episode seeds (default ``range(episodes)``); paired across estimators.
        episodes: episodes per (controller, estimator) when ``seeds`` is None.
        anatomies: ``num_anatomies`` of the env; episode ``s`` draws its anatomy and target from
            ``default_rng(s)``.
        workers: tasks at once (1 with ``"local"`` runs in this process; see
            :func:`~fbg_env.utils.execution.map_unordered` for None and for Ray).
        out_dir: where ``cells/`` and the reports go.
        quick: cap episodes at 100 steps (unless ``max_steps`` is given).
        max_steps: cap on steps per episode (None: the env's 400-step limit).
        target_group: the env's ``target_group``: ``"any"`` (default, the env's: every calyx),
            a calyx group, or ``"reachable"`` (a free-space path,
            :mod:`fbg_env.anatomy.reachability`).
        anatomy_seed: the env's ``anatomy_seed`` (anatomies ``anatomy_seed + i``); seeds other
            than 0 are anatomies the defaults never use.
        backend: ``"local"`` (processes here) or ``"ray"`` (one Ray task per cell).
        ray_address: the Ray cluster to join (``backend="ray"``; None starts a local instance).
        progress: show a tqdm bar of finished cells.
        pinned: extra ``(policy path, estimator)`` pairs, each run under that estimator only
            (a policy trained on one estimator's observations, e.g. the shipped ones of
            :mod:`agents.pretrained`), on the same seeds.

    Raises:
        TaskFailures: after the sweep, if any cell raised (the other cells are stored; no
            report is written).

    Returns:
        ``{"rows": aggregated rows, "records": per-episode records, "computed": keys run now,
        "paths": report paths, "table": Markdown}``.
    """
    if episodes < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1 (or None), got {workers}")
    check_backend(backend, ray_address)
    if anatomies < 1:
        raise ValueError(f"anatomies must be >= 1, got {anatomies}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    checked_int(anatomy_seed, "anatomy_seed", minimum=0)
    check_target_group(target_group)
    estimators = _check_estimators(estimators)
    pinned = [(str(path), estimator) for path, estimator in pinned]
    _check_estimators([estimator for _, estimator in pinned])
    for controller in [*controllers, *(path for path, _ in pinned)]:
        if controller != SCRIPTED and not Path(controller).exists():
            raise ValueError(f"policy file {controller!r} does not exist")
    if quick and max_steps is None:
        max_steps = 100
    seeds = list(range(episodes)) if seeds is None else [int(s) for s in seeds]
    out = as_path(out_dir, "out_dir")
    cell_dir = out / "cells"
    cell_dir.mkdir(parents=True, exist_ok=True)
    cells = build_cells(
        estimators, controllers, seeds, anatomies, max_steps, target_group, anatomy_seed, pinned
    )
    records: dict[str, dict[str, Any]] = {}
    todo: list[Cell] = []
    for cell in cells:
        path = cell_dir / f"{cell.key}.json"
        if path.exists():
            try:
                record = json.loads(path.read_text())
                if record.get("cell") == asdict(cell):
                    records[cell.key] = record
                    continue
            except (OSError, json.JSONDecodeError):
                pass  # a corrupt or foreign cell file: recompute it
        todo.append(cell)
    failures: list[tuple[str, BaseException]] = []
    tasks = map_unordered(
        cell_record, todo, backend=backend, workers=workers, ray_address=ray_address
    )
    with (
        closing(tasks),
        tqdm(total=len(todo), unit="cell", desc="ablation", disable=not progress) as bar,
    ):
        for cell, outcome in tasks:
            bar.update(1)
            if isinstance(outcome, Exception):
                failures.append((cell.key, outcome))
                bar.write(f"cell {cell.key} failed: {describe_error(outcome)}", file=sys.stderr)
                continue
            _store_cell(cell_dir / f"{cell.key}.json", outcome)
            records[cell.key] = outcome
    if failures:
        raise TaskFailures(failures, what="cell")
    ordered = [records[c.key] for c in cells]
    rows = aggregate(ordered)
    paths = write_reports(rows, out)
    return {
        "rows": rows,
        "records": ordered,
        "computed": [c.key for c in todo],
        "paths": paths,
        "table": markdown_table(rows),
    }


def report_existing(out_dir: PathArg) -> dict[str, Any]:
    """Aggregate every finished cell in ``out_dir/cells`` (from any number of earlier runs,
    e.g. scripted under all estimators plus policies under their own estimator) and rewrite the
    reports; runs nothing. Rows are ordered scripted first, then policies by name, each by
    estimator in registry order (``raw`` after the estimators). Raises ``ValueError`` if there
    is no cell or the cells mix target groups."""
    cell_dir = as_path(out_dir, "out_dir") / "cells"
    records = []
    for path in sorted(cell_dir.glob("*.json")):
        try:
            records.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: not a finished cell ({error}); delete or rerun it") from None
    if not records:
        raise ValueError(f"no finished cells in {cell_dir}")
    groups = {r.get("target_group", "any") for r in records}
    if len(groups) > 1:
        raise ValueError(f"{cell_dir} mixes target groups {sorted(groups)}: one group per out_dir")
    order = {name: i for i, name in enumerate([*available_estimators(), RAW])}
    records.sort(
        key=lambda r: (
            r["controller"] != SCRIPTED,
            r["controller"],
            order.get(r["estimator"], len(order)),
            r["seed"],
        )
    )
    rows = aggregate(records)
    paths = write_reports(rows, Path(out_dir))
    return {"rows": rows, "paths": paths, "table": markdown_table(rows)}


# ---------------------------------------------------------------------------- CLI
_DEFAULT_WORKERS = min(2, os.cpu_count() or 1)


def main_ablate(argv: Sequence[str] | None = None) -> int:
    """``fbg ablate``: run the estimator ablation and print its table."""
    valid = available_estimators()
    parser = argparse.ArgumentParser(
        prog="fbg ablate",
        description="Every controller under every estimator on paired episodes; writes "
        "ablation.md/.csv/.png and resumes from out_dir/cells/.",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="small grid: 3 episodes of <= 100 steps, all estimators",
    )
    parser.add_argument(
        "--estimators",
        nargs="+",
        default=None,
        help=f"estimator names (default: {', '.join(default_estimators())}; valid: "
        f"{', '.join(valid)})",
    )
    parser.add_argument(
        "--episodes",
        type=non_negative_int,
        default=None,
        help="episodes per cell group (default 20; 3 with --quick)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="explicit episode seeds (overrides --episodes)",
    )
    parser.add_argument("--anatomies", type=positive_int, default=1, help="num_anatomies")
    parser.add_argument(
        "--anatomy-seed",
        type=non_negative_int,
        default=0,
        help="the env's anatomy_seed (default 0; e.g. 100 for anatomies the defaults never use)",
    )
    parser.add_argument(
        "--target-group",
        choices=TARGET_GROUPS,
        default="any",
        help="calyces targets are drawn from (default: any, the env's default task; "
        "'reachable': those with a free-space path, see fbg_env.anatomy.reachability)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help=f"cells at once (default {_DEFAULT_WORKERS}; with --ray-address: no cap, the "
        "cluster's CPUs decide)",
    )
    add_backend_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument(
        "--max-steps", type=positive_int, default=None, help="cap on steps per episode"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results/ablation"), help="output directory"
    )
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        help="SB3 PPO/SAC zip (or a shipped policy's name) to evaluate as an extra controller "
        "under every --estimators entry (repeatable)",
    )
    parser.add_argument("--no-scripted", action="store_true", help="no scripted-controller cells")
    parser.add_argument(
        "--no-shipped-policies",
        action="store_true",
        help="leave out the shipped policies (agents/pretrained/, each run under the estimator "
        f"it was trained on: {', '.join(_shipped_labels()) or 'none ship'})",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: tabulate every finished cell in --out (e.g. several sweeps)",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    check_backend_arguments(parser, args)
    if args.report_only:
        try:
            result = report_existing(args.out)
        except ValueError as error:
            parser.error(str(error))
        print(result["table"], end="")
        return 0
    estimators = args.estimators if args.estimators is not None else list(default_estimators())
    bad = [e for e in estimators if e not in valid and e != RAW]
    if bad:
        parser.error(f"unknown estimator(s) {bad}; valid names: {', '.join(valid)} (and raw)")
    try:
        policies = [str(resolve_policy(policy)) for policy in args.policy]
    except ValueError as error:
        parser.error(f"--policy: {error}")
    controllers = ([] if args.no_scripted else [SCRIPTED]) + policies
    pinned = (
        []
        if args.no_shipped_policies
        else [(str(p.path), p.estimator) for p in pretrained_policies().values()]
    )
    if not controllers and not pinned:
        parser.error("no controller: drop --no-scripted or give --policy")
    episodes = args.episodes if args.episodes is not None else (3 if args.quick else 20)
    workers = args.workers
    if workers is None and args.ray_address is None:
        workers = _DEFAULT_WORKERS
    try:
        result = run_ablation(
            estimators,
            controllers,
            seeds=args.seeds,
            episodes=episodes,
            anatomies=args.anatomies,
            workers=workers,
            out_dir=args.out,
            quick=args.quick,
            max_steps=args.max_steps,
            target_group=args.target_group,
            anatomy_seed=args.anatomy_seed,
            backend=args.backend,
            ray_address=args.ray_address,
            progress=not args.no_progress,
            pinned=pinned,
        )
    except TaskFailures as error:
        print(
            f"fbg ablate: {error}\nthe other cells are stored in {args.out / 'cells'}; "
            "a rerun computes only the missing ones",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        stored = len(list((args.out / "cells").glob("*.json")))
        print(
            f"fbg ablate: interrupted; {stored} finished cell(s) are stored in "
            f"{args.out / 'cells'}: rerun the same command (any --backend) to compute the rest",
            file=sys.stderr,
        )
        return 130
    print(result["table"], end="")
    print(
        f"computed {len(result['computed'])} new cell(s); reports: "
        + ", ".join(str(p) for p in result["paths"].values())
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main_ablate())


__all__ = [
    "METRICS",
    "SCRIPTED",
    "Cell",
    "aggregate",
    "bootstrap_ci",
    "build_cells",
    "cell_record",
    "controller_label",
    "episode_options",
    "main_ablate",
    "markdown_table",
    "report_existing",
    "run_ablation",
    "run_episode",
    "write_reports",
]
