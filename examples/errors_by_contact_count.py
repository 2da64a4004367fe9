"""Does an estimator's one-contact picture hold when several contacts press at once?

The observation carries one contact: the estimator's force and location of the dominant
(largest) one. The safety cost reads the largest true contact force, so it is the dominant
contact that matters for the constraint; what several contacts could spoil is the estimate of it.
This runs the scripted force-aware controller in the kidney under one estimator (the ablation's
paired episodes on its defaults: episode seed ``s`` fixes the anatomy and target) and, per
control step, sorts the steps by how many contacts the tube really has (force > 1 mN, the data
sets' contact threshold), with for each group:

* its steps and share of the steps in contact;
* the mean dominant force (N) and the share of the total contact force the other contacts carry;
* the estimator's force magnitude error (mN, against the dominant force);
* its force location error (mm) against the dominant contact, and against the nearest true
  contact (the estimate may have found another one), on the steps whose dominant contact is one
  the estimate should report (above the 20 mN contact threshold; where the estimate reports no
  contact, the peak of its force distribution, the paper's argmax, as in the accuracy tables);
* the steps over the force limit.

(``examples/contact_multiplicity.py`` measures the true contacts alone: how often a second one
is large, and how far from the first.)

Run: ``python examples/errors_by_contact_count.py --estimator conv1d_kidney`` (``--episodes N``,
``--seed S``, ``--max-steps K``, ``--target-group``).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from agents.ablation import run_paired_episode
from agents.rollout import base_env, env_estimator_choices, make_env
from agents.scripted import ForceAwareController
from estimators.data.container import DEFAULT_CONTACT_THRESHOLD_N
from estimators.evaluation.metrics import located_mm
from fbg_env.envs.ureteroscope_v0 import TARGET_GROUPS
from fbg_env.estimation.interface import CONTACT_THRESHOLD_N

#: Groups by the number of true contacts (the last one open).
GROUPS = ("0", "1", "2", ">= 3")

#: What :class:`ContactErrorLog` records per step (see :func:`contact_steps`).
RECORDS = ("count", "dominant_n", "total_n", "over", "force_error_mn", "to_dominant_mm",
           "to_nearest_mm")  # fmt: skip


class ContactErrorLog(gym.Wrapper):
    """Records, after every step, the true contacts (force above the data sets' contact
    threshold) and the estimate's errors against them (see :func:`contact_steps`)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.records: dict[str, list] = {name: [] for name in RECORDS}
        self._limit_n = base_env(env).task.config.force_limit_n

    def step(self, action):
        result = self.env.step(action)
        base = base_env(self.env)
        truth, estimate = base.ground_truth, base.last_estimate
        forces = np.array([c.force_n for c in truth.contacts])
        arcs = np.array([c.arc_mm for c in truth.contacts])
        real = forces > DEFAULT_CONTACT_THRESHOLD_N
        forces, arcs = forces[real], arcs[real]
        dominant = int(np.argmax(forces)) if len(forces) else -1
        largest = float(forces[dominant]) if len(forces) else 0.0
        estimated = float(estimate.force_n[0]) if estimate.has_force else np.nan
        reported = float(located_mm(estimate, base.sensor.layout.axial_positions_mm)[0])
        located = largest > CONTACT_THRESHOLD_N  # a contact the estimate should report
        for name, value in (
            ("count", len(forces)),
            ("dominant_n", largest),
            ("total_n", forces.sum()),
            ("over", largest > self._limit_n),
            ("force_error_mn", 1000.0 * abs(estimated - largest)),
            ("to_dominant_mm", abs(reported - arcs[dominant]) if located else np.nan),
            ("to_nearest_mm", float(np.min(np.abs(reported - arcs))) if located else np.nan),
        ):
            self.records[name].append(value)
        return result


def contact_steps(
    estimator: str,
    episodes: int,
    seed: int,
    max_steps: int,
    progress: bool = True,
    target_group: str = "any",
) -> dict[str, np.ndarray]:
    """Per control step of ``episodes`` scripted episodes (seeds ``seed``, ``seed + 1``, ...):
    the number of true contacts, the dominant and total true force (N), the force limit's
    excess (bool), the estimated force (N, NaN without one) and the location errors (mm) to the
    dominant and to the nearest true contact (NaN unless the dominant contact is one the
    estimate should report, above :data:`CONTACT_THRESHOLD_N`)."""
    env = ContactErrorLog(make_env(estimator=estimator, target_group=target_group))
    controller = ForceAwareController.for_env(env)
    try:
        for s in tqdm(range(seed, seed + episodes), disable=not progress, desc="episodes"):
            run_paired_episode(env, controller, s, on_reset=controller.reset, max_steps=max_steps)
    finally:
        env.close()
    return {k: np.asarray(v, dtype=np.float64) for k, v in env.records.items()}


def table(steps: dict[str, np.ndarray]) -> str:
    """The report of :func:`contact_steps`' records, a row per contact-count group, then all
    steps in contact."""
    count = steps["count"]
    touching = count > 0
    header = (
        f"{'contacts':<10}{'steps':>7}{'share':>8}{'dominant (N)':>14}{'others share':>14}"
        f"{'force (mN)':>12}{'located':>9}{'to dominant (mm)':>18}{'to nearest (mm)':>17}"
        f"{'over limit':>12}"
    )
    lines = [header]
    groups = [count == 0, count == 1, count == 2, count >= 3, touching]
    for name, rows in zip((*GROUPS, "in contact"), groups, strict=True):
        n = int(rows.sum())
        if n == 0:
            lines.append(f"{name:<10}{0:>7}")
            continue
        share = f"{100.0 * n / max(int(touching.sum()), 1):.1f}%" if name != "0" else "-"
        total = steps["total_n"][rows]
        others = np.where(total > 0, 1.0 - steps["dominant_n"][rows] / np.maximum(total, 1e-12), 0)
        lines.append(
            f"{name:<10}{n:>7}{share:>8}{steps['dominant_n'][rows].mean():>14.3f}"
            f"{100.0 * others.mean():>13.1f}%{_mean(steps['force_error_mn'][rows]):>12}"
            f"{int(np.sum(~np.isnan(steps['to_dominant_mm'][rows]))):>9}"
            f"{_mean(steps['to_dominant_mm'][rows]):>18}{_mean(steps['to_nearest_mm'][rows]):>17}"
            f"{int(steps['over'][rows].sum()):>12}"
        )
    return "\n".join(lines)


def _mean(values: np.ndarray) -> str:
    return "-" if np.all(np.isnan(values)) else f"{np.nanmean(values):.1f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimator", default="conv1d_kidney", help="an env estimator name")
    parser.add_argument("--episodes", type=int, default=20, help="paired episodes (20)")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (0)")
    parser.add_argument("--max-steps", type=int, default=400, help="steps per episode (400)")
    parser.add_argument(
        "--target-group",
        choices=TARGET_GROUPS,
        default="any",
        help="the env's (any, as the ablation)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    valid = [name for name in env_estimator_choices() if name != "raw"]
    if args.estimator not in valid:
        parser.error(f"--estimator must be one of {', '.join(valid)}; got {args.estimator!r}")
    if args.episodes < 1 or args.max_steps < 1:
        parser.error("--episodes and --max-steps must be >= 1")
    steps = contact_steps(
        args.estimator,
        args.episodes,
        args.seed,
        args.max_steps,
        not args.no_progress,
        args.target_group,
    )
    print(
        f"{args.estimator}, scripted controller, {args.episodes} episodes from seed "
        f"{args.seed}: {len(steps['count'])} steps"
    )
    print(table(steps))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
