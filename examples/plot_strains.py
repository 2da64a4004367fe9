"""Plot the 40 FBG strains of free-space bends of 30, 85, 120 and 185 deg (the paper's Fig. 4
set-ups), without and with a probe contact, to a PNG.

Run: ``python examples/plot_strains.py --out strains.png``
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fbg_env.sensing.sensor import FBGSensor
from fbg_env.sim.scenes import ProbeScene
from fbg_env.sim.simulator import ActuatorState, ScopeSimulator

BENDS_DEG = (30.0, 85.0, 120.0, 185.0)


def strain_profiles(
    contact_force_n: float = 0.3, contact_arc_mm: float = 100.0, seed: int = 0
) -> dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per bend (deg): node arcs (mm), strains without contact, strains with contact (µε)."""
    sensor = FBGSensor()
    sim = ScopeSimulator(scene=ProbeScene(), node_arc_mm=sensor.layout.axial_positions_mm)
    rng = np.random.default_rng(seed)
    out = {}
    for bend in BENDS_DEG:
        sim.reset(ActuatorState(bend_rad=math.radians(bend)))
        sim.settle(0.5)
        sensor.reset(rng)
        free = sensor.measure(sim.ground_truth().profile, 0.05, rng)
        sim.engage_probe(contact_arc_mm, contact_force_n, azimuth_rad=math.pi)
        sim.settle(2.0)
        truth = sim.ground_truth()
        pressed = sensor.measure(truth.profile, 0.05, rng)
        out[bend] = (truth.node_arc_mm, free, pressed)
    sim.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("strains.png"))
    parser.add_argument("--force-n", type=float, default=0.3, help="probe force, N")
    parser.add_argument("--arc-mm", type=float, default=100.0, help="probe location, mm")
    args = parser.parse_args()
    profiles = strain_profiles(args.force_n, args.arc_mm)
    fig, axes = plt.subplots(
        2, len(BENDS_DEG), figsize=(14, 5.6), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    for column, (bend, (arcs, free, pressed)) in enumerate(profiles.items()):
        top, bottom = axes[0, column], axes[1, column]
        top.plot(arcs, free, "o-", ms=3, label="free space")
        top.plot(arcs, pressed, "s--", ms=3, label=f"{args.force_n:.1f} N at {args.arc_mm:.0f} mm")
        bottom.plot(arcs, pressed - free, "k.-", ms=3)
        for ax in (top, bottom):
            ax.axvline(args.arc_mm, color="0.7", lw=0.8)
            ax.grid(alpha=0.3)
        top.set_title(f"bend {bend:.0f} deg")
        bottom.set_xlabel("arc along the tube (mm)")
    axes[0, 0].set_ylabel("strain (µε)")
    axes[1, 0].set_ylabel("contact - free (µε)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
