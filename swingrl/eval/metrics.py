"""Per-episode records and the paper's metrics over them (Sec. IV-C): SR_s, SR_b, θ_s, E.

θ_s and E are averaged over every control step of every episode, failures included, so that aborting early on a
hard case cannot improve them. A record therefore keeps the per-episode *sums* and the step count; the level's
θ_s is Σ sums / Σ steps over its episodes, not the mean of per-episode means (which would weight a 20-step
failure like a 300-step timeout). Success rates carry 95 % Wilson score intervals (SciPy's). Time to seat is summarised
by its median and quartiles over strict successes. The episodes are paired (every method plays the same
scenarios), so two methods are compared on the same episodes (:func:`compare`). Everything is SI (rad, J, s);
reports convert. Records and traces are stored as JSON Lines; the readers here are what every consumer uses.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import numpy as np
from scipy.stats import binomtest

from swingrl.sim.task import FAILURES

if TYPE_CHECKING:
    from swingrl.rollout import EpisodeLog

RecordKey = tuple[str, str, int, int]  # (method, level, seed, episode)
RECORDS_FILE = "episodes.jsonl"  # in a results directory: one EpisodeRecord per line
TRACES_FILE = "traces.jsonl"  # one EpisodeTrace per line (``swingrl eval --traces``)


@dataclass(frozen=True)
class EpisodeRecord:
    """The outcome of one episode of one method. Sums run over the control steps 1 … steps (post-step states)."""

    method: str
    level: str
    episode: int
    seed: int
    success_strict: bool
    success_broad: bool
    failure: str | None  # None on success, else one of swingrl.sim.core.FAILURES
    steps: int
    swing_angle_sum: float  # rad, Σ_t θ_s(t)
    swing_energy_sum: float  # J, Σ_t E(t)
    time_to_seat: float | None  # s from the start to broad seating (the episode ends there); None if it never seats
    level_digest: str  # swingrl.levels.level_digest of the level played: resume never mixes two variants

    @property
    def key(self) -> RecordKey:
        return (self.method, self.level, self.seed, self.episode)

    @property
    def swing_angle_mean(self) -> float:
        return self.swing_angle_sum / self.steps

    @property
    def swing_energy_mean(self) -> float:
        return self.swing_energy_sum / self.steps

    def to_json(self) -> dict:
        return dict(asdict(self), swing_angle_mean=self.swing_angle_mean, swing_energy_mean=self.swing_energy_mean)

    @classmethod
    def from_log(cls, log: EpisodeLog, method: str) -> "EpisodeRecord":
        """The record of a played episode (``swingrl.rollout.EpisodeLog``): the outcome keys of the final info,
        ``steps`` = T, the ``math.fsum`` of the swing angle and energy over the post-step infos 1 … T (the reset
        info is not counted), ``time_to_seat`` = T × control_dt (rounded to 9 digits) when it seated."""
        final = log.infos[-1]
        return cls(method=method, level=log.level, episode=int(log.episode), seed=int(log.seed),
                   success_strict=final["success_strict"], success_broad=final["success_broad"],
                   failure=final["failure"], steps=log.length,
                   swing_angle_sum=math.fsum(i["swing_angle"] for i in log.infos[1:]),
                   swing_energy_sum=math.fsum(i["swing_energy"] for i in log.infos[1:]),
                   time_to_seat=round(log.length * log.control_dt, 9) if final["success_broad"] else None,
                   level_digest=log.level_digest)

    @classmethod
    def from_json(cls, obj: dict) -> "EpisodeRecord":
        """Inverse of :meth:`to_json`; the stored means are derived values and are recomputed, not trusted."""
        return cls(**_checked_fields(cls, obj, derived=("swing_angle_mean", "swing_energy_mean")))


@dataclass(frozen=True)
class EpisodeTrace:
    """Per-step swing angle and energy of one episode, for figures: index 0 is the start state, then one value
    per control step, so ``sum(swing_energy[1:])`` is the record's ``swing_energy_sum``."""

    method: str
    level: str
    episode: int
    seed: int
    dt: float  # s, control period
    swing_angle: tuple[float, ...]  # rad
    swing_energy: tuple[float, ...]  # J
    level_digest: str

    @property
    def key(self) -> RecordKey:
        return (self.method, self.level, self.seed, self.episode)

    def to_json(self) -> dict:
        # Six significant digits: traces only feed figures, and this halves their size on disk.
        obj = asdict(self)
        obj["swing_angle"] = [float(f"{x:.6g}") for x in self.swing_angle]
        obj["swing_energy"] = [float(f"{x:.6g}") for x in self.swing_energy]
        return obj

    @classmethod
    def from_log(cls, log: EpisodeLog, method: str) -> "EpisodeTrace":
        """The per-step swing angle and energy of a played episode, reset state first."""
        return cls(method=method, level=log.level, episode=int(log.episode), seed=int(log.seed), dt=log.control_dt,
                   swing_angle=tuple(i["swing_angle"] for i in log.infos),
                   swing_energy=tuple(i["swing_energy"] for i in log.infos), level_digest=log.level_digest)

    @classmethod
    def from_json(cls, obj: dict) -> "EpisodeTrace":
        fields = _checked_fields(cls, obj)
        return cls(**dict(fields, swing_angle=tuple(fields["swing_angle"]), swing_energy=tuple(fields["swing_energy"])))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_FIELD_CHECKS = {  # annotation (as written above) -> whether a JSON value fits it
    "str": lambda v: isinstance(v, str),
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "bool": lambda v: isinstance(v, bool),
    "float": _is_number,
    "str | None": lambda v: v is None or isinstance(v, str),
    "float | None": lambda v: v is None or _is_number(v),
    "tuple[float, ...]": lambda v: isinstance(v, list) and all(_is_number(x) for x in v),
}


