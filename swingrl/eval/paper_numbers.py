"""The paper's reported numbers (paper/swingrl.tex, Sec. IV), transcribed once, for reports to print beside ours.

Units as printed in the paper: success rates in %, θ_s in degrees, E in mJ. Keys use this code base's method
and level names (``swingrl``, ``swingrl-no-residual`` …; ``L4:delay=1,loss=0.3`` …), so a report looks a cell up
by the key of its records. Nothing here is computed: a value that the paper does not print is absent.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperCell:
    """One cell of a paper table; ``None`` where the paper prints no value."""

    sr_strict: float | None = None  # %
    sr_broad: float | None = None  # %
    swing_angle_deg: float | None = None
    swing_energy_mj: float | None = None
    successes: tuple[int, int] | None = None  # (k, n) of the real-rig trials (Table IV)


def _t2(sr_s: float, sr_b: float, theta: float, energy: float) -> PaperCell:
    return PaperCell(sr_s, sr_b, theta, energy)


# Table II (tab:main) "Baseline Comparison", 256 paired episodes per level.
TABLE_II: dict[tuple[str, str], PaperCell] = {
    ("pid", "L0"): _t2(70.7, 100.0, 0.56, 2.3), ("pid", "L1"): _t2(0.0, 0.0, 13.94, 1116),
    ("pid", "L2"): _t2(0.0, 0.0, 14.22, 1123), ("pid", "L3"): _t2(0.0, 0.8, 10.59, 1359),
    ("pid", "L4"): _t2(0.0, 0.8, 10.60, 1345),
    ("mpc", "L0"): _t2(96.1, 96.1, 0.38, 1.5), ("mpc", "L1"): _t2(0.0, 0.0, 6.25, 362),
    ("mpc", "L2"): _t2(0.0, 0.0, 6.31, 363), ("mpc", "L3"): _t2(0.0, 0.0, 3.47, 237),
    ("mpc", "L4"): _t2(0.0, 0.0, 4.03, 283),
    ("residual-rl", "L0"): _t2(100.0, 100.0, 0.28, 0.4), ("residual-rl", "L1"): _t2(70.3, 92.6, 1.16, 55),
    ("residual-rl", "L2"): _t2(57.8, 82.0, 1.42, 53), ("residual-rl", "L3"): _t2(6.2, 19.9, 5.17, 1260),
    ("residual-rl", "L4"): _t2(4.3, 16.0, 5.63, 1282),
    ("swingrl", "L0"): _t2(100.0, 100.0, 0.25, 0.4), ("swingrl", "L1"): _t2(96.9, 99.2, 1.19, 42),
    ("swingrl", "L2"): _t2(89.8, 95.3, 1.48, 47), ("swingrl", "L3"): _t2(89.8, 94.9, 1.47, 41),
    ("swingrl", "L4"): _t2(69.5, 77.3, 2.41, 51),
}


def _t3(sr_s: float, sr_b: float, theta: float) -> PaperCell:
    return PaperCell(sr_s, sr_b, theta)


# Table III (tab:ablation) (a) "Residual and curriculum", 256 paired episodes: ours, w/o residual ("disables the
# residual policy and retains only the prior controller": swingrl-no-residual), w/o curriculum.
TABLE_IIIA: dict[tuple[str, str], PaperCell] = {
    ("swingrl", "L1"): _t3(96.9, 99.2, 1.19), ("swingrl-no-residual", "L1"): _t3(64.8, 87.9, 0.99),
    ("swingrl-no-curriculum", "L1"): _t3(96.1, 96.5, 1.15),
    ("swingrl", "L2"): _t3(89.8, 95.3, 1.48), ("swingrl-no-residual", "L2"): _t3(53.1, 78.5, 1.30),
    ("swingrl-no-curriculum", "L2"): _t3(85.9, 91.0, 1.41),
    ("swingrl", "L3"): _t3(89.8, 94.9, 1.47), ("swingrl-no-residual", "L3"): _t3(7.8, 25.4, 4.17),
    ("swingrl-no-curriculum", "L3"): _t3(89.1, 91.8, 1.45),
    ("swingrl", "L4"): _t3(69.5, 77.3, 2.41), ("swingrl-no-residual", "L4"): _t3(3.5, 7.8, 4.95),
    ("swingrl-no-curriculum", "L4"): _t3(58.2, 63.3, 2.35),
}

# Table III (b) "World model": L4 with delay d (100 ms = 1 control period, 200 ms = 2) and loss rate p pinned,
# 256 paired episodes: ours vs w/o WM (hold-last: swingrl-no-wm).
TABLE_IIIB: dict[tuple[str, str], PaperCell] = {
    ("swingrl", "L4:delay=1,loss=0.3"): _t3(69.1, 80.5, 2.38),
    ("swingrl-no-wm", "L4:delay=1,loss=0.3"): _t3(44.9, 66.8, 3.61),
    ("swingrl", "L4:delay=1,loss=0.5"): _t3(69.9, 80.5, 2.38),
    ("swingrl-no-wm", "L4:delay=1,loss=0.5"): _t3(10.9, 21.1, 5.76),
    ("swingrl", "L4:delay=2,loss=0.3"): _t3(69.9, 79.3, 2.40),
    ("swingrl-no-wm", "L4:delay=2,loss=0.3"): _t3(35.5, 56.2, 4.22),
    ("swingrl", "L4:delay=2,loss=0.5"): _t3(69.5, 77.0, 2.40),
    ("swingrl-no-wm", "L4:delay=2,loss=0.5"): _t3(3.1, 8.2, 6.79),
}

# Table III (c) "Wind band": L4 with the mean-wind band pinned, 128 paired episodes, ours only. The 8–10 m/s band
# that reports add is beyond the paper and has no entry here.
TABLE_IIIC: dict[tuple[str, str], PaperCell] = {
    ("swingrl", "L4:wind=0-2"): _t3(93.8, 96.9, 1.24),
    ("swingrl", "L4:wind=2-4"): _t3(93.8, 97.7, 1.43),
    ("swingrl", "L4:wind=4-6"): _t3(78.1, 86.7, 1.97),
    ("swingrl", "L4:wind=6-8"): _t3(50.8, 64.1, 2.94),
}


def _rig(k: int) -> PaperCell:
    return PaperCell(successes=(k, 20))


# Table IV (tab:real-rig) "Real-Rig Test": 20 physical trials per cell, success judged by the operator (seated
# within 60 s). (a) the rig's natural loss p ≈ 0.03; (b) bursty loss injected at 0.3 and 0.5. Our counterpart is
# the simulated rig proxy L5 and its injected_loss variants.
TABLE_IV: dict[tuple[str, str], PaperCell] = {
    ("swingrl", "L5"): _rig(18), ("swingrl-no-wm", "L5"): _rig(16),
    ("swingrl", "L5:injected_loss=0.3"): _rig(17), ("swingrl-no-wm", "L5:injected_loss=0.3"): _rig(14),
    ("swingrl", "L5:injected_loss=0.5"): _rig(15), ("swingrl-no-wm", "L5:injected_loss=0.5"): _rig(12),
}
