"""Arm against gantry on the same paired episodes: one markdown table from two results directories.

    python scripts/arm_vs_gantry.py --arm docs/results/arm --gantry docs/results/learned \
        [--methods prior prior-wm] [--out docs/results/arm/vs_gantry.md]

Both directories are `swingrl eval` outputs (episodes.jsonl); the arm's were made with ``--robot iiwa14``. Per
method and level it shows SR_s / SR_b, θ_s, E and t_seat of each end-effector over the episodes both hold, and
the paired difference of strict success (arm − gantry) with its 95 % interval and McNemar p, as `swingrl eval`
compares methods (swingrl.eval.metrics.compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from swingrl.eval.metrics import RECORDS_FILE, compare, load_records, summarize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arm", type=Path, default=Path("docs/results/arm"))
    parser.add_argument("--gantry", type=Path, default=Path("docs/results/learned"))
    parser.add_argument("--methods", nargs="+", default=["prior", "prior-wm"])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    arm, gantry = load_records(args.arm / RECORDS_FILE), load_records(args.gantry / RECORDS_FILE)
    levels = sorted({k[1] for k in arm})
    lines = ["| Method | Level | end-effector | episodes | SR_s / SR_b (%) | θ_s (°) | E (mJ) | t_seat (s), median "
             "| ΔSR_s arm − gantry (%) [95 % CI] | only arm / only gantry | McNemar p |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for method in args.methods:
        for level in levels:
            keys = sorted(k for k in arm if k[0] == method and k[1] == level and k in gantry)
            if not keys:
                continue
            a = [arm[k] for k in keys]
            # the arm's records carry the end-effector in their level digest; pair them under the gantry's digest
            g = [gantry[k] for k in keys]
            a_as_g = [dataclasses.replace(r, method=f"{method} (iiwa14)", level_digest=g[0].level_digest) for r in a]
            c = compare(a_as_g, g)
            for name, records, extra in (("gantry", g, ""), ("iiwa14", a, (
                    f"{100 * c.sr_strict_diff:+.1f} [{100 * c.sr_strict_diff_ci[0]:.1f}, "
                    f"{100 * c.sr_strict_diff_ci[1]:.1f}] | {c.a_only} / {c.b_only} | {c.mcnemar_p:.3g}"))):
                s = summarize(records)
                seat = "–" if s.time_to_seat is None else f"{s.time_to_seat:.1f}"
                lines.append(f"| {method} | {level} | {name} | {s.episodes} | {100 * s.sr_strict:.1f} / "
                             f"{100 * s.sr_broad:.1f} | {math.degrees(s.swing_angle):.2f} | "
                             f"{1e3 * s.swing_energy:.1f} | {seat} | {extra or ' | | '} |")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
