"""How often does the tube touch the kidney in more than one place at once, and how close is the
second contact to the first? The estimators report one (the dominant) contact; this measures
what that leaves out, over the scripted force-aware controller's episodes on the default task
(``examples/errors_by_contact_count.py`` measures what the contacts do to an estimator's errors).

Run: ``python examples/contact_multiplicity.py [--episodes 20] [--anatomies 3]``; prints a table
(per step in contact: the share with a second contact above 0.1 N and above half the largest,
and the largest force's share of the total).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from agents.ablation import run_paired_episode
from agents.rollout import base_env, make_env
from agents.scripted import ForceAwareController
from fbg_env.utils.cli_args import positive_int


class ContactLog(gym.Wrapper):
    """Records, after every step in contact, (largest N, second N, total N, arc gap mm)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps: list[tuple[float, float, float, float]] = []

    def step(self, action):
        result = self.env.step(action)
        contacts = base_env(self.env).sim.contacts()
        if contacts:
            second = contacts[1] if len(contacts) > 1 else None
            self.steps.append(
                (
                    contacts[0].force_n,
                    second.force_n if second else 0.0,
                    sum(c.force_n for c in contacts),
                    abs(second.arc_mm - contacts[0].arc_mm) if second else np.nan,
                )
            )
        return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=positive_int, default=20, help="episodes per anatomy")
    parser.add_argument("--anatomies", type=positive_int, default=3, help="anatomy seeds 0..N-1")
    parser.add_argument("--estimator", default="oracle", help="the controller's estimator")
    args = parser.parse_args()
    steps: list[tuple[float, float, float, float]] = []
    with tqdm(total=args.episodes * args.anatomies, unit="episode") as bar:
        for anatomy in range(args.anatomies):
            env = ContactLog(make_env(estimator=args.estimator, anatomy_seed=anatomy))
            controller = ForceAwareController.for_env(env)
            for episode in range(args.episodes):
                run_paired_episode(env, controller, episode, on_reset=controller.reset)
                bar.update(1)
            steps += env.steps
            env.close()
    largest, second, total, gap = np.array(steps).T
    touching = largest > 0.1
    print(f"\nsteps in contact: {len(steps)} ({touching.sum()} with the largest above 0.1 N)")
    print("| of steps with the largest contact > 0.1 N | share |")
    print("|---|---|")
    print(f"| a second contact > 0.1 N | {np.mean(second[touching] > 0.1):.1%} |")
    half = np.mean(second[touching] > 0.5 * largest[touching])
    print(f"| a second contact > half the largest | {half:.1%} |")
    near = touching & (largest > 0.4)
    print(f"| near the limit (> 0.4 N): a second > 0.25 N | {np.mean(second[near] > 0.25):.1%} |")
    print(
        f"| largest / total force (median) | {np.median(largest[touching] / total[touching]):.2f} |"
    )
    many = touching & (second > 0.5 * largest)
    if many.any():
        gap_mm = np.nanmedian(gap[many])
        print(f"| arc between the two when the second is > half (median, mm) | {gap_mm:.0f} |")


if __name__ == "__main__":
    main()
