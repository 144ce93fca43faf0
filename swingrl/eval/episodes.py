"""The fixed paired episode sets: every method is judged on the same scenarios of a level.

An episode is a pure function of (level, index, seed) (``swingrl.sim.scenario``), so a set is just a range of
indices under a seed. The benchmark set is episodes 0 … 255 under ``BENCHMARK_SEED``; ``first`` moves the
window (any index is a valid episode), e.g. to get held-out episodes for tuning.
"""

from __future__ import annotations

from dataclasses import dataclass

from swingrl.levels import Level, get_level
from swingrl.sim.scenario import BENCHMARK_SEED, PAIRED_EPISODES


@dataclass(frozen=True)
class EpisodeSet:
    """Episodes ``first`` … ``first + count - 1`` of ``level`` under benchmark seed ``seed``."""

    level: Level
    count: int = PAIRED_EPISODES
    first: int = 0
    seed: int = BENCHMARK_SEED

    def __post_init__(self):
        if self.count < 1:
            raise ValueError(f"an episode set needs at least one episode, got count={self.count}")
        if self.first < 0:
            raise ValueError(f"episode indices start at 0, got first={self.first}")

    @property
    def indices(self) -> range:
        return range(self.first, self.first + self.count)


def paired_episodes(level: str | Level, count: int = PAIRED_EPISODES, first: int = 0,
                    seed: int = BENCHMARK_SEED) -> EpisodeSet:
    """The paired set of a level given by name ("L0" …) or as a Level; unknown names raise ValueError."""
    return EpisodeSet(get_level(level), int(count), int(first), int(seed))
