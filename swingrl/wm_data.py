"""World-model data: what the estimator saw in an episode, recorded one way for every consumer, and the offline
collection behind `swingrl train-wm` (prior rollouts with random excitation on channel levels).

A :class:`RecordedEpisode` holds steps 0 … T: the newest received packet and its capture step, proprioception
and ξ at each step, the command the env executed at each step (clipped to its limits, as ``info["command"]``
reports it; zero at the last step) and the privileged true state for supervision. :class:`EpisodeRecorder` is the
one place that builds it, step by step: :func:`recorded_episode` (a played ``rollout.EpisodeLog``) and the RL trainer's
online world-model data (N simulations, one recorder each) both feed it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from swingrl import spaces
from swingrl.agents.base import Agent, ResidualAction
from swingrl.agents.methods import make_agent
from swingrl.agents.world_model import COMMAND_DIM
from swingrl.episodes import WM_TRAINING
from swingrl.levels import get_level
from swingrl.rollout import EpisodeLog, play
from swingrl.sim.env import HoistEnv


@dataclass(frozen=True)
class RecordedEpisode:
    """One rollout, steps 0 … T, as the world model trains on it: what the estimator saw, the commands executed
    and the true state."""

    packet: np.ndarray  # (T+1, 15) newest received packet at each step
    capture_step: np.ndarray  # (T+1,) capture step of that packet
    proprio: np.ndarray  # (T+1, 5)
    context: np.ndarray  # (T+1, 4) ξ at each step
    command: np.ndarray  # (T+1, 3) command issued at each step, clipped to the limits (zero at the last step)
    true_state: np.ndarray  # (T+1, 15) privileged, for supervision and metrics only

    @property
    def length(self) -> int:
        """T: the number of control steps taken."""
        return len(self.packet) - 1

    @property
    def observation_age(self) -> np.ndarray:
        return np.arange(self.length + 1) - self.capture_step

    def measurements(self) -> tuple[np.ndarray, np.ndarray]:
        """(frames (T+1, 15), received (T+1,)): the packet of every capture step that arrived in the episode."""
        frames = np.zeros_like(self.packet)
        received = np.zeros(self.length + 1, dtype=bool)
        frames[self.capture_step] = self.packet
        received[self.capture_step] = True
        return frames, received

    def observation(self, step: int) -> spaces.Observation:
        """The HoistEnv observation of ``step`` (for replaying estimators)."""
        return {"proprio": self.proprio[step], "packet": self.packet[step],
                "observation_age": np.array([float(step - self.capture_step[step])]),
                "capture_step": np.array([float(self.capture_step[step])]), "context": self.context[step]}


@dataclass
class EpisodeRecorder:
    """Builds one :class:`RecordedEpisode`: ``observe`` the reset observation, then per step the executed
    ``command`` and the next observation, then ``finish``. Observations are the single env's (or one row of the
    vector env's, see :func:`observation_row`); each is copied, so the caller may reuse its arrays."""

    columns: dict[str, list] = field(default_factory=lambda: {k: [] for k in RecordedEpisode.__dataclass_fields__})

    def observe(self, obs: spaces.Observation, true_state: np.ndarray) -> None:
        c = self.columns
        c["packet"].append(np.array(obs["packet"], dtype=float))
        c["capture_step"].append(int(obs["capture_step"][0]))
        c["proprio"].append(np.array(obs["proprio"], dtype=float))
        c["context"].append(np.array(obs["context"], dtype=float))
        c["true_state"].append(np.array(true_state, dtype=float))

    def command(self, executed: np.ndarray) -> None:
        """The command the env executed this step (``info["command"]``: already clipped to its limits)."""
        self.columns["command"].append(np.array(executed, dtype=float))

    def state_dict(self) -> dict:
        """The columns so far, each as one array (rows stacked), for a trainer's checkpoint."""
        return {k: np.array(v) for k, v in self.columns.items()}

    def load_state_dict(self, state: dict) -> None:
        self.columns = {k: [int(x) for x in state[k]] if k == "capture_step" else list(np.asarray(state[k]))
                        for k in RecordedEpisode.__dataclass_fields__}

    def finish(self) -> RecordedEpisode:
        self.command(np.zeros(COMMAND_DIM))  # no command follows the final observation
        c = self.columns
        if not len(c["packet"]) == len(c["command"]) >= 1:
            raise ValueError(f"an episode record needs one command per observation, got {len(c['packet'])} "
                             f"observations and {len(c['command'])} commands")
        return RecordedEpisode(**{k: np.asarray(v) for k, v in c.items()})


def recorded_episode(log: EpisodeLog) -> RecordedEpisode:
    """The world-model view of a played episode (``swingrl.rollout.play``), through the one recorder."""
    recorder = EpisodeRecorder()
    recorder.observe(log.observations[0], log.infos[0]["state"])
    for obs, info in zip(log.observations[1:], log.infos[1:]):
        recorder.command(info["command"])
        recorder.observe(obs, info["state"])
    return recorder.finish()


