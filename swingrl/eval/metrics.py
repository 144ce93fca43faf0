"""Per-episode records and the paper's metrics over them (Sec. IV-C): SR_s, SR_b, θ_s, E.

θ_s and E are averaged over every control step of every episode, failures included, so that aborting early on a
hard case cannot improve them. A record therefore keeps the per-episode *sums* and the step count; the level's
θ_s is Σ sums / Σ steps over its episodes, not the mean of per-episode means (which would weight a 20-step
failure like a 300-step timeout). Success rates carry 95 % Wilson score intervals. Everything is SI (rad, J);
reports convert. Records and traces are stored as JSON Lines; the readers here are what every consumer uses.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

Z95 = 1.959963984540054  # two-sided 95 % standard-normal quantile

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
    def from_json(cls, obj: dict) -> "EpisodeRecord":
        """Inverse of :meth:`to_json`; the stored means are derived values and are recomputed, not trusted."""
        fields = {k: v for k, v in obj.items() if k not in ("swing_angle_mean", "swing_energy_mean")}
        return cls(**fields)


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
    def from_json(cls, obj: dict) -> "EpisodeTrace":
        return cls(**dict(obj, swing_angle=tuple(obj["swing_angle"]), swing_energy=tuple(obj["swing_energy"])))


@dataclass(frozen=True)
class Summary:
    """Metrics of one method on one level, in SI units."""

    method: str
    level: str
    episodes: int
    sr_strict: float  # fraction
    sr_broad: float
    sr_strict_ci: tuple[float, float]  # 95 % Wilson interval
    sr_broad_ci: tuple[float, float]
    swing_angle: float  # rad, mean over every control step of every episode
    swing_energy: float  # J, likewise


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; unlike the normal approximation it stays inside [0, 1]
    and is informative at 0/n and n/n, which is where benchmark success rates often sit."""
    if n < 1:
        raise ValueError(f"a success rate needs at least one episode, got n={n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, {n}], got {successes}")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize(records: Iterable[EpisodeRecord]) -> Summary:
    """Metrics of one (method, level) group. Records are sorted by key first, so the result does not depend
    on the order episodes finished in."""
    records = sorted(records, key=lambda r: r.key)
    if not records:
        raise ValueError("cannot summarise an empty set of episode records")
    groups = {(r.method, r.level) for r in records}
    if len(groups) != 1:
        raise ValueError(f"summarize() takes records of one (method, level), got {sorted(groups)}")
    (method, level), = groups
    n = len(records)
    strict = sum(r.success_strict for r in records)
    broad = sum(r.success_broad for r in records)
    steps = sum(r.steps for r in records)
    return Summary(
        method=method, level=level, episodes=n,
        sr_strict=strict / n, sr_broad=broad / n,
        sr_strict_ci=wilson_interval(strict, n), sr_broad_ci=wilson_interval(broad, n),
        swing_angle=math.fsum(r.swing_angle_sum for r in records) / steps,
        swing_energy=math.fsum(r.swing_energy_sum for r in records) / steps,
    )


# ---------------------------------------------------------------------------------------------- reading back
def read_jsonl(path: Path) -> list[dict]:
    """The complete lines of a JSON Lines file (none if it does not exist). A last line without its newline was
    cut short by a kill and is not a record; a corrupt line anywhere else is an error."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").split("\n")[:-1]
    objects = []
    for number, line in enumerate(lines, 1):
        try:
            objects.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}:{number}: corrupt record ({err.msg}); remove that line to resume") from None
    return objects


def _load_keyed(path: Path, kind):
    """Objects of ``kind`` by key. A duplicate key keeps its first object (episodes are deterministic, so
    duplicates agree)."""
    by_key = {}
    for obj in read_jsonl(path):
        item = kind.from_json(obj)
        by_key.setdefault(item.key, item)
    return by_key


def load_records(path: Path) -> dict[RecordKey, EpisodeRecord]:
    return _load_keyed(path, EpisodeRecord)


def load_traces(path: Path) -> dict[RecordKey, EpisodeTrace]:
    return _load_keyed(path, EpisodeTrace)
