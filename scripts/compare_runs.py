"""One method's records from two `swingrl eval` results directories, paired episode by episode: a retrained policy
against the shipped one, say.

    python scripts/compare_runs.py results/retrained docs/results/learned --method swingrl [--labels new shipped]

Both directories must hold the method's records of the same levels and episodes (the episodes are a pure function
of level, index and seed, so the pairs are the same scenarios). Prints one markdown table: per level, each side's
SR_s / SR_b and median t_seat, the paired difference in SR_s with its 95 % interval, the discordant pairs and the
exact McNemar p (``swingrl.eval.metrics.compare``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from swingrl.eval.metrics import RECORDS_FILE, compare, load_records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--method", default="swingrl")
    parser.add_argument("--labels", nargs=2, default=("a", "b"))
    args = parser.parse_args()
    sides = []
    for folder in (args.a, args.b):
        records = [r for r in load_records(folder / RECORDS_FILE).values() if r.method == args.method]
        if not records:
            raise SystemExit(f"no records of {args.method} in {folder / RECORDS_FILE}")
        sides.append(records)
    levels = sorted({r.level for r in sides[0]} & {r.level for r in sides[1]})
    if not levels:
        raise SystemExit("the two directories share no level of that method")
    a_label, b_label = args.labels

    def rates(records) -> str:
        seated = [r.time_to_seat for r in records if r.time_to_seat is not None]
        t_seat = f"{np.median(seated):.1f}" if seated else "–"
        return (f"{100 * np.mean([r.success_strict for r in records]):.1f} / "
                f"{100 * np.mean([r.success_broad for r in records]):.1f}, {t_seat}")

    print(f"| level | episodes | {a_label}: SR_s / SR_b (%), t_seat (s) | {b_label}: SR_s / SR_b (%), t_seat (s) | "
          f"SR_s {a_label} − {b_label} (points) [95 % CI] | only {a_label} / only {b_label} | McNemar p |")
    print("|---|---|---|---|---|---|---|")
    for level in levels:
        a = [r for r in sides[0] if r.level == level]
        b = [r for r in sides[1] if r.level == level]
        c = compare(a, b)
        low, high = c.sr_strict_diff_ci
        print(f"| {level} | {c.episodes} | {rates(a)} | {rates(b)} | {100 * c.sr_strict_diff:+.1f} "
              f"[{100 * low:+.1f}, {100 * high:+.1f}] | {c.a_only} / {c.b_only} | {c.mcnemar_p:.3g} |")


if __name__ == "__main__":
    main()
