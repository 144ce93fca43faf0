"""The residual actor's torch network (paper Sec. III-D): what PPO differentiates, and its way to deployment.

:class:`ResidualActor` is the LSTM over the latest W normalised actor observations o_t, a linear head to the
pre-tanh mean and a state-independent log σ; the deployed residual is its squashed mean, which
``swingrl.agents.residual.NumpyActor`` computes without torch from the same weights (:func:`numpy_actor`).
``swingrl.rl.policy`` adds the critic and the sampling; :func:`load_trained_policy` gives training (and the ONNX
export) the torch networks of a policy artifact.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from swingrl import spaces
from swingrl.agents.residual import ACTION_DIM, ACTOR_DIM, NumpyActor, PolicyConfig, action_affine, read_policy

_OBS_SCALE = torch.as_tensor(spaces.OBS_SCALE, dtype=torch.float32)


def normalise_actor(obs_si) -> torch.Tensor:
    """o_t (SI units, (..., 25), NumPy or torch) → the actor's normalised input (float32 tensor), the bits
    ``agents.residual.ObservationWindow`` gives."""
    obs = torch.as_tensor(np.asarray(obs_si) if not isinstance(obs_si, torch.Tensor) else obs_si,
                          dtype=torch.float32)
    if obs.shape[-1] != spaces.OBS_DIM:
        raise ValueError(f"actor observation must end in {spaces.OBS_DIM} entries, got shape {tuple(obs.shape)}")
    return obs / _OBS_SCALE.to(obs.device)


class ResidualActor(nn.Module):
    """LSTM over the window of normalised o_t → linear → pre-tanh mean (B, A); state-independent log σ (A,).

    A = 3 (the velocity residual), or 4 with the descent command; the action is ``center + bound · tanh(u)``, with
    bound (residual_bound, ½) and center (0, 0, 0, ½) for the 4th.

    Initialisation: the LSTM uniformly in ±1/√hidden (PyTorch's rule), the output layer orthogonal with gain
    0.01 and zero bias, so a_res ≈ 0 at the start and learning starts from the prior. ``generator`` makes the
    initialisation reproducible without the global RNG.
    """

    def __init__(self, cfg: PolicyConfig = PolicyConfig(), generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        self.lstm = nn.LSTM(ACTOR_DIM, cfg.hidden_size, batch_first=True)
        self.mean_head = nn.Linear(cfg.hidden_size, cfg.action_dim)
        self.log_std = nn.Parameter(torch.full((cfg.action_dim,), float(cfg.init_log_std)))
        bound, center = action_affine(cfg)
        self.register_buffer("bound", torch.tensor(bound, dtype=torch.float32))
        self.register_buffer("center", torch.tensor(center, dtype=torch.float32), persistent=False)
        k = 1.0 / math.sqrt(cfg.hidden_size)
        with torch.no_grad():
            for p in self.lstm.parameters():
                nn.init.uniform_(p, -k, k, generator=generator)
            nn.init.orthogonal_(self.mean_head.weight, gain=0.01, generator=generator)
            self.mean_head.bias.zero_()

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, W, 25) normalised → (pre-tanh mean (B, A), clamped log σ broadcast to (B, A))."""
        if window.dim() != 3 or window.shape[-1] != ACTOR_DIM:
            raise ValueError(f"actor input must be (B, W, {ACTOR_DIM}), got {tuple(window.shape)}")
        features, _ = self.lstm(window)
        mean = self.mean_head(features[:, -1])
        log_std = self.log_std.clamp(self.cfg.min_log_std, self.cfg.max_log_std).expand_as(mean)
        return mean, log_std

    @torch.no_grad()
    def deterministic(self, window: torch.Tensor) -> torch.Tensor:
        """The deployed residual a_res = bound · tanh(mean) (B, 3), m/s (and the descent command: (B, 4))."""
        mean, _ = self(window)
        return self.squash(mean)

    def squash(self, raw: torch.Tensor) -> torch.Tensor:
        """a = center + bound · tanh(u), per entry."""
        return squash(raw, self.bound) + self.center


def squash(raw: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """bound · tanh(u), per axis."""
    return bound * torch.tanh(raw)


DESCENT_COMMAND_INIT = 1.5  # pre-tanh bias of a widened actor's descent command: c = ½ (1 + tanh 1.5) ≈ 0.95
DESCENT_COMMAND_LOG_STD = -1.0  # its pre-tanh log σ at the start: c explores ≈ 0.87–0.98 (±1σ)


def with_descent_command(actor: ResidualActor, generator: torch.Generator | None = None) -> ResidualActor:
    """swingrl-descent's starting actor: ``actor``'s LSTM, velocity head and log σ, and a new descent-command
    output of zero weights, bias ``DESCENT_COMMAND_INIT`` and log σ ``DESCENT_COMMAND_LOG_STD`` (c ≈ 1: at the
    start it requests nearly every descent the envelope allows, and learning decides when to hold back). The
    velocity residual is ``actor``'s (to float rounding: a 4-row head sums in another order)."""
    if actor.cfg.descent_command:
        raise ValueError("this actor already has a descent command")
    wide = ResidualActor(PolicyConfig.from_dict({**actor.cfg.to_dict(), "descent_command": True}), generator)
    with torch.no_grad():
        wide.lstm.load_state_dict(actor.lstm.state_dict())
        wide.mean_head.weight.zero_()
        wide.mean_head.weight[:ACTION_DIM] = actor.mean_head.weight
        wide.mean_head.bias[:ACTION_DIM] = actor.mean_head.bias
        wide.mean_head.bias[ACTION_DIM] = DESCENT_COMMAND_INIT
        wide.log_std[:ACTION_DIM] = actor.log_std
        wide.log_std[ACTION_DIM] = DESCENT_COMMAND_LOG_STD
    return wide


def numpy_actor(actor: ResidualActor) -> NumpyActor:
    """The deployed actor (float64 NumPy) of a torch actor's current weights."""
    return NumpyActor(actor.cfg, {k: v.detach().cpu().double().numpy() for k, v in actor.state_dict().items()})


def load_trained_policy(directory: str | Path):
    """(actor, world model or None, artifact): a policy artifact's torch networks in eval mode (training starts
    from them; ``swingrl export`` traces them); damaged or foreign: ValueError."""
    from swingrl.rl.world_model_network import WorldModel

    def make_actor(cfg: PolicyConfig, weights: dict) -> ResidualActor:
        actor = ResidualActor(cfg)
        actor.load_state_dict(weights)
        return actor.eval()

    return read_policy(directory, make_actor, WorldModel.from_parts, tensors="torch")
