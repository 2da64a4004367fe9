"""The estimator ablation: every controller under every estimator on the same paired episodes.

A *cell* is one (controller, estimator, episode seed). Seeds are paired across estimators: the
episode with seed ``s`` resets with ``reset(seed=s, options={"anatomy": a, "target": t})`` where
``(a, t)`` is drawn from ``numpy.random.default_rng(s)`` among the anatomies and targets the
env's ``target_group`` allows (default ``"reachable"``: the calyces the scope can reach at all,
see :mod:`fbg_env.reachability`), so every estimator (and controller) faces the same anatomy,
target and sensor draw. Each finished cell is written atomically to
``out_dir/cells/<controller>__<estimator>__seed<s>.json``; a rerun skips cells whose file exists
(an interrupted sweep resumes), then aggregates.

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
import csv
import json
import math
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.cli_args import non_negative_int, positive_int

ENV_ID = "fbg_env:FBGUreteroscope-v0"
SCRIPTED = "scripted"
#: Metrics aggregated per (controller, estimator), in table order.
METRICS: tuple[str, ...] = (
    "success",
    "time_to_target_s",
    "mean_force_n",
    "max_force_n",
    "over_limit_fraction",
    "tip_error_mm",
    "force_error_mn",
)
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class Cell:
    """One episode of the sweep: ``controller`` (``"scripted"`` or a policy path) under
    ``estimator`` with episode ``seed``."""

    controller: str
    estimator: str
    seed: int
    num_anatomies: int = 1
    max_steps: int | None = None
    target_group: str = "reachable"

    @property
    def key(self) -> str:
        name = "scripted" if self.controller == SCRIPTED else "policy-" + Path(self.controller).stem
        safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in self.estimator)
        group = "" if self.target_group == "any" else f"__{self.target_group}"
        return f"{name}__{safe}{group}__seed{self.seed}"


def controller_label(controller: str) -> str:
    """Short display name: ``scripted`` or ``policy:<file stem>``."""
    return SCRIPTED if controller == SCRIPTED else f"policy:{Path(controller).stem}"


# ---------------------------------------------------------------------------- one episode
def episode_options(seed: int, env) -> dict[str, int]:
    """The (anatomy, target) of episode ``seed``: a pure function of the seed and the env's
    anatomies and ``target_group`` (paired across estimators and controllers)."""
    rng = np.random.default_rng(seed)
    base = env.unwrapped
    anatomies = base.anatomy_candidates()
    anatomy = int(anatomies[rng.integers(len(anatomies))])
    targets = base.target_candidates(anatomy)
    return {"anatomy": anatomy, "target": int(targets[rng.integers(len(targets))])}


def _load_policy(path: str):
    from stable_baselines3 import PPO, SAC

    errors = []
    for algo in (PPO, SAC):
        try:
            return algo.load(path, device="cpu")
        except Exception as error:  # any load failure: try the next algorithm
            errors.append(f"{algo.__name__}: {error}")
    raise ValueError(f"could not load policy {path!r} as PPO or SAC: {'; '.join(errors)}")


def run_episode(cell: Cell) -> dict[str, Any]:
    """Run one cell's episode and return its per-episode record (JSON-serialisable)."""
    import gymnasium as gym

    env = gym.make(
        ENV_ID,
        estimator=cell.estimator,
        num_anatomies=cell.num_anatomies,
        target_group=cell.target_group,
    )
    try:
        base = env.unwrapped
        if cell.controller == SCRIPTED:
            from agents.scripted import ForceAwareController

            controller = ForceAwareController.for_env(env)

            def act(o: np.ndarray) -> np.ndarray:
                return controller(o)

            reset_controller = controller.reset
        else:
            policy = _load_policy(cell.controller)

            def act(o: np.ndarray) -> np.ndarray:
                return np.asarray(policy.predict(o, deterministic=True)[0], dtype=np.float64)

            def reset_controller() -> None:
                return None

        options = episode_options(cell.seed, env)
        obs, info = env.reset(seed=cell.seed, options=options)
        reset_controller()
        limit = base.task.config.force_limit_n
        forces, costs, tip_errors, force_errors = [], [], [], []
        success, fault, steps = False, False, 0
        max_steps = cell.max_steps if cell.max_steps is not None else math.inf
        started = time.perf_counter()
        while steps < max_steps:
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            forces.append(float(info.get("contact_force_n", 0.0)))
            costs.append(float(info["cost"]))
            truth, estimate = base.ground_truth, base.last_estimate
            if estimate is not None and truth is not None:
                tip_errors.append(
                    float(np.linalg.norm(estimate.tip_mm[0] - truth.tip_position_base_mm))
                )
                force_estimate = float(estimate.force_n[0])
                if math.isfinite(force_estimate):
                    force_errors.append(1000.0 * abs(force_estimate - truth.max_contact_force_n))
            success = bool(info.get("is_success", False))
            fault = fault or bool(info.get("physics_fault", False))
            if terminated or truncated:
                break
        return {
            "controller": controller_label(cell.controller),
            "estimator": cell.estimator,
            "seed": cell.seed,
            "target_group": cell.target_group,
            "anatomy": options["anatomy"],
            "target": options["target"],
            "steps": steps,
            "success": float(success),
            "time_to_target_s": steps * base.control_period_s if success else math.nan,
            "mean_force_n": float(np.mean(forces)) if forces else 0.0,
            "max_force_n": float(np.max(forces)) if forces else 0.0,
            "over_limit_fraction": float(np.mean(costs)) if costs else 0.0,
            "tip_error_mm": float(np.mean(tip_errors)) if tip_errors else math.nan,
            "force_error_mn": float(np.mean(force_errors)) if force_errors else math.nan,
            "force_limit_n": limit,
            "physics_fault": fault,
            "wall_time_s": time.perf_counter() - started,
        }
    finally:
        env.close()