def _checked_fields(cls, obj, derived: tuple[str, ...] = ()) -> dict:
    """The dataclass fields of ``obj``; a JSON line with a missing, unknown or mistyped field is not a ``cls``."""
    if not isinstance(obj, dict):
        raise ValueError(f"a JSON {type(obj).__name__}, not an object")
    fields = {f.name: f.type for f in dataclasses.fields(cls)}
    missing = [name for name in fields if name not in obj]
    unknown = [name for name in obj if name not in fields and name not in derived]
    if missing or unknown:
        raise ValueError("; ".join(([f"missing {', '.join(missing)}"] if missing else [])
                                   + ([f"unknown {', '.join(unknown)}"] if unknown else [])))
    mistyped = [name for name, kind in fields.items() if not _FIELD_CHECKS[kind](obj[name])]
    if mistyped:
        raise ValueError("mistyped " + ", ".join(f"{name}={obj[name]!r} (not {fields[name]})" for name in mistyped))
    return {name: obj[name] for name in fields}


@dataclass(frozen=True)
class Summary:
    """Metrics of one method on one level, in SI units."""

    method: str
    level: str
    level_digest: str
    episodes: int
    sr_strict: float  # fraction
    sr_broad: float
    sr_strict_ci: tuple[float, float]  # 95 % Wilson interval
    sr_broad_ci: tuple[float, float]
    swing_angle: float  # rad, mean over every control step of every episode
    swing_energy: float  # J, likewise
    time_to_seat: float | None  # s, median over the strict successes (None without any)
    time_to_seat_iqr: tuple[float, float] | None  # s, (25th, 75th) percentile over the strict successes
    outcomes: dict[str, int]  # how the episodes ended: OUTCOMES → count (they sum to ``episodes``)


OUTCOMES = ("strict", "broad_only", *FAILURES)
"""How an episode ends: strict seating; seated after touching a pin first ("broad_only": SR_b but not SR_s); or the
failure that ended it (``swingrl.sim.task.FAILURES``). Where a method loses episodes is in these counts."""


