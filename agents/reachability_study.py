"""Which calyces can the scope reach under the force limit? A measurement over many kidneys.

For every target of every anatomy (seeds ``first_seed, first_seed + 1, ...``) this runs

* the kinematic workspace check (:func:`fbg_env.reachability.target_reachability`): the path
  intrusion, how far (mm) the walls must give way for the free-space arc to get there;
* one episode of the scripted force-aware controller (:mod:`agents.scripted`) on ground-truth
  observations (the ``oracle``): the compliant walls give way as the tissue law says
  (:mod:`fbg_env.sim.tissue`), and the episode records whether the tip reached the target and the
  largest contact force on the way.

A target is *reachable under the limit* when an episode reaches it and the contact force never
exceeded ``force_limit_n``. Two strategies are tried (:data:`STRATEGIES`: the controller's
defaults, then a bend ramped in more slowly with the insertion) and the second only if the first
fails, so this is a lower bound on what the scope can reach; the kinematic check is its
free-space counterpart. ``reached`` is the first strategy's outcome at any force.

Run: ``python examples/reachability_table.py --anatomies 50`` (table per calyx group, CSV, and the
plot of reachability against the lower-pole IPA).
"""

from __future__ import annotations

import itertools
import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from agents.rollout import base_env, make_env, run_episode
from agents.scripted import ControllerConfig, ForceAwareController
from fbg_env.anatomy import GROUPS
from fbg_env.anatomy.reachability import target_reachability

#: Controller settings tried in turn (``ControllerConfig`` overrides).
STRATEGIES: tuple[dict[str, float], ...] = ({}, {"ramp_exponent": 2.0})


def _episode(env, controller, seed: int, target: int) -> tuple[bool, float, int, int]:
    """(reached, largest force N, steps over the limit, steps) of one scripted episode."""
    episode = run_episode(
        env, controller, seed=seed, options={"anatomy": 0, "target": target},
        on_reset=controller.reset,
    )  # fmt: skip
    peak = max(episode.forces_n, default=0.0)
    over = int(sum(cost > 0 for cost in episode.costs))
    return episode.success, float(peak), over, episode.steps


def anatomy_records(seed: int, force_limit_n: float = 0.5) -> list[dict[str, Any]]:
    """One record per target of anatomy ``seed``: group, IPA (deg), path intrusion (mm),
    reached, largest force (N), steps over the limit, reachable under the limit."""
    env = make_env(
        estimator="oracle", anatomy_seed=int(seed), num_anatomies=1, target_group="any",
        force_limit_n=float(force_limit_n),
    )  # fmt: skip
    try:
        base = base_env(env)
        anatomy = base.scene.anatomies[0]
        controllers = [
            ForceAwareController.for_env(
                env, ControllerConfig(force_limit_n=force_limit_n, **strategy)
            )
            for strategy in STRATEGIES
        ]
        records = []
        for index, (calyx, target) in enumerate(
            zip(anatomy.calyces, anatomy.targets_mm, strict=True)
        ):
            kinematic = target_reachability(anatomy, target, base.scope_config)
            episode_seed = int(seed) * 1000 + index
            reached, peak, over, steps = _episode(env, controllers[0], episode_seed, index)
            reachable, strategy = reached and peak <= force_limit_n, 0
            for number, controller in enumerate(controllers[1:], start=1):
                if reachable:
                    break
                again, again_peak, _, _ = _episode(env, controller, episode_seed, index)
                reachable, strategy = again and again_peak <= force_limit_n, number
            records.append(
                {
                    "anatomy_seed": int(seed),
                    "target": index,
                    "group": calyx.group,
                    "lower_ipa_deg": math.degrees(anatomy.lower_ipa_rad)
                    if anatomy.lower_ipa_rad is not None
                    else math.nan,
                    "deflection_deg": math.degrees(calyx.deflection_rad),
                    "infundibulum_width_mm": 2 * calyx.infundibulum_radius_mm,
                    "path_intrusion_mm": kinematic.path_intrusion_mm,
                    "reached": reached,
                    "max_force_n": peak,
                    "over_limit_steps": over,
                    "steps": steps,
                    "reachable": reachable,
                    "strategy": strategy if reachable else -1,
                }
            )
        return records
    finally:
        env.close()


