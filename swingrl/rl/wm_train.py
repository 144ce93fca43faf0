"""World-model training: the loss of eqs. (3)–(4), an online ``update`` API and `swingrl train-wm`.

Data are :class:`swingrl.wm_data.RecordedEpisode` (collected, saved and loaded by :mod:`swingrl.wm_data`):
exactly what the estimator sees (packets, capture steps, proprioception, context, commands) plus the privileged
true state for supervision. A training batch replays the estimator's recurrence:

* the *chain* runs every episode in capture-time order, feeding the received packets and bridging lost frames
  with the model's own predictions; it provides the recurrent state entering each anchor;
* *branches* start at sampled anchors (received frames) and unroll ``rollout_steps`` control steps open loop
  under the recorded commands, spanning several received-frame intervals. Each step h = 1 … H after the anchor
  is scored against the true state: Huber + λ·Gaussian NLL on fixed-scale-normalised errors (eq. 3), with the
  weight of age h from the floored tail profile w ∝ max{ρ, P(τ ≥ h)/P(τ ≥ 1)}, Σw = 1 over the batch (eq. 4).

Gradients flow through the chain into the recurrent state; the world model has its own optimiser, so the RL
trainer can call :meth:`WorldModelTrainer.update` on policy-induced episodes without touching the policy.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import torch.nn.functional as F
import tyro

from swingrl import spaces
from swingrl.agents.world_model import COMMAND_DIM, PREDICTED, Normalisation, WorldModelConfig
from swingrl.options import MaybeStr
from swingrl.rl.world_model_network import WorldModel, save_artifact
from swingrl.wm_data import (
    CollectConfig,
    RecordedEpisode,
    collect_episodes,
    dataset_collection,
    load_episodes,
    rng_stream,
    save_episodes,
)


def relative_survival(observation_ages: np.ndarray, max_age: int) -> np.ndarray:
    """S[h] = P(τ ≥ h) / P(τ ≥ 1) for h = 0 … max_age, from the empirical age distribution."""
    ages = np.asarray(observation_ages).ravel()
    at_least = np.array([np.mean(ages >= h) for h in range(max_age + 1)])
    if at_least[1] == 0.0:
        raise ValueError("no observation in the data is older than 0 steps; the tail profile is undefined "
                         "(train on a level with delay or loss, e.g. L3 or L4)")
    return at_least / at_least[1]


def tail_weights(ages: torch.Tensor, valid: torch.Tensor, survival: torch.Tensor, floor: float) -> torch.Tensor:
    """Eq. (4): w ∝ max{ρ, S(h)} over the valid scored entries, Σw = 1; ages beyond the profile get S = 0."""
    inside = ages < len(survival)
    profile = torch.where(inside, survival[torch.clamp(ages, max=len(survival) - 1)], torch.zeros_like(survival[0]))
    weights = torch.clamp(profile, min=floor) * valid
    return weights / weights.sum()


# ----------------------------------------------------------------------------------------------------- batches
@dataclass(frozen=True)
class SequenceBatch:
    """Padded episodes for the chain (B, T+1, ·) and open-loop branches (N, H, ·) from sampled anchors."""

    frames: torch.Tensor  # (B, T+1, 15) received packets at their capture step
    received: torch.Tensor  # (B, T+1) bool
    proprio: torch.Tensor  # (B, T+1, 5)
    context: torch.Tensor  # (B, T+1, 4)
    command: torch.Tensor  # (B, T+1, 3)
    branch_episode: torch.Tensor  # (N,) index into B
    branch_anchor: torch.Tensor  # (N,) anchor step (a received frame)
    branch_start: torch.Tensor  # (N, 15) the anchor packet
    branch_command: torch.Tensor  # (N, H, 3) commands issued at anchor + h − 1 …
    branch_prev_command: torch.Tensor  # (N, H, 3) … and one step earlier
    branch_context: torch.Tensor  # (N, H, 4)
    branch_next_proprio: torch.Tensor  # (N, H, 5) proprioception at anchor + h
    branch_target: torch.Tensor  # (N, H, 15) true state at anchor + h
    branch_valid: torch.Tensor  # (N, H) bool: anchor + h lies inside the episode


def make_batch(episodes: list[RecordedEpisode], rng: np.random.Generator, rollout_steps: int,
               anchors_per_episode: int) -> SequenceBatch:
    horizon = max(e.length for e in episodes) + 1
    b = len(episodes)
    frames = np.zeros((b, horizon, spaces.STATE_DIM))
    received = np.zeros((b, horizon), dtype=bool)
    proprio = np.zeros((b, horizon, spaces.PROPRIO_DIM))
    context = np.zeros((b, horizon, spaces.CONTEXT_DIM))
    command = np.zeros((b, horizon, COMMAND_DIM))
    target = np.zeros((b, horizon, spaces.STATE_DIM))
    valid = np.zeros((b, horizon), dtype=bool)
    branch_episode, branch_anchor = [], []
    for i, e in enumerate(episodes):
        n = e.length + 1
        frames[i, :n], received[i, :n] = e.measurements()
        proprio[i, :n], context[i, :n], command[i, :n], target[i, :n] = e.proprio, e.context, e.command, e.true_state
        valid[i, :n] = True
        candidates = np.flatnonzero(received[i, : n - 1])  # anchors with at least one step after them
        chosen = rng.choice(candidates, size=min(anchors_per_episode, len(candidates)), replace=False)
        branch_episode += [i] * len(chosen)
        branch_anchor += list(np.sort(chosen))
    episode_idx, anchor = np.array(branch_episode), np.array(branch_anchor)
    steps = anchor[:, None] + np.arange(1, rollout_steps + 1)  # anchor + h
    inside = steps < horizon
    at = np.minimum(steps, horizon - 1)
    prev_command = np.concatenate([np.zeros((b, 1, COMMAND_DIM)), command[:, :-1]], axis=1)
    t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
    return SequenceBatch(
        frames=t(frames), received=torch.as_tensor(received), proprio=t(proprio), context=t(context),
        command=t(command),
        branch_episode=torch.as_tensor(episode_idx), branch_anchor=torch.as_tensor(anchor),
        branch_start=t(frames[episode_idx, anchor]),
        branch_command=t(command[episode_idx[:, None], at - 1]),
        branch_prev_command=t(prev_command[episode_idx[:, None], at - 1]),
        branch_context=t(context[episode_idx[:, None], at - 1]),
        branch_next_proprio=t(proprio[episode_idx[:, None], at]),
        branch_target=t(target[episode_idx[:, None], at]),
        branch_valid=torch.as_tensor(inside & valid[episode_idx[:, None], at]),
    )


# -------------------------------------------------------------------------------------------------------- loss
@dataclass(frozen=True)
class UpdateConfig:
    nll_weight: float = 0.25  # λ (paper Sec. IV-B)
    tail_floor: float = 0.15  # ρ (paper Sec. IV-B)
    huber_delta: float = 1.0  # in normalised units
    rollout_steps: int = 12  # H: open-loop steps per branch (several received-frame intervals)
    anchors_per_episode: int = 16
    learning_rate: float = 2e-3
    grad_clip: float = 1.0
    chain_gradient: bool = True
    """Backpropagate through the filtering chain that carries the LSTM state from the episode start to each
    anchor. Off: the chain runs without gradient (truncated BPTT over the H open-loop steps), which makes an
    update several times cheaper; the online stage-2 updates use that."""


def chain_recurrent_states(model: WorldModel, batch: SequenceBatch, last_step: int):
    """Recurrent states entering steps 0 … last_step (each (last_step + 1, B, hidden)), in capture order."""
    recurrent = model.initial_recurrent_state(batch.frames.shape[0])
    hs, cs = [recurrent[0]], [recurrent[1]]
    state = batch.frames[:, 0]
    steps = torch.zeros(batch.frames.shape[0], dtype=torch.long)
    zero = torch.zeros_like(batch.command[:, 0])
    for k in range(last_step):
        prev_command = batch.command[:, k - 1] if k > 0 else zero
        predicted, _, recurrent = model(state, batch.command[:, k], prev_command, batch.context[:, k], steps,
                                        batch.proprio[:, k + 1], recurrent)
        arrived = batch.received[:, k + 1]
        state = torch.where(arrived[:, None], batch.frames[:, k + 1], predicted)
        steps = torch.where(arrived, 0, steps + 1)
        hs.append(recurrent[0])
        cs.append(recurrent[1])
    return torch.stack(hs), torch.stack(cs)


def branch_rollout(model: WorldModel, batch: SequenceBatch, chain_gradient: bool = True):
    """Open-loop predictions (N, H, 15) and log σ (N, H, 10) from each anchor."""
    with torch.set_grad_enabled(torch.is_grad_enabled() and chain_gradient):
        hs, cs = chain_recurrent_states(model, batch, int(batch.branch_anchor.max()))
    recurrent = (hs[batch.branch_anchor, batch.branch_episode], cs[batch.branch_anchor, batch.branch_episode])
    state = batch.branch_start
    predictions, log_sigmas = [], []
    for h in range(batch.branch_command.shape[1]):
        steps = torch.full((state.shape[0],), h, dtype=torch.long)
        state, log_sigma, recurrent = model(state, batch.branch_command[:, h], batch.branch_prev_command[:, h],
                                            batch.branch_context[:, h], steps, batch.branch_next_proprio[:, h],
                                            recurrent)
        predictions.append(state)
        log_sigmas.append(log_sigma)
    return torch.stack(predictions, dim=1), torch.stack(log_sigmas, dim=1)


def normalised_error(model: WorldModel, prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """ε on the predicted (camera) entries, in units of ``STATE_SCALE``."""
    return (prediction - target)[..., PREDICTED] / model.state_scale[PREDICTED]


def world_model_loss(model: WorldModel, batch: SequenceBatch, cfg: UpdateConfig, survival: torch.Tensor):
    """Eq. (3) with eq. (4) weights; returns (loss, per-age RMSE of the normalised error, loss terms)."""
    prediction, log_sigma = branch_rollout(model, batch, cfg.chain_gradient)
    error = normalised_error(model, prediction, batch.branch_target)
    huber = F.huber_loss(error, torch.zeros_like(error), delta=cfg.huber_delta, reduction="none").mean(-1)
    nll = (0.5 * (error * torch.exp(-log_sigma)) ** 2 + log_sigma).mean(-1)
    ages = torch.arange(1, error.shape[1] + 1).expand(error.shape[0], -1)
    weights = tail_weights(ages, batch.branch_valid.float(), survival, cfg.tail_floor)
    loss = torch.sum(weights * (huber + cfg.nll_weight * nll))
    valid = batch.branch_valid.float()
    per_age = torch.sqrt((error.pow(2).mean(-1) * valid).sum(0) / valid.sum(0).clamp(min=1.0))
    terms = {"huber": float(torch.sum(weights * huber.detach())), "nll": float(torch.sum(weights * nll.detach()))}
    return loss, per_age.detach(), terms


class WorldModelTrainer:
    """The world model's own optimiser and the loss; ``update(batch)`` is one gradient step."""

    def __init__(self, model: WorldModel, cfg: UpdateConfig, survival: np.ndarray, total_steps: int | None = None):
        self.model, self.cfg = model, cfg
        self.survival = torch.as_tensor(survival, dtype=torch.float32)
        self.optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
        self.scheduler = None  # online training keeps a constant rate; offline training anneals over its steps
        if total_steps:
            self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, total_steps,
                                                                        eta_min=0.05 * cfg.learning_rate)

    def update(self, batch: SequenceBatch) -> dict[str, float]:
        self.model.train()
        loss, per_age, terms = world_model_loss(self.model, batch, self.cfg, self.survival)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        if self.scheduler is not None:
            self.scheduler.step()
        self.model.weights_version += 1
        return {"loss": float(loss.detach()), **terms, "grad_norm": float(grad_norm), "rmse_age1": float(per_age[0]),
                "learning_rate": self.optimizer.param_groups[0]["lr"]}

    @torch.no_grad()
    def evaluate(self, batch: SequenceBatch) -> tuple[float, np.ndarray]:
        """(loss, per-age RMSE of the normalised error for h = 1 … H) without a gradient step."""
        self.model.eval()
        loss, per_age, _ = world_model_loss(self.model, batch, self.cfg, self.survival)
        return float(loss), per_age.numpy()


