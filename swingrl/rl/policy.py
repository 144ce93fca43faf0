"""The recurrent residual actor, the critic and the scaled tanh-squashed Gaussian (paper Sec. III-D).

Observation groups (rsl_rl ``obs_groups`` style), declared once here:

* **actor** — the latest ``PolicyConfig.window`` vectors o_t (25-D, ``spaces`` layout), each divided by
  ``spaces.OBS_SCALE`` (:func:`normalise_actor`); shape (B, W, 25), oldest first, newest last. The LSTM reads
  the whole window from a zero recurrent state at every step, so no recurrent state crosses a step and the
  rollout storage needs none (windows are stored instead). At an episode start the window is filled with copies
  of the first o_t, then shifted by one per step (``agents.residual.ObservationWindow``, for training and
  deployment alike).
* **critic** — ``CRITIC_DIM`` = 25 + 15 + 1 + 1 entries (:func:`critic_observation`), named by the ``CRITIC_*``
  slices: the latest normalised o_t, the privileged true task state / ``spaces.STATE_SCALE``, the observation
  age / ``AGE_SCALE`` and a zero-age indicator. In stage 1 (symmetric critic) the privileged part is
  zero-filled; in stage 2 (asymmetric critic) it is filled. The input layout never changes, so the stage-1
  critic network is the stage-2 critic network: no re-initialisation, no second network and no checkpoint
  surgery at the stage switch. While the privileged inputs are zero their first-layer weights get exactly zero
  gradient and the value depends only on o_t (a symmetric critic); from stage 2 on they start to matter.

The policy is a Gaussian over a pre-tanh ``raw`` action u with a state-independent log σ; the residual is
a_res = bound · tanh(u) with ``bound = PolicyConfig.residual_bound``. Rollouts store u (not a_res) and its
log-probability (brax ``tanh_normal`` style), and deployment uses bound · tanh(mean)
(:meth:`ResidualActor.deterministic`). The executed command is a = G(u_base + a_res) (eq. merge); G lives in
``swingrl.agents.prior``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from swingrl import spaces

ACTION_DIM = 3

# --- observation groups --------------------------------------------------------------------------------
ACTOR_DIM = spaces.OBS_DIM
AGE_SCALE = 10.0  # control steps; divides the observation age in the critic group
CRITIC_LATEST_OBS = slice(0, spaces.OBS_DIM)  # latest o_t / OBS_SCALE
CRITIC_TRUE_STATE = slice(spaces.OBS_DIM, spaces.OBS_DIM + spaces.STATE_DIM)  # s_t / STATE_SCALE (privileged)
CRITIC_AGE = slice(CRITIC_TRUE_STATE.stop, CRITIC_TRUE_STATE.stop + 1)  # age / AGE_SCALE (privileged)
CRITIC_FRESH = slice(CRITIC_AGE.stop, CRITIC_AGE.stop + 1)  # 1 if age == 0 (privileged)
CRITIC_PRIVILEGED = slice(CRITIC_TRUE_STATE.start, CRITIC_FRESH.stop)
CRITIC_DIM = CRITIC_FRESH.stop  # 42

_OBS_SCALE = torch.as_tensor(spaces.OBS_SCALE, dtype=torch.float32)
OBS_SCALE_F32 = np.asarray(spaces.OBS_SCALE, dtype=np.float32)  # the same scales for NumPy's float32 division
_STATE_SCALE_F32 = np.asarray(spaces.STATE_SCALE, dtype=np.float32)


def _tensor(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x, dtype=torch.float32)


def normalise_actor(obs_si) -> torch.Tensor:
    """o_t (SI units, (..., 25), NumPy or torch) → the actor's normalised input (float32 tensor)."""
    obs = _tensor(obs_si)
    if obs.shape[-1] != spaces.OBS_DIM:
        raise ValueError(f"actor observation must end in {spaces.OBS_DIM} entries, got shape {tuple(obs.shape)}")
    return obs / _OBS_SCALE.to(obs.device)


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