def measure(
    anatomies: int, first_seed: int = 0, force_limit_n: float = 0.5, workers: int | None = None
) -> list[dict[str, Any]]:
    """:func:`anatomy_records` of ``anatomies`` seeds from ``first_seed``, over ``workers``
    processes (default: all cores), with a progress bar."""
    from tqdm import tqdm

    if anatomies < 1:
        raise ValueError(f"anatomies must be >= 1, got {anatomies}")
    seeds = range(int(first_seed), int(first_seed) + int(anatomies))
    workers = max(1, min(int(workers or os.cpu_count() or 1), anatomies))
    records: list[dict[str, Any]] = []
    with tqdm(total=anatomies, desc="anatomies", unit="kidney") as bar:
        if workers == 1:
            for seed in seeds:
                records += anatomy_records(seed, force_limit_n)
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for result in pool.map(anatomy_records, seeds, [force_limit_n] * anatomies):
                    records += result
                    bar.update(1)
    return records


def group_rows(records: list[dict[str, Any]], tolerance_mm: float = 2.0) -> list[dict[str, Any]]:
    """Per calyx group and over all: targets, kinematically reachable (path intrusion <=
    ``tolerance_mm``), reached, reachable under the limit, median largest force (N)."""
    rows = []
    for group in (*GROUPS, "all"):
        chosen = [r for r in records if group == "all" or r["group"] == group]
        if not chosen:
            continue
        rows.append(
            {
                "group": group,
                "targets": len(chosen),
                "kinematic": float(
                    np.mean([r["path_intrusion_mm"] <= tolerance_mm for r in chosen])
                ),
                "reached": float(np.mean([r["reached"] for r in chosen])),
                "reachable": float(np.mean([r["reachable"] for r in chosen])),
                "median_max_force_n": float(np.median([r["max_force_n"] for r in chosen])),
            }
        )
    return rows


def markdown(rows: list[dict[str, Any]], force_limit_n: float, tolerance_mm: float) -> str:
    lines = [
        f"| calyx group | targets | free-space path (intrusion <= {tolerance_mm:g} mm) | reached "
        f"| reachable under {force_limit_n:g} N | median largest force (N) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {r['targets']} | {100 * r['kinematic']:.0f} % | "
            f"{100 * r['reached']:.0f} % | {100 * r['reachable']:.1f} % | "
            f"{r['median_max_force_n']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot_against_ipa(records: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Lower-pole reachability and scripted success against the kidney's IPA (binned), PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lower = [r for r in records if r["group"] == "lower"]
    ipa = np.array([r["lower_ipa_deg"] for r in lower])
    edges = np.array([30.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0, 120.0])
    centres, reachable, reached, counts = [], [], [], []
    for low, high in itertools.pairwise(edges):
        inside = (ipa >= low) & (ipa < high)
        if inside.sum() == 0:
            continue
        centres.append(0.5 * (low + high))
        chosen = [r for r, k in zip(lower, inside, strict=True) if k]
        reachable.append(100 * np.mean([r["reachable"] for r in chosen]))
        reached.append(100 * np.mean([r["reached"] for r in chosen]))
        counts.append(int(inside.sum()))
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.plot(centres, reached, "o-", label="scripted controller reaches (any force)")
    ax.plot(centres, reachable, "s-", label="reachable under the force limit")
    for x, y, n in zip(centres, reachable, counts, strict=True):
        ax.annotate(f"n={n}", (x, y), textcoords="offset points", xytext=(0, -14), ha="center")
    ax.set_xlabel("lower-pole infundibulopelvic angle (deg; smaller = steeper)")
    ax.set_ylabel("lower-pole calyces (%)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(f"{len({r['anatomy_seed'] for r in records})} kidneys, {len(lower)} lower calyces")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


__all__ = ["anatomy_records", "group_rows", "markdown", "measure", "plot_against_ipa"]