# ---------------------------------------------------------------------------- files
def _write_json_atomic(path: Path, record: dict[str, Any]) -> None:
    atomic_write(path, lambda s: json.dump(record, s, allow_nan=True, indent=1), binary=False)


def _run_and_store(cell: Cell, path: str) -> dict[str, Any]:
    record = run_episode(cell)
    record["cell"] = asdict(cell)
    _write_json_atomic(Path(path), record)
    return record


# ---------------------------------------------------------------------------- statistics
def bootstrap_ci(
    values: Sequence[float], confidence: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float, float, int]:
    """Mean and percentile-bootstrap CI of the finite ``values``: (mean, low, high, n).

    Seeded (``default_rng(0)``) so tables are reproducible; NaN for no finite value.
    """
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean, 1
    rng = np.random.default_rng(0)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return mean, float(low), float(high), int(x.size)


def aggregate(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (controller, estimator): episodes and each metric's mean, CI low/high."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["controller"], record["estimator"]), []).append(record)
    rows = []
    for (controller, estimator), group in groups.items():
        row: dict[str, Any] = {
            "controller": controller,
            "estimator": estimator,
            "episodes": len(group),
        }
        for metric in METRICS:
            mean, low, high, _ = bootstrap_ci([float(r[metric]) for r in group])
            row[metric], row[f"{metric}_lo"], row[f"{metric}_hi"] = mean, low, high
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- reports
def _fmt(row: dict[str, Any], metric: str, scale: float = 1.0, digits: int = 2) -> str:
    mean = row[metric]
    if not math.isfinite(mean):
        return "n/a"
    lo, hi = row[f"{metric}_lo"] * scale, row[f"{metric}_hi"] * scale
    return f"{mean * scale:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table of :func:`aggregate` rows (mean [95% CI])."""
    header = (
        "| controller | estimator | episodes | success % | time to target (s) | mean force (N) "
        "| max force (N) | over limit % | tip error (mm) | force error (mN) |"
    )
    lines = [header, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r['estimator']} | {r['episodes']} "
            f"| {_fmt(r, 'success', 100, 0)} | {_fmt(r, 'time_to_target_s')} "
            f"| {_fmt(r, 'mean_force_n', 1, 3)} | {_fmt(r, 'max_force_n', 1, 3)} "
            f"| {_fmt(r, 'over_limit_fraction', 100, 1)} | {_fmt(r, 'tip_error_mm')} "
            f"| {_fmt(r, 'force_error_mn', 1, 0)} |"
        )
    return "\n".join(lines) + "\n"


