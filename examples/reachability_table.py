"""Which calyces can the 40 mm bending section reach? Path intrusion per calyx group.

Samples ``--anatomies`` default kidneys (seeds 0, 1, ...), runs the kinematic workspace check of
:mod:`fbg_env.anatomy.reachability` on every target and prints a Markdown table per calyx group: the
path intrusion (how far, in mm, the walls must give way on the best path to the target) and the
fraction of targets the ``target_group="reachable"`` draw keeps at ``--tolerance``.

Run: ``python examples/reachability_table.py --anatomies 12``
"""

from __future__ import annotations

import argparse

import numpy as np

from fbg_env.anatomy.kidney import GROUPS, sample_kidney
from fbg_env.anatomy.reachability import DEFAULT_TOLERANCE_MM, target_reachability
from fbg_env.utils.cli_args import positive_int


def reachability_rows(anatomies: int, tolerance_mm: float) -> list[dict[str, float | str]]:
    """One row per calyx group: targets, reachable fraction and intrusion statistics (mm)."""
    values: dict[str, list[tuple[float, float]]] = {g: [] for g in GROUPS}
    for seed in range(anatomies):
        kidney = sample_kidney(np.random.default_rng(seed))
        for calyx, target in zip(kidney.calyces, kidney.targets_mm, strict=True):
            result = target_reachability(kidney, target)
            values[calyx.group].append((result.static_intrusion_mm, result.path_intrusion_mm))
    rows = []
    for group in GROUPS:
        data = np.array(values[group]).reshape(-1, 2)
        if data.size == 0:
            continue
        path = data[:, 1]
        finite = path[np.isfinite(path)]
        rows.append(
            {
                "group": group,
                "targets": float(len(path)),
                "reachable": float(np.mean(path <= tolerance_mm)),
                "static_median_mm": float(np.median(data[:, 0])),
                "path_min_mm": float(finite.min()) if finite.size else float("inf"),
                "path_median_mm": float(np.median(path)),
                "path_max_mm": float(finite.max()) if finite.size else float("inf"),
                "out_of_reach": float(np.mean(~np.isfinite(path))),
            }
        )
    return rows


def markdown(rows: list[dict[str, float | str]], tolerance_mm: float) -> str:
    lines = [
        f"| calyx group | targets | reachable (path <= {tolerance_mm:g} mm) | final-pose "
        "intrusion, median (mm) | path intrusion min / median / max (mm) | no pose reaches |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {r['targets']:.0f} | {100 * r['reachable']:.0f} % | "
            f"{r['static_median_mm']:.2f} | {r['path_min_mm']:.2f} / {r['path_median_mm']:.2f} / "
            f"{r['path_max_mm']:.2f} | {100 * r['out_of_reach']:.0f} % |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--anatomies", type=positive_int, default=12, help="kidneys (seeds 0..)")
    parser.add_argument(
        "--tolerance", type=float, default=DEFAULT_TOLERANCE_MM, help="path intrusion, mm"
    )
    args = parser.parse_args()
    print(markdown(reachability_rows(args.anatomies, args.tolerance), args.tolerance), end="")


if __name__ == "__main__":
    main()
