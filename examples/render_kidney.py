"""Render a sampled kidney with the scope bent inside it, coloured by contact force.

Blue segments carry no contact force; yellow is half the force limit (0.5 N) and red at or above
it. The inset (top right) is the endoscope view from the tube tip. Runs headless (pybullet DIRECT,
TinyRenderer)::

    python examples/render_kidney.py --out kidney.png --seed 0 --bend-deg 120 --insertion-mm 30
"""

from __future__ import annotations

import argparse

from fbg_env.rendering import DEFAULT_BEND_DEG, DEFAULT_INSERTION_MM, render_kidney_png


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="kidney.png", help="PNG file to write")
    parser.add_argument("--seed", type=int, default=0, help="anatomy seed")
    parser.add_argument("--bend-deg", type=float, default=DEFAULT_BEND_DEG, help="tendon bend")
    parser.add_argument(
        "--insertion-mm", type=float, default=DEFAULT_INSERTION_MM, help="insertion, mm"
    )
    parser.add_argument(
        "--roll-deg", type=float, default=None, help="roll (default: toward the lateral calyces)"
    )
    parser.add_argument("--width", type=int, default=480, help="image width, pixels")
    parser.add_argument("--height", type=int, default=360, help="image height, pixels")
    parser.add_argument("--no-tip-view", action="store_true", help="omit the endoscope inset")
    args = parser.parse_args(argv)
    path = render_kidney_png(
        args.out,
        seed=args.seed,
        bend_deg=args.bend_deg,
        insertion_mm=args.insertion_mm,
        roll_deg=args.roll_deg,
        width=args.width,
        height=args.height,
        tip_view=not args.no_tip_view,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
