"""Which episodes are for what: every named episode-index range, and the fixed paired sets of the benchmark.

An episode is a pure function of (level, index, seed) (``swingrl.sim.scenario``), so "the episodes used for X"
is a range of indices. Every consumer takes its indices from one of the disjoint ranges below, so training,
tuning and validation never see a benchmark episode and no two uses share one (``tests/test_episodes.py``):

=============== ================================ =====================================================
range           indices                          used for
=============== ================================ =====================================================
``BENCHMARK``   0 … 255                          the paired evaluation set (``swingrl eval``)
``TUNING``      10 000 … 99 999                  tuning gains and weights by hand (10 000–10 031 so far), the rig's
                                                 fault trials (10 040), the camera model's validation
                                                 frames (``CAMERA_FRAMES``: 10 100 … 10 199)
``VALIDATION``  100 000 … 999 999                periodic validation while training (RL)
``WM_TRAINING`` 2 000 000 … 2 999 999            world-model training rollouts (``swingrl train-wm``)
``RL_TRAINING`` 2³¹ … 2³² − 1                    episodes drawn by the RL trainer's vector envs
``FRESH``       2³² … 2³² + 2³¹ − 1              episodes drawn by an env reset without an index
=============== ================================ =====================================================

The benchmark set is episodes 0 … 255 under ``BENCHMARK_SEED``; an :class:`EpisodeSet` may move its window
(``first``), e.g. to evaluate on tuning episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swingrl.levels import Level, get_level

BENCHMARK_SEED = 0  # the seed of the paired benchmark episodes
PAIRED_EPISODES = 256  # episodes 0 … 255 of each level are the fixed paired set (BENCHMARK)


@dataclass(frozen=True)
class EpisodeRange:
    """Episode indices ``start`` … ``stop - 1`` reserved for one use."""

    name: str
    start: int
    stop: int

    def __post_init__(self):
        if not 0 <= self.start < self.stop:
            raise ValueError(f"episode range {self.name}: need 0 <= start < stop, got {self.start}, {self.stop}")

    def __len__(self) -> int:
        return self.stop - self.start

    def __contains__(self, episode: int) -> bool:
        return self.start <= episode < self.stop

    def indices(self, count: int | None = None) -> range:
        """The first ``count`` indices of the range (all of them by default)."""
        count = len(self) if count is None else int(count)
        if not 0 <= count <= len(self):
            raise ValueError(f"episode range {self.name} holds {len(self)} episodes, asked for {count}")
        return range(self.start, self.start + count)

    def draw(self, rng: np.random.Generator, size: int | None = None):
        """Uniformly drawn indices of the range (one int, or an int64 array of ``size``)."""
        offsets = rng.integers(len(self), size=size)
        return self.start + offsets


BENCHMARK = EpisodeRange("benchmark", 0, PAIRED_EPISODES)
TUNING = EpisodeRange("tuning", 10_000, 100_000)
VALIDATION = EpisodeRange("validation", 100_000, 1_000_000)
WM_TRAINING = EpisodeRange("world-model training", 2_000_000, 3_000_000)
RL_TRAINING = EpisodeRange("RL training", 2**31, 2**32)
FRESH = EpisodeRange("fresh", 2**32, 2**32 + 2**31)
RANGES = (BENCHMARK, TUNING, VALIDATION, WM_TRAINING, RL_TRAINING, FRESH)
CAMERA_FRAMES = EpisodeRange("camera validation frames", 10_100, 10_200)  # within TUNING: swingrl cameras validate


def range_of(episode: int) -> EpisodeRange | None:
    """The named range an episode index belongs to, or None."""
    return next((r for r in RANGES if episode in r), None)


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


def paired_episodes(level: str | Level, count: int = PAIRED_EPISODES, first: int = BENCHMARK.start,
                    seed: int = BENCHMARK_SEED) -> EpisodeSet:
    """The paired set of a level given by name ("L0" …) or as a Level; unknown names raise ValueError."""
    return EpisodeSet(get_level(level), int(count), int(first), int(seed))
