"""The world model trained online, beside the policy, on the policy's own episodes (stage 2 and after).

Every simulation's episode is recorded as the world-model data of ``swingrl.wm_data`` (what the agent saw, the
true state, the command the env executed); a finished episode joins a replay of the latest ones, and after every
PPO update the model takes gradient steps on batches drawn from it. The estimators of the trainer's agents run a
NumPy snapshot of the current weights, taken at each episode start (``WorldModel.numpy_snapshot``).

The batches draw from the trainer's data stream (``data_rng``), shared with the training episodes' seeds: the
draws come in the same order in a straight run and in a resumed one, so a run stays a pure function of its config
and seed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from swingrl.rl.wm_train import UpdateConfig, WorldModelTrainer, make_batch, relative_survival
from swingrl.rl.world_model_network import WorldModel
from swingrl.wm_data import EpisodeRecorder, RecordedEpisode


@dataclass(frozen=True)
class OnlineWorldModelConfig:
    """Stage 2's online world-model training on the policy's own episodes."""

    init: str = "shipped"  # "shipped" (checkpoints/wm_l4, trained offline on prior rollouts), "none", or a path
    updates_per_iteration: int = 2  # world-model gradient steps after every PPO update
    batch_episodes: int = 16
    replay_episodes: int = 64  # the most recent finished episodes it samples from
    update: UpdateConfig = field(default_factory=lambda: UpdateConfig(learning_rate=5e-4, chain_gradient=False))


class OnlineWorldModel:
    """The model, its optimiser, the replay of finished episodes and the recording of the running ones."""

    def __init__(self, model: WorldModel, cfg: OnlineWorldModelConfig, num_envs: int, data_rng: np.random.Generator):
        self.model, self.cfg, self.data_rng = model, cfg, data_rng
        self.trainer = WorldModelTrainer(model, cfg.update, survival=np.ones(cfg.update.rollout_steps + 1))
        self.replay: deque[RecordedEpisode] = deque(maxlen=cfg.replay_episodes)
        self.recording = [EpisodeRecorder() for _ in range(num_envs)]

    # ----------------------------------------------------------------------------------------------- recording
    def restart(self) -> None:
        """Fresh recordings everywhere (new episodes after a stage change)."""
        self.recording = [EpisodeRecorder() for _ in self.recording]

    def observe(self, i: int, obs: dict, true_state: np.ndarray) -> None:
        """Simulation ``i``'s observation (its own, not a batch's) and true state at its current step."""
        self.recording[i].observe(obs, true_state)

    def command(self, i: int, executed: np.ndarray) -> None:
        """The command the env executed (clipped) in simulation ``i``'s last step."""
        self.recording[i].command(executed)

    def finish_episode(self, i: int, final_obs: dict, final_state: np.ndarray) -> RecordedEpisode:
        """Simulation ``i``'s episode, ended: its recording, for the replay (``rl.collector.record_episode_end``)."""
        self.observe(i, final_obs, final_state)
        episode = self.recording[i].finish()
        self.recording[i] = EpisodeRecorder()
        return episode

    # ----------------------------------------------------------------------------------------------- update
    def update(self) -> dict[str, float]:
        """``updates_per_iteration`` gradient steps on batches of the replay (none until it holds a batch)."""
        cfg = self.cfg
        if len(self.replay) < cfg.batch_episodes:
            return {}
        episodes = list(self.replay)
        horizon = cfg.update.rollout_steps
        try:
            survival = relative_survival(np.concatenate([e.observation_age for e in episodes]), horizon)
        except ValueError:  # no stale frame yet (the delay and loss ramps have not started): a flat profile
            survival = np.ones(horizon + 1)
        self.trainer.survival = torch.as_tensor(survival, dtype=torch.float32)
        stats = {}
        for _ in range(cfg.updates_per_iteration):
            chosen = self.data_rng.choice(len(episodes), size=cfg.batch_episodes, replace=False)
            batch = make_batch([episodes[k] for k in chosen], self.data_rng, horizon, cfg.update.anchors_per_episode)
            stats = self.trainer.update(batch)
        return stats

    # ----------------------------------------------------------------------------------------------- checkpoint
    def tensors(self) -> dict:
        return {"world_model": self.model.state_dict(), "world_model_optimizer": self.trainer.optimizer.state_dict()}

    def state_dict(self) -> dict:
        return {"wm_weights_version": self.model.weights_version,
                "recording": [r.state_dict() for r in self.recording],
                "replay": [{k: getattr(e, k) for k in RecordedEpisode.__dataclass_fields__} for e in self.replay]}

    def load(self, tensors: dict, state: dict) -> None:
        self.model.load_state_dict(tensors["world_model"])
        self.trainer.optimizer.load_state_dict(tensors["world_model_optimizer"])
        self.model.weights_version = int(state["wm_weights_version"])
        for recorder, saved in zip(self.recording, state["recording"], strict=True):
            recorder.load_state_dict(saved)
        self.replay = deque((RecordedEpisode(**e) for e in state["replay"]), maxlen=self.cfg.replay_episodes)