def write_reports(rows: Sequence[dict[str, Any]], out_dir: Path) -> dict[str, Path]:
    """Write ``ablation.md``, ``ablation.csv`` and ``ablation.png`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "ablation.md"
    text = (
        "# Estimator ablation\n\nMean [95% bootstrap CI] over paired episodes.\n\n"
        + markdown_table(rows)
    )
    _write_text_atomic(md, text)
    columns = ["controller", "estimator", "episodes"] + [
        f"{m}{suffix}" for m in METRICS for suffix in ("", "_lo", "_hi")
    ]
    csv_path = out_dir / "ablation.csv"

    def write_csv(handle) -> None:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r[k] for k in columns})

    atomic_write(csv_path, write_csv, binary=False)
    png = out_dir / "ablation.png"
    _plot(rows, png)
    return {"md": md, "csv": csv_path, "png": png}


def _write_text_atomic(path: Path, text: str) -> None:
    atomic_write(path, lambda handle: handle.write(text), binary=False)


def _plot(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Success and over-limit rate per table row (in table order), one colour per controller,
    95% CI error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    colours = {c: plt.get_cmap("tab10")(i % 10) for i, c in enumerate(controllers)}
    labels = [
        r["estimator"] if r["controller"] == SCRIPTED else f"{r['estimator']}\n{r['controller']}"
        for r in rows
    ]
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 0.55 * len(rows) + 3), 4.2))
    x = np.arange(len(rows))
    for panel, (metric, label) in zip(
        axes,
        (("success", "success rate (%)"), ("over_limit_fraction", "steps over limit (%)")),
        strict=True,
    ):
        means = np.array([100 * r[metric] for r in rows])
        err = np.nan_to_num(
            np.vstack(
                [
                    means - [100 * r[f"{metric}_lo"] for r in rows],
                    [100 * r[f"{metric}_hi"] for r in rows] - means,
                ]
            ),
            nan=0.0,
        )
        panel.bar(
            x,
            np.nan_to_num(means),
            0.8,
            yerr=err,
            capsize=2,
            color=[colours[r["controller"]] for r in rows],
        )
        panel.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        panel.set_ylabel(label)
        panel.set_ylim(bottom=0)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[c]) for c in controllers]
    axes[1].legend(handles, controllers, fontsize=7, loc="upper left")
    fig.suptitle("Estimator ablation (mean, 95% bootstrap CI)")
    fig.tight_layout()
    atomic_write(path, lambda stream: fig.savefig(stream, format="png", dpi=110))
    plt.close(fig)


# ---------------------------------------------------------------------------- the sweep
def _check_estimators(estimators: Sequence[str]) -> list[str]:
    from estimators.registry import available_estimators

    valid = ("raw", *available_estimators())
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
    target_group: str = "reachable",
) -> list[Cell]:
    """Every (controller, estimator, seed); ``scripted`` × ``raw`` is skipped (the scripted
    controller needs an estimated tip, see :mod:`agents.scripted`)."""
    return [
        Cell(controller, estimator, int(seed), num_anatomies, max_steps, target_group)
        for controller in controllers
        for estimator in estimators
        if not (controller == SCRIPTED and estimator == "raw")
        for seed in seeds
    ]


def run_ablation(
    estimators: Sequence[str],
    controllers: Sequence[str] = (SCRIPTED,),
    seeds: Sequence[int] | None = None,
    episodes: int = 10,
    anatomies: int = 1,
    workers: int = 1,
    out_dir: str | Path = "ablation",
    quick: bool = False,
    max_steps: int | None = None,
    target_group: str = "reachable",
) -> dict[str, Any]:
    """Run (or resume) the sweep and write its reports.

    Args:
        estimators: estimator names (``available_estimators()``, plus ``"raw"`` for policies).
        controllers: ``"scripted"`` and/or paths to SB3 PPO/SAC zips.
        seeds: episode seeds (default ``range(episodes)``); paired across estimators.
        episodes: episodes per (controller, estimator) when ``seeds`` is None.
        anatomies: ``num_anatomies`` of the env; episode ``s`` draws its anatomy and target from
            ``default_rng(s)``.
        workers: processes (1 runs in this process).
        out_dir: where ``cells/`` and the reports go.
        quick: cap episodes at 100 steps (unless ``max_steps`` is given).
        max_steps: cap on steps per episode (None: the env's 400-step limit).
        target_group: the env's ``target_group``: ``"reachable"`` (default; the calyces the
            scope can reach, :mod:`fbg_env.reachability`), ``"any"`` or a calyx group.

    Returns:
        ``{"rows": aggregated rows, "records": per-episode records, "computed": keys run now,
        "paths": report paths, "table": Markdown}``.
    """
    if episodes < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if anatomies < 1:
        raise ValueError(f"anatomies must be >= 1, got {anatomies}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    from fbg_env.envs.ureteroscope_v0 import check_target_group

    check_target_group(target_group)
    estimators = _check_estimators(estimators)
    for controller in controllers:
        if controller != SCRIPTED and not Path(controller).exists():
            raise ValueError(f"policy file {controller!r} does not exist")
    if quick and max_steps is None:
        max_steps = 100
    seeds = list(range(episodes)) if seeds is None else [int(s) for s in seeds]
    out = Path(out_dir)
    cell_dir = out / "cells"
    cell_dir.mkdir(parents=True, exist_ok=True)
    cells = build_cells(estimators, controllers, seeds, anatomies, max_steps, target_group)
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
    if todo:
        if workers == 1:
            for cell in todo:
                records[cell.key] = _run_and_store(cell, str(cell_dir / f"{cell.key}.json"))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = {
                    cell.key: pool.submit(_run_and_store, cell, str(cell_dir / f"{cell.key}.json"))
                    for cell in todo
                }
                for key, future in futures.items():
                    records[key] = future.result()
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


def report_existing(out_dir: str | Path) -> dict[str, Any]:
    """Aggregate every finished cell in ``out_dir/cells`` (from any number of earlier runs,
    e.g. scripted under all estimators plus policies under their own estimator) and rewrite the
    reports; runs nothing. Rows are ordered scripted first, then policies by name, each by
    estimator in registry order (``raw`` after the estimators). Raises ``ValueError`` if there
    is no cell or the cells mix target groups."""
    cell_dir = Path(out_dir) / "cells"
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
    from estimators.registry import available_estimators

    order = {name: i for i, name in enumerate([*available_estimators(), "raw"])}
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
def main_ablate(argv: Sequence[str] | None = None) -> int:
    """``fbg ablate``: run the estimator ablation and print its table."""
    from estimators.registry import available_estimators
    from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS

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
        help=f"estimator names (default: all of {', '.join(valid)})",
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
        "--target-group",
        choices=TARGET_GROUPS,
        default="reachable",
        help="calyces targets are drawn from (default: reachable, the calyces the 40 mm "
        "bending section can reach, see fbg_env.reachability; 'any' includes the middle and "
        "lower calyces it cannot enter without pushing the walls)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes",
    )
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
        help="SB3 PPO/SAC zip to evaluate as an extra controller (repeatable)",
    )
    parser.add_argument("--no-scripted", action="store_true", help="only the --policy controllers")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: tabulate every finished cell in --out (e.g. several sweeps)",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.report_only:
        try:
            result = report_existing(args.out)
        except ValueError as error:
            parser.error(str(error))
        print(result["table"], end="")
        return 0
    estimators = args.estimators if args.estimators is not None else list(valid)
    bad = [e for e in estimators if e not in valid and e != "raw"]
    if bad:
        parser.error(f"unknown estimator(s) {bad}; valid names: {', '.join(valid)} (and raw)")
    for policy in args.policy:
        if not Path(policy).exists():
            parser.error(f"--policy {policy}: no such file")
    controllers = ([] if args.no_scripted else [SCRIPTED]) + list(args.policy)
    if not controllers:
        parser.error("no controller: drop --no-scripted or give --policy")
    episodes = args.episodes if args.episodes is not None else (3 if args.quick else 20)
    result = run_ablation(
        estimators,
        controllers,
        seeds=args.seeds,
        episodes=episodes,
        anatomies=args.anatomies,
        workers=args.workers,
        out_dir=args.out,
        quick=args.quick,
        max_steps=args.max_steps,
        target_group=args.target_group,
    )
    print(result["table"], end="")
    print(
        f"computed {len(result['computed'])} new cell(s); reports: "
        + ", ".join(str(p) for p in result["paths"].values())
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main_ablate())
