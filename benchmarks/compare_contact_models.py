"""SDF tissue contact against pybullet's mesh contact, and how long a substep can be.

1. One scripted actuation in a seeded kidney with ``contact="sdf"`` and ``contact="mesh"``: the
   largest contact force per control step of each, their RMS difference, and a plot.
2. The SDF contact with substeps of 5 ms (the reference), 12.5, 25 and 50 ms: RMS differences
   of tip position and largest contact force from the reference over the same actuation, and
   the simulator's control steps/s of each (ratios, one run).

Run: ``python benchmarks/compare_contact_models.py [--steps 300] [--out docs/images/...png]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from fbg_env.anatomy.clinical_kidney import sample_kidney
from fbg_env.sim.scenes import KidneyScene
from fbg_env.sim.scope_config import ScopeConfig
from fbg_env.sim.simulator import ScopeSimulator
from fbg_env.utils.benchmark import force_traces, scripted_actions, trace


def substep_run(timestep_s: float, actions: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Tip path (mm), largest contact force (N) per control step, wall time (s) and refined
    redos of one SDF-contact run with substeps of ``timestep_s``."""
    config = ScopeConfig(physics_timestep_s=timestep_s)
    every = max(1, round(0.1 / timestep_s))  # the mass matrix every 0.1 s, as the default
    scene = KidneyScene(sample_kidney(np.random.default_rng(seed)))
    sim = ScopeSimulator(config, scene, mass_matrix_every=every)
    sim.reset()
    start = time.perf_counter()
    tips, forces = trace(sim, actions)
    seconds = time.perf_counter() - start
    refined = sim.refined_steps
    sim.close()
    return {"tip": tips, "force": forces, "seconds": seconds, "refined": refined}


def plot(traces: dict[str, np.ndarray], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = 0.05 * np.arange(len(traces["sdf"]))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(t, traces["mesh"], label="mesh (pybullet, 1000 N/m walls, 10 ms substeps)", lw=1.2)
    ax.plot(t, traces["sdf"], label="sdf (tissue law, 25 ms substeps)", lw=1.2)
    ax.axhline(0.5, color="grey", ls="--", lw=0.8, label="force limit 0.5 N")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("largest contact force (N)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=300, help="control steps of 50 ms")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="PNG of the force traces")
    args = parser.parse_args()
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    traces = force_traces(steps=args.steps, seed=args.seed)
    diff = traces["sdf"] - traces["mesh"]
    tip_gap = np.linalg.norm(traces["sdf_tip"] - traces["mesh_tip"], axis=1)
    print(f"[sdf vs mesh, {args.steps} scripted steps in kidney seed {args.seed}]")
    for name in ("sdf", "mesh"):
        f = traces[name]
        print(f"  {name:<5} force mean {f.mean():.3f} N, max {f.max():.3f} N, "
              f"in contact {100 * np.mean(f > 0):.0f} %")  # fmt: skip
    print(f"  RMS force difference {np.sqrt(np.mean(diff**2)):.3f} N, "
          f"mean tip distance {tip_gap.mean():.2f} mm (max {tip_gap.max():.2f})")  # fmt: skip
    if args.out is not None:
        plot(traces, args.out)
        print(f"  plot: {os.fspath(args.out)}")
    actions = scripted_actions(np.random.default_rng(args.seed), args.steps)
    runs = {h: substep_run(h, actions, args.seed) for h in (0.005, 0.0125, 0.025, 0.05)}
    reference = runs[0.005]
    print("[substep length, SDF contact; reference 5 ms]")
    print(f"  {'substep':>8}{'tip RMS (mm)':>14}{'force RMS (N)':>15}{'steps/s vs 5 ms':>17}"
          f"{'refined':>9}")  # fmt: skip
    for h, run in runs.items():
        tip = np.sqrt(np.mean(np.sum((run["tip"] - reference["tip"]) ** 2, axis=1)))
        force = np.sqrt(np.mean((run["force"] - reference["force"]) ** 2))
        speed = reference["seconds"] / run["seconds"]
        print(f"  {1000 * h:>6.1f}ms{tip:>14.3f}{force:>15.3f}{speed:>16.1f}x{run['refined']:>9}")


if __name__ == "__main__":
    main()
