"""Save an episode of FBGUreteroscope-v0 as a GIF (rgb_array rendering, headless).

The scope advances, rolls toward the target's side and bends; segments turn from blue to red
with the contact force on them. Run: ``python examples/record_episode.py --out episode.gif``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

import fbg_env  # noqa: F401


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("episode.gif"))
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--every", type=int, default=3, help="keep one frame in N")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frame", type=Path, default=None, help="also save the last frame (PNG)")
    args = parser.parse_args()
    env = gym.make("FBGUreteroscope-v0", render_mode="rgb_array")
    env.reset(seed=args.seed)
    frames = []
    for step in range(args.steps):
        action = np.array(
            [0.8 if step < 60 else 0.1, 0.3 if step < 30 else 0.0, 0.0 if step < 20 else 0.7]
        )
        _, _, terminated, truncated, _ = env.step(action)
        if step % args.every == 0:
            frames.append(env.render())
        if terminated or truncated:
            break
    frames.append(env.render())
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(args.out, frames, duration=0.1 * args.every, loop=0)
    if args.frame is not None:
        imageio.imwrite(args.frame, frames[-1])
    print(f"wrote {args.out} ({len(frames)} frames)")


if __name__ == "__main__":
    main()