# --- configuration -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PolicyConfig:
    window: int = 8  # latest o_t vectors the LSTM reads (paper: eight)
    hidden_size: int = 64  # LSTM width
    critic_hidden: tuple[int, ...] = (128, 128)
    residual_bound: tuple[float, float, float] = (0.10, 0.10, 0.03)  # m/s; |a_res| < bound per axis
    init_log_std: float = -1.0  # log σ of the pre-tanh Gaussian at the start
    min_log_std: float = -5.0
    max_log_std: float = 1.0

    def __post_init__(self):
        if self.window < 1 or self.hidden_size < 1 or any(h < 1 for h in self.critic_hidden):
            raise ValueError(f"window, hidden_size and critic_hidden must be positive: {self}")
        if len(self.residual_bound) != ACTION_DIM or not all(b > 0 for b in self.residual_bound):
            raise ValueError(f"residual_bound must be {ACTION_DIM} positive speeds, got {self.residual_bound}")
        if not self.min_log_std <= self.init_log_std <= self.max_log_std:
            raise ValueError(f"need min_log_std <= init_log_std <= max_log_std: {self}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> PolicyConfig:
        data = dict(data)
        data["critic_hidden"] = tuple(data["critic_hidden"])
        data["residual_bound"] = tuple(data["residual_bound"])
        return cls(**data)


def validate_residual_bound(cfg: PolicyConfig, descent_speed: float) -> None:
    """Raise unless the vertical residual bound is below v0 (``GateConfig.descent_speed``).

    u_base,z = −v0 and |a_res,z| < bound_z < v0, so the vertical target u_base,z + a_res,z stays in (−2 v0, 0):
    the residual can speed up or slow down the descent, never reverse it, and G's descent factor still applies.
    """
    if not 0.0 < cfg.residual_bound[2] < descent_speed:
        raise ValueError(f"vertical residual bound {cfg.residual_bound[2]} m/s must lie in (0, v0 = {descent_speed}"
                         " m/s): a larger one could reverse the descent")


# --- networks --------------------------------------------------------------------------------------------
class ResidualActor(nn.Module):
    """LSTM over the window of normalised o_t → linear → pre-tanh mean (B, 3); state-independent log σ (3,).

    Initialisation: the LSTM uniformly in ±1/√hidden (PyTorch's rule), the output layer orthogonal with gain
    0.01 and zero bias, so a_res ≈ 0 at the start and learning starts from the prior. ``generator`` makes the
    initialisation reproducible without the global RNG.
    """

    def __init__(self, cfg: PolicyConfig = PolicyConfig(), generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        self.lstm = nn.LSTM(ACTOR_DIM, cfg.hidden_size, batch_first=True)
        self.mean_head = nn.Linear(cfg.hidden_size, ACTION_DIM)
        self.log_std = nn.Parameter(torch.full((ACTION_DIM,), float(cfg.init_log_std)))
        self.register_buffer("bound", torch.tensor(cfg.residual_bound, dtype=torch.float32))
        k = 1.0 / math.sqrt(cfg.hidden_size)
        with torch.no_grad():
            for p in self.lstm.parameters():
                nn.init.uniform_(p, -k, k, generator=generator)
            nn.init.orthogonal_(self.mean_head.weight, gain=0.01, generator=generator)
            self.mean_head.bias.zero_()

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, W, 25) normalised → (pre-tanh mean (B, 3), clamped log σ broadcast to (B, 3))."""
        if window.dim() != 3 or window.shape[-1] != ACTOR_DIM:
            raise ValueError(f"actor input must be (B, W, {ACTOR_DIM}), got {tuple(window.shape)}")
        features, _ = self.lstm(window)
        mean = self.mean_head(features[:, -1])
        log_std = self.log_std.clamp(self.cfg.min_log_std, self.cfg.max_log_std).expand_as(mean)
        return mean, log_std

    @torch.no_grad()
    def deterministic(self, window: torch.Tensor) -> torch.Tensor:
        """The deployed residual a_res = bound · tanh(mean) (B, 3), m/s."""
        mean, _ = self(window)
        return squash(mean, self.bound)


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


def squash(raw: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """a = bound · tanh(u), per axis."""
    return bound * torch.tanh(raw)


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


# --- export ----------------------------------------------------------------------------------------------
def export_actor(actor: ResidualActor) -> dict:
    """A plain, CPU, deployment state: the policy config and the actor weights (rebuild with :func:`load_actor`)."""
    return {"policy_config": actor.cfg.to_dict(),
            "actor": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}}


def load_actor(exported: dict) -> ResidualActor:
    actor = ResidualActor(PolicyConfig.from_dict(exported["policy_config"]))
    actor.load_state_dict(exported["actor"])
    return actor.eval()


class NumpyActor:
    """The deployed residual bound · tanh(mean) in NumPy, from an exported actor (tens of µs per step).

    Same input as :meth:`ResidualActor.deterministic` — a normalised window (B, W, 25) or (W, 25) — and the
    same LSTM (PyTorch's gate order i, f, g, o, zero initial state) in float64. The sigmoid gates use
    σ(x) = ½ (1 + tanh(x / 2)) with the ½ folded into their weights, so one tanh per step serves all four gates.
    """

    def __init__(self, exported: dict):
        w = {k: v.detach().cpu().double().numpy() for k, v in exported["actor"].items()}
        hidden = w["lstm.weight_hh_l0"].shape[1]
        scale = np.full(4 * hidden, 0.5)
        scale[2 * hidden:3 * hidden] = 1.0  # the cell candidate g is a plain tanh
        self.w_ih = (w["lstm.weight_ih_l0"] * scale[:, None]).T.copy()
        self.w_hh = (w["lstm.weight_hh_l0"] * scale[:, None]).T.copy()
        self.b = (w["lstm.bias_ih_l0"] + w["lstm.bias_hh_l0"]) * scale
        self.w_out, self.b_out = w["mean_head.weight"].T.copy(), w["mean_head.bias"]
        self.bound = w["bound"]
        self.hidden = hidden

    def deterministic(self, window: np.ndarray) -> np.ndarray:
        x = np.asarray(window, dtype=float)
        single = x.ndim == 2
        x = x[None] if single else x
        h = np.zeros((x.shape[0], self.hidden))
        c = np.zeros_like(h)
        inputs = x @ self.w_ih + self.b  # (B, W, 4H): the input part of every step at once
        n = self.hidden
        for t in range(x.shape[1]):
            y = np.tanh(inputs[:, t] + h @ self.w_hh)
            y1 = 1.0 + y  # 2σ of the gates i, f, o (one op for all three)
            c = 0.5 * (y1[:, n:2 * n] * c + y1[:, :n] * y[:, 2 * n:3 * n])
            h = 0.5 * y1[:, 3 * n:] * np.tanh(c)
        a_res = self.bound * np.tanh(h @ self.w_out + self.b_out)
        return a_res[0] if single else a_res
