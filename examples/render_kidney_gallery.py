"""Three sampled kidneys side by side, each with the scope in a lower-pole calyx.

For each anatomy seed the scripted force-aware controller (oracle observations) drives the scope
to the first lower-pole target, and the env's ``rgb_array`` render (tube coloured by contact
force) is tiled with the kidney's lower-pole IPA and calyx counts as titles.

Run: ``python examples/render_kidney_gallery.py --seeds 12 9 39`` (writes
``docs/images/kidney_gallery.png``).
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.rollout import base_env, make_env, run_episode
from agents.scripted import ForceAwareController
from fbg_env.anatomy import GROUPS
from fbg_env.rendering import SceneRenderer


def render_seed(seed: int, width: int, height: int) -> tuple[np.ndarray, str]:
    """The render (H, W, 3) of anatomy ``seed`` with the scope at its first lower calyx, and a
    caption."""
    env = make_env(anatomy_seed=seed, render_mode="rgb_array")
    try:
        base = base_env(env)
        anatomy = base.scene.anatomies[0]
        lower = anatomy.target_indices("lower")
        target = int(lower[0]) if lower.size else 0
        controller = ForceAwareController.for_env(env)
        options = {"anatomy": 0, "target": target}
        run_episode(env, controller, seed=seed, options=options, on_reset=controller.reset)
        renderer = SceneRenderer(
            base.sim, width, height, force_limit_n=base.task.config.force_limit_n
        )
        image = renderer.render(base.ground_truth)
        counts = {g: len(anatomy.target_indices(g)) for g in GROUPS}
        caption = (
            f"seed {seed}: IPA {np.degrees(anatomy.lower_ipa_rad):.0f} deg, calyces "
            f"{counts['upper']}/{counts['middle']}/{counts['lower']} (upper/middle/lower)"
        )
        return image, caption
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[12, 9, 39])
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=400)
    parser.add_argument("--out", default="docs/images/kidney_gallery.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [render_seed(s, args.width, args.height) for s in args.seeds]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.9))
    for ax, (image, caption) in zip(np.atleast_1d(axes), panels, strict=True):
        ax.imshow(image)
        ax.set_title(caption, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(args.out)


if __name__ == "__main__":
    main()