# ---------------------------------------------------------------------------------------------- CLI: train-wm
@dataclass(frozen=True)
class TrainWMConfig:
    """Collect prior rollouts on L3/L4 channels and train the age-aware world model."""

    out: str = "runs/wm"  # artifact directory
    seed: int = 0
    collect: Annotated[CollectConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=CollectConfig)
    dataset: MaybeStr = None  # .npz of recorded episodes: loaded if it exists, else written after collecting
    model: WorldModelConfig = field(default_factory=WorldModelConfig)
    update: UpdateConfig = field(default_factory=UpdateConfig)
    steps: int = 1500  # gradient steps
    batch_episodes: int = 16
    validation_fraction: float = 0.1
    eval_every: int = 100  # steps
    max_minutes: float = 10.0  # wall-clock budget for the gradient steps; stops early when reached
    threads: int = 1  # torch CPU threads
    tensorboard_dir: str = "runs/tensorboard/wm"  # TensorBoard scalars (kept out of the shipped artifact)


def load_or_collect(cfg: TrainWMConfig, progress) -> list[RecordedEpisode]:
    """The cached dataset if ``cfg.dataset`` exists and was collected with these settings (collection is
    deterministic), else fresh rollouts; a cache of other settings is a ValueError, never silently reused."""
    collection = json.loads(json.dumps({"collect": asdict(cfg.collect), "seed": cfg.seed}, sort_keys=True, default=str))
    if cfg.dataset is not None and Path(cfg.dataset).exists():
        saved = dataset_collection(cfg.dataset)
        if saved is not None and saved != collection:
            raise ValueError(f"--dataset {cfg.dataset} was collected with {saved}, not with this run's {collection}; "
                             "delete it or give another --dataset")
        return load_episodes(cfg.dataset)
    episodes = collect_episodes(cfg.collect, cfg.seed, progress)
    if cfg.dataset is not None:
        save_episodes(cfg.dataset, episodes, collection)
    return episodes


