"""Which calyces can the scope reach under the force limit? The table per calyx group and the plot
against the lower-pole IPA (see :mod:`agents.reachability_study`).

Run: ``python examples/reachability_table.py --anatomies 50`` (anatomy seeds 0..49; about
12 minutes on 2 cores shared with other jobs). Writes ``--csv`` and ``--plot`` and prints the
Markdown table.
"""

from __future__ import annotations

import argparse
import csv

from agents.reachability_study import group_rows, markdown, measure, plot_against_ipa
from fbg_env.anatomy.reachability import DEFAULT_TOLERANCE_MM
from fbg_env.utils.atomic_files import atomic_write
from fbg_env.utils.cli_args import non_negative_int, positive_int


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--anatomies", type=positive_int, default=50, help="kidneys")
    parser.add_argument("--first-seed", type=non_negative_int, default=0, help="first seed")
    parser.add_argument("--force-limit", type=float, default=0.5, help="N")
    parser.add_argument("--workers", type=positive_int, default=None, help="processes")
    parser.add_argument(
        "--tolerance", type=float, default=DEFAULT_TOLERANCE_MM, help="path intrusion, mm"
    )
    parser.add_argument("--csv", default="docs/results/reachability.csv", help="per-target CSV")
    parser.add_argument(
        "--plot", default="docs/images/reachability_vs_ipa.png", help="PNG against the IPA"
    )
    args = parser.parse_args()
    records = measure(args.anatomies, args.first_seed, args.force_limit, args.workers)

    def write(stream) -> None:
        writer = csv.DictWriter(stream, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)

    atomic_write(args.csv, write, binary=False)
    plot_against_ipa(records, args.plot)
    print(markdown(group_rows(records, args.tolerance), args.force_limit, args.tolerance), end="")


if __name__ == "__main__":
    main()
