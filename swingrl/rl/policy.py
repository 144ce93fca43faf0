"""What training adds to the deployed actor (:mod:`swingrl.agents.residual`): the critic, its observation group,
and the scaled tanh-squashed Gaussian's sampling, log-probability and entropy (paper Sec. III-D).

Observation groups (rsl_rl ``obs_groups`` style):

* **actor** — the latest ``PolicyConfig.window`` normalised o_t, declared with the actor in
  :mod:`swingrl.agents.residual` (what a deployment needs lives there).
* **critic** — ``CRITIC_DIM`` = 25 + 15 + 1 + 1 entries (:func:`critic_observation`), named by the ``CRITIC_*``
  slices: the latest normalised o_t, the privileged true task state / ``spaces.STATE_SCALE``, the observation
  age / ``AGE_SCALE`` and a zero-age indicator. In stage 1 (symmetric critic) the privileged part is
  zero-filled; in stage 2 (asymmetric critic) it is filled. The input layout never changes, so the stage-1
  critic network is the stage-2 critic network: no re-initialisation, no second network and no checkpoint
  surgery at the stage switch. While the privileged inputs are zero their first-layer weights get exactly zero
  gradient and the value depends only on o_t (a symmetric critic); from stage 2 on they start to matter.

The policy is a Gaussian over a pre-tanh ``raw`` action u with a state-independent log σ; the residual is
a_res = bound · tanh(u). Rollouts store u (not a_res) and its log-probability (brax ``tanh_normal`` style), and
deployment uses bound · tanh(mean) (:meth:`~swingrl.rl.actor.ResidualActor.deterministic`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from swingrl import spaces
from swingrl.agents.residual import OBS_SCALE_F32, PolicyConfig

# --- the critic's observation group ---------------------------------------------------------------------
AGE_SCALE = 10.0  # control steps; divides the observation age in the critic group
CRITIC_LATEST_OBS = slice(0, spaces.OBS_DIM)  # latest o_t / OBS_SCALE
CRITIC_TRUE_STATE = slice(spaces.OBS_DIM, spaces.OBS_DIM + spaces.STATE_DIM)  # s_t / STATE_SCALE (privileged)
CRITIC_AGE = slice(CRITIC_TRUE_STATE.stop, CRITIC_TRUE_STATE.stop + 1)  # age / AGE_SCALE (privileged)
CRITIC_FRESH = slice(CRITIC_AGE.stop, CRITIC_AGE.stop + 1)  # 1 if age == 0 (privileged)
CRITIC_PRIVILEGED = slice(CRITIC_TRUE_STATE.start, CRITIC_FRESH.stop)
CRITIC_DIM = CRITIC_FRESH.stop  # 42

_STATE_SCALE_F32 = np.asarray(spaces.STATE_SCALE, dtype=np.float32)


def critic_observation(actor_obs_si, true_state, observation_age, asymmetric: bool) -> torch.Tensor:
    """The critic group (B, CRITIC_DIM) from the latest o_t (B, 25), true s_t (B, 15) and age (B,), SI units.

    ``observation_age`` is the number of control steps since the state behind ŝ_t was captured (0 = fresh).
    With ``asymmetric=False`` (stage 1) the privileged part is zero-filled, whatever is passed for it.
    Built in NumPy float32 (the rollout builds one per step; a dozen small torch ops cost ten times as much):
    each entry is rounded to float32 and then divided by its float32 scale, as :func:`normalise_actor` does in
    torch, and IEEE division gives the same bits in either library.
    """
    obs = np.asarray(actor_obs_si, dtype=np.float32)
    if obs.shape[-1] != spaces.OBS_DIM:
        raise ValueError(f"actor observation must end in {spaces.OBS_DIM} entries, got shape {obs.shape}")
    out = np.zeros((*obs.shape[:-1], CRITIC_DIM), dtype=np.float32)
    out[..., CRITIC_LATEST_OBS] = obs / OBS_SCALE_F32
    if asymmetric:
        age = np.asarray(observation_age, dtype=np.float32)
        if age.shape != obs.shape[:-1]:
            raise ValueError(f"observation age must have shape {tuple(obs.shape[:-1])}, got {tuple(age.shape)}")
        state = np.asarray(true_state, dtype=np.float32)
        if state.shape[-1] != spaces.STATE_DIM:
            raise ValueError(f"task state must end in {spaces.STATE_DIM} entries, got shape {state.shape}")
        out[..., CRITIC_TRUE_STATE] = state / _STATE_SCALE_F32
        out[..., CRITIC_AGE.start] = age / np.float32(AGE_SCALE)
        out[..., CRITIC_FRESH.start] = age == 0
    return torch.from_numpy(out)


# --- networks --------------------------------------------------------------------------------------------
class Critic(nn.Module):
    """MLP (tanh) over the critic group (B, CRITIC_DIM) → value (B,); CleanRL's orthogonal initialisation."""

    def __init__(self, cfg: PolicyConfig = PolicyConfig(), generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = []
        width = CRITIC_DIM
        for hidden in cfg.critic_hidden:
            layers += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for i, layer in enumerate(linears):
                nn.init.orthogonal_(layer.weight, gain=1.0 if i == len(linears) - 1 else math.sqrt(2.0),
                                    generator=generator)
                layer.bias.zero_()

    def forward(self, critic_obs: torch.Tensor) -> torch.Tensor:
        if critic_obs.shape[-1] != CRITIC_DIM:
            raise ValueError(f"critic input must end in {CRITIC_DIM} entries, got {tuple(critic_obs.shape)}")
        return self.net(critic_obs).squeeze(-1)


# --- scaled tanh-squashed Gaussian ---------------------------------------------------------------------
_LOG_2PI = math.log(2.0 * math.pi)


def sample(mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """A pre-tanh sample u ~ N(mean, σ²) drawn from ``generator`` (store u, not the squashed action)."""
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    return mean + log_std.exp() * noise


def log_one_minus_tanh_sq(raw: torch.Tensor) -> torch.Tensor:
    """log(1 − tanh²(u)) = 2 (log 2 − u − softplus(−2u)), finite for any finite u."""
    return 2.0 * (math.log(2.0) - raw - F.softplus(-2.0 * raw))


def gaussian_log_prob(raw: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Σ_i log N(u_i; mean_i, σ_i²) over the last axis."""
    z = (raw - mean) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - 0.5 * _LOG_2PI).sum(-1)


def log_prob(raw: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """log-density of a = bound · tanh(u) at the a that u maps to: log N(u) − Σ log(bound (1 − tanh² u)), (B,)."""
    log_jacobian = (torch.log(bound) + log_one_minus_tanh_sq(raw)).sum(-1)
    return gaussian_log_prob(raw, mean, log_std) - log_jacobian


def entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the pre-tanh Gaussian, Σ_i (½ log(2πe) + log σ_i), (B,).

    An approximation of the squashed action's entropy: it omits E[Σ log(bound (1 − tanh² u))], which depends on
    the mean and is not available in closed form (−log_prob of a sample would be an unbiased estimate). Used
    only for the optional entropy bonus and as a log of how wide the policy is.
    """
    return (0.5 * (_LOG_2PI + 1.0) + log_std).sum(-1)