def split(episodes: list[RecordedEpisode], validation_fraction: float, rng: np.random.Generator):
    """(training, validation) episodes, shuffled; at least one of each."""
    order = rng.permutation(len(episodes))
    n_val = max(1, int(round(validation_fraction * len(episodes))))
    if len(episodes) - n_val < 1:
        raise ValueError(f"{len(episodes)} episodes leave none for training after {n_val} for validation")
    return [episodes[i] for i in order[n_val:]], [episodes[i] for i in order[:n_val]]


def train(cfg: TrainWMConfig) -> Path:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from torch.utils.tensorboard import SummaryWriter

    if cfg.steps < 1 or cfg.batch_episodes < 1:
        raise ValueError(f"steps and batch_episodes must be >= 1, got {cfg.steps} and {cfg.batch_episodes}")
    torch.set_num_threads(cfg.threads)
    rng = rng_stream(cfg.seed, "train")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.fields[status]}"))
    with Progress(*columns[:4]) as progress:
        episodes = load_or_collect(cfg, progress)
    collect_seconds = time.time() - started
    training, validation = split(episodes, cfg.validation_fraction, rng)
    survival = relative_survival(np.concatenate([e.observation_age for e in training]), cfg.update.rollout_steps)
    val_batch = make_batch(validation, rng_stream(cfg.seed, "validation"), cfg.update.rollout_steps,
                           cfg.update.anchors_per_episode)

    with torch.random.fork_rng():  # seeded initialisation without touching the caller's global torch RNG
        torch.manual_seed(cfg.seed)
        model = WorldModel(cfg.model, Normalisation())
    trainer = WorldModelTrainer(model, cfg.update, survival, total_steps=cfg.steps)
    writer = SummaryWriter(cfg.tensorboard_dir)
    best = (float("inf"), copy.deepcopy(model.state_dict()), 0)
    train_started, step = time.time(), 0
    with Progress(*columns) as progress:
        task = progress.add_task("train-wm", total=cfg.steps, status="")
        for step in range(1, cfg.steps + 1):
            chosen = rng.choice(len(training), size=min(cfg.batch_episodes, len(training)), replace=False)
            batch = make_batch([training[i] for i in chosen], rng, cfg.update.rollout_steps,
                               cfg.update.anchors_per_episode)
            stats = trainer.update(batch)
            for name, value in stats.items():
                writer.add_scalar(f"train/{name}", value, step)
            if step % cfg.eval_every == 0 or step == cfg.steps:
                val_loss, per_age = trainer.evaluate(val_batch)
                writer.add_scalar("val/loss", val_loss, step)
                for h, rmse in enumerate(per_age, start=1):
                    writer.add_scalar(f"val/rmse_age{h}", float(rmse), step)
                if val_loss < best[0]:
                    best = (val_loss, copy.deepcopy(model.state_dict()), step)
                progress.update(task, status=f"loss {stats['loss']:.4f} val {val_loss:.4f}")
            progress.advance(task)
            if time.time() - train_started > 60.0 * cfg.max_minutes:
                break
    writer.close()
    model.load_state_dict(best[1])
    val_loss, per_age = trainer.evaluate(val_batch)
    metadata = {  # swingrl.artifacts adds the command, git commit, versions and creation time
        "seed": cfg.seed, "steps": step, "best_step": best[2],
        "wall_time_s": round(time.time() - started, 1), "collect_time_s": round(collect_seconds, 1),
        "train_episodes": len(training), "validation_episodes": len(validation),
        "train_control_steps": int(sum(e.length for e in training)),
        "validation_loss": val_loss, "validation_rmse_by_age": [round(float(x), 5) for x in per_age],
    }
    training_config = {**asdict(cfg), "relative_survival": [round(float(x), 6) for x in survival]}
    save_artifact(out, model, training_config, metadata)
    print(json.dumps({k: metadata[k] for k in ("steps", "best_step", "wall_time_s", "validation_loss",
                                               "validation_rmse_by_age")}))
    return out


def main(cfg: TrainWMConfig) -> int:
    path = train(cfg)
    print(f"world model written to {path}")
    return 0
