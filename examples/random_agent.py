"""Run a random agent in FBGUreteroscope-v0 and print what happened.

Run: ``python examples/random_agent.py --estimator oracle --steps 200``
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import fbg_env  # noqa: F401  (registers FBGUreteroscope-v0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--estimator", default="oracle", help="estimator name or 'raw'")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env = gym.make("FBGUreteroscope-v0", estimator=args.estimator)
    obs, info = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    total, costs, max_force = 0.0, 0.0, 0.0
    for _ in range(args.steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        costs += info["cost"]
        max_force = max(max_force, info["contact_force_n"])
        if terminated or truncated:
            obs, info = env.reset()
    env.close()
    print(
        f"estimator {args.estimator}: return {total:.2f}, steps over the force limit "
        f"{costs:.0f}/{args.steps}, max contact force {max_force:.2f} N, "
        f"final distance {info['distance_mm']:.1f} mm, obs {np.round(obs[:6], 2)}"
    )


if __name__ == "__main__":
    main()