def observation_row(batch: dict, i: int) -> dict:
    """Simulation ``i`` of a vector env's batched observation (``swingrl.sim.vector.HoistVectorEnv``)."""
    return {k: v[i] for k, v in batch.items()}


# Independent random streams of one training seed: np.random.default_rng([seed, RNG_STREAMS[name]]).
# "rl_trainer" is swingrl train's: the seeds of its fresh episode sets and its online world-model batches;
# "rl_worker" its collector workers' (``rl.process_collector``: [seed, 8, worker index]).
RNG_STREAMS = {"collect": 1, "train": 2, "validation": 3, "rl_trainer": 7, "rl_worker": 8}


def rng_stream(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, RNG_STREAMS[name]])


class RandomExcitation:
    """Exploration as a residual: an Ornstein–Uhlenbeck velocity added to the prior's target before its gate.

    Added before G (like the RL residual), so trajectories stay policy-like; the amplitude is drawn per episode
    in [0, max] so the data mix calm and strongly excited episodes.
    """

    def __init__(self, rng: np.random.Generator, max_amplitude: np.ndarray, time_constant: float, control_dt: float):
        self.rng, self.max_amplitude = rng, np.asarray(max_amplitude, dtype=float)
        self.decay = float(np.exp(-control_dt / time_constant))
        self.amplitude = np.zeros(COMMAND_DIM)
        self.value = np.zeros(COMMAND_DIM)

    def reset(self) -> None:
        self.amplitude = self.max_amplitude * self.rng.random()
        self.value = self.amplitude * self.rng.standard_normal(COMMAND_DIM)

    def act(self, observation: np.ndarray) -> ResidualAction:
        innovation = np.sqrt(1.0 - self.decay**2) * self.amplitude * self.rng.standard_normal(COMMAND_DIM)
        self.value = self.decay * self.value + innovation
        return ResidualAction(self.value)


@dataclass(frozen=True)
class CollectConfig:
    """Which rollouts to record: episodes `first_episode` … of each level, the prior with random excitation."""

    levels: Annotated[tuple[str, ...], tyro.conf.arg(aliases=("--level",))] = ("L3", "L4")  # L3/L4: real channels
    episodes: int = 120  # per level
    excitation: tuple[float, float, float] = (0.10, 0.10, 0.02)  # m/s, max OU amplitude per axis
    excitation_time: float = 1.0  # s, OU time constant
    first_episode: int = WM_TRAINING.start  # swingrl.episodes.WM_TRAINING


def collect_episodes(cfg: CollectConfig, seed: int, progress=None) -> list[RecordedEpisode]:
    """Roll the ``prior`` method (hold-last + anti-swing prior) with random excitation on each level."""
    rng = rng_stream(seed, "collect")
    episodes = []
    for level in cfg.levels:
        env = HoistEnv(get_level(level))
        excitation = RandomExcitation(rng, np.array(cfg.excitation), cfg.excitation_time, env.config.control_dt)
        prior = make_agent("prior", level, env_config=env.config)
        agent = Agent(prior.estimator, prior.controller, residual=excitation)
        task = progress.add_task(f"collect {level}", total=cfg.episodes) if progress is not None else None
        for i in range(cfg.episodes):
            episodes.append(recorded_episode(play(env, agent, cfg.first_episode + i, seed)))
            if progress is not None:
                progress.advance(task)
        env.close()
    return episodes


def save_episodes(path: str | Path, episodes: list[RecordedEpisode], collection: dict | None = None) -> None:
    """All episodes in one .npz: each field concatenated over episodes, plus their lengths, and ``collection``
    (what produced them, as JSON) when given."""
    fields = {k: np.concatenate([getattr(e, k) for e in episodes]) for k in RecordedEpisode.__dataclass_fields__}
    if collection is not None:
        fields["collection"] = np.array(json.dumps(collection, sort_keys=True, default=str))
    np.savez_compressed(path, lengths=np.array([e.length for e in episodes]), **fields)


def dataset_collection(path: str | Path) -> dict | None:
    """The ``collection`` a dataset was saved with (None for one saved without it)."""
    with np.load(path) as data:
        return json.loads(str(data["collection"])) if "collection" in data.files else None


def load_episodes(path: str | Path) -> list[RecordedEpisode]:
    with np.load(path) as data:
        missing = {"lengths", *RecordedEpisode.__dataclass_fields__} - set(data.files)
        if missing:
            raise ValueError(f"{path} is not a world-model dataset (missing {', '.join(sorted(missing))})")
        bounds = np.concatenate([[0], np.cumsum(data["lengths"] + 1)])
        arrays = {k: data[k] for k in RecordedEpisode.__dataclass_fields__}
    return [RecordedEpisode(**{k: v[a:b] for k, v in arrays.items()}) for a, b in zip(bounds[:-1], bounds[1:])]