def outcome(record: EpisodeRecord) -> str:
    if record.success_strict:
        return "strict"
    return "broad_only" if record.success_broad else str(record.failure)


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion; unlike the normal approximation it stays inside
    [0, 1] and is informative at 0/n and n/n, which is where benchmark success rates often sit."""
    if n < 1:
        raise ValueError(f"a success rate needs at least one episode, got n={n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, {n}], got {successes}")
    ci = binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _group(records: Iterable[EpisodeRecord]) -> tuple[str, str, str]:
    """The (method, level, level digest) that all of ``records`` share; one level name defined two ways (records
    from before a change of the ladder) is two groups."""
    groups = {(r.method, r.level, r.level_digest) for r in records}
    if len(groups) != 1:
        raise ValueError(f"expected the records of one method on one level definition, got {sorted(groups)}")
    return next(iter(groups))


def summarize(records: Iterable[EpisodeRecord]) -> Summary:
    """Metrics of one (method, level) group. Records are sorted by key first, so the result does not depend
    on the order episodes finished in."""
    records = sorted(records, key=lambda r: r.key)
    if not records:
        raise ValueError("cannot summarise an empty set of episode records")
    method, level, digest = _group(records)
    n = len(records)
    strict = sum(r.success_strict for r in records)
    broad = sum(r.success_broad for r in records)
    steps = sum(r.steps for r in records)
    seat_times = [r.time_to_seat for r in records if r.success_strict]
    q1, median, q3 = (float(q) for q in np.percentile(seat_times, (25, 50, 75))) if seat_times else (None,) * 3
    ends = Counter(outcome(r) for r in records)
    return Summary(
        method=method, level=level, level_digest=digest, episodes=n,
        sr_strict=strict / n, sr_broad=broad / n,
        sr_strict_ci=wilson_interval(strict, n), sr_broad_ci=wilson_interval(broad, n),
        swing_angle=math.fsum(r.swing_angle_sum for r in records) / steps,
        swing_energy=math.fsum(r.swing_energy_sum for r in records) / steps,
        time_to_seat=median, time_to_seat_iqr=None if median is None else (q1, q3),
        outcomes={**{k: ends[k] for k in OUTCOMES}, **{k: c for k, c in ends.items() if k not in OUTCOMES}},
    )


# ---------------------------------------------------------------------------------------------- paired comparison
@dataclass(frozen=True)
class Comparison:
    """Method ``a`` against method ``b`` on the same episodes of one level, by strict success."""

    level: str
    method_a: str
    method_b: str
    episodes: int
    sr_strict_diff: float  # SR_s(a) − SR_s(b), fraction
    sr_strict_diff_ci: tuple[float, float]  # 95 %, Newcombe's paired square-and-add interval
    a_only: int  # discordant pairs: episodes only a seats strictly
    b_only: int  # … only b seats strictly
    mcnemar_p: float  # exact (binomial) McNemar test on the discordant pairs, two-sided


def paired_difference_interval(both: int, a_only: int, b_only: int, neither: int) -> tuple[float, float]:
    """95 % interval for p_a − p_b from paired outcomes: Newcombe's (1998) method 10, square-and-add of the two
    Wilson intervals with the continuity-corrected phi correlation of the pairs.

    Chosen over a Wald interval on the paired differences, which collapses to a point when no pair is discordant
    (at 100 % vs 100 %) and overshoots [-1, 1] near the bounds, where benchmark success rates sit."""
    n = both + a_only + b_only + neither
    p_a, p_b = (both + a_only) / n, (both + b_only) / n
    lo_a, hi_a = wilson_interval(both + a_only, n)
    lo_b, hi_b = wilson_interval(both + b_only, n)
    margins = (both + a_only) * (b_only + neither) * (both + b_only) * (a_only + neither)
    cross = both * neither - a_only * b_only
    corrected = cross - n / 2 if cross > n / 2 else (cross if cross < 0 else 0.0)
    phi = corrected / math.sqrt(margins) if margins else 0.0
    delta = p_a - p_b
    lower = delta - math.sqrt(max(0.0, (p_a - lo_a) ** 2 - 2 * phi * (p_a - lo_a) * (hi_b - p_b) + (hi_b - p_b) ** 2))
    upper = delta + math.sqrt(max(0.0, (p_b - lo_b) ** 2 - 2 * phi * (p_b - lo_b) * (hi_a - p_a) + (hi_a - p_a) ** 2))
    return max(-1.0, lower), min(1.0, upper)


def compare(records_a: Iterable[EpisodeRecord], records_b: Iterable[EpisodeRecord]) -> Comparison:
    """Two methods' records of one level, paired by (seed, episode); both must cover the same episodes."""
    by_a = {(r.seed, r.episode): r for r in records_a}
    by_b = {(r.seed, r.episode): r for r in records_b}
    if not by_a or set(by_a) != set(by_b):
        raise ValueError("a paired comparison needs both methods' records of the same, non-empty set of episodes")
    method_a, level, digest = _group(by_a.values())
    method_b, level_b, digest_b = _group(by_b.values())
    if (level_b, digest_b) != (level, digest):
        raise ValueError(f"cannot pair records of {level} ({digest}) with records of {level_b} ({digest_b})")
    pairs = [(by_a[k].success_strict, by_b[k].success_strict) for k in by_a]
    both = sum(a and b for a, b in pairs)
    a_only = sum(a and not b for a, b in pairs)
    b_only = sum(b and not a for a, b in pairs)
    discordant = a_only + b_only
    return Comparison(
        level=level, method_a=method_a, method_b=method_b, episodes=len(pairs),
        sr_strict_diff=(a_only - b_only) / len(pairs),
        sr_strict_diff_ci=paired_difference_interval(both, a_only, b_only, len(pairs) - both - discordant),
        a_only=a_only, b_only=b_only,
        mcnemar_p=float(binomtest(a_only, discordant).pvalue) if discordant else 1.0,
    )


# ---------------------------------------------------------------------------------------------- reading back
def _load_keyed(path: Path, kind):
    """Objects of ``kind`` by key from a JSON Lines file (none if it does not exist). A last line without its
    newline was cut short by a kill and is not a record; a line anywhere else that is not valid JSON, or is JSON
    but not a ``kind`` (a missing, unknown or mistyped field), is an error naming the line. A duplicate key keeps
    its first object (episodes are deterministic, so duplicates agree)."""
    if not path.exists():
        return {}
    by_key = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").split("\n")[:-1], 1):
        try:
            item = kind.from_json(json.loads(line))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}:{number}: corrupt record ({err.msg}); remove that line to resume") from None
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}:{number}: corrupt record (not a {kind.__name__}: {err}); "
                             "remove that line to resume") from None
        by_key.setdefault(item.key, item)
    return by_key


def load_records(path: Path) -> dict[RecordKey, EpisodeRecord]:
    return _load_keyed(path, EpisodeRecord)


def load_traces(path: Path) -> dict[RecordKey, EpisodeTrace]:
    return _load_keyed(path, EpisodeTrace)
