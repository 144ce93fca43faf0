"""Strict and broad success by mean-wind band, from the records of a `swingrl eval` results directory.

    python scripts/wind_bands.py results/table2 --level L4 [--bands 4 5 6 7 8]

The mean wind of an episode is its scenario's draw (a pure function of level, episode and seed), so the table
needs only the records. Prints one markdown table: per method and band, the episodes, SR_s and SR_b (%).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swingrl.eval.metrics import RECORDS_FILE, load_records
from swingrl.sim import scenario as scenario_lib


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--level", default="L4")
    parser.add_argument("--bands", type=float, nargs="+", default=[4.0, 5.0, 6.0, 7.0, 8.0],
                        help="band edges in m/s")
    args = parser.parse_args()
    records = [r for r in load_records(args.results / RECORDS_FILE).values() if r.level == args.level]
    if not records:
        raise SystemExit(f"no records of level {args.level} in {args.results / RECORDS_FILE}")
    edges = args.bands
    bands = list(zip(edges[:-1], edges[1:]))
    wind = {(r.episode, r.seed): scenario_lib.sample(args.level, r.episode, r.seed).wind.mean_speed for r in records}
    methods = list(dict.fromkeys(r.method for r in records))
    print(f"| method | {' | '.join(f'{lo:g}–{hi:g} m/s' for lo, hi in bands)} |")
    print("|---|" + "---|" * len(bands))
    for method in methods:
        cells = []
        for lo, hi in bands:
            last = hi == edges[-1]  # the last band includes its upper edge
            inside = [r for r in records if r.method == method
                      and (lo <= wind[(r.episode, r.seed)] < hi or last and wind[(r.episode, r.seed)] == hi)]
            if not inside:
                cells.append("–")
                continue
            strict = 100.0 * sum(r.success_strict for r in inside) / len(inside)
            broad = 100.0 * sum(r.success_broad for r in inside) / len(inside)
            cells.append(f"{strict:.1f} / {broad:.1f} (n = {len(inside)})")
        print(f"| {method} | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
