"""The residual policy at deployment: the LSTM actor over the latest W actor observations o_t (paper Sec. III-D).

Everything a deployment needs is here, and none of it needs torch: :class:`PolicyConfig`, the deployed actor
(:class:`NumpyActor`: the trained LSTM in float64 NumPy, its squashed mean a_res = bound · tanh(μ)), the actor's
observation window (o_t ÷ ``spaces.OBS_SCALE``, windows (B, W, 25), oldest first) and the policy artifact's
loader. The torch network that training differentiates is ``swingrl.rl.actor.ResidualActor``;
``swingrl.rl.policy`` adds the critic and the sampling.

:class:`ObservationWindow` keeps the latest W normalised o_t of N simulations; a new episode fills its window
with its first o_t, so the actor never reads across episodes. The trainer's batched agent and the deployed
:class:`ResidualPolicy` (N = 1) share it, so training and evaluation feed the network identically. The LSTM
reads the whole window from a zero recurrent state at every step, so no recurrent state crosses a step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from swingrl import artifacts, spaces
from swingrl.agents.base import ResidualAction

ACTION_DIM = 3  # the velocity residual a_res; swingrl-descent's actor adds its descent command (PolicyConfig)
ACTOR_DIM = spaces.OBS_DIM
OBS_SCALE_F32 = np.asarray(spaces.OBS_SCALE, dtype=np.float32)  # the actor's input scales, divided in float32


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
    descent_command: bool = False
    """swingrl-descent: a 4th output c = ½ (1 + tanh u) ∈ (0, 1), the descent command G obeys inside its
    envelope (`agents.descent.DescentEnvelope`)."""

    @property
    def action_dim(self) -> int:
        return ACTION_DIM + int(self.descent_command)

    def __post_init__(self):
        if not isinstance(self.descent_command, bool):
            raise ValueError(f"descent_command must be true or false, got {self.descent_command!r}")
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


def action_affine(cfg: PolicyConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(bound, center) of a = center + bound · tanh(u): the residual's speeds, then the descent command's (½, ½)."""
    bound, center = tuple(cfg.residual_bound), (0.0,) * ACTION_DIM
    if cfg.descent_command:
        bound, center = bound + (0.5,), center + (0.5,)
    return bound, center


class NumpyActor:
    """The deployed residual bound · tanh(mean) in NumPy (tens of µs per step), from the actor's config and state
    dict (``lstm.*``, ``mean_head.*``, ``bound``: arrays, widened to float64 here).

    Same input as ``rl.actor.ResidualActor.deterministic`` — a normalised window (B, W, 25) or (W, 25) — and the
    same LSTM (PyTorch's gate order i, f, g, o, zero initial state) in float64. The sigmoid gates use
    σ(x) = ½ (1 + tanh(x / 2)) with the ½ folded into their weights, so one tanh per step serves all four gates.
    """

    def __init__(self, cfg: PolicyConfig, weights: dict):
        w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        hidden, out = cfg.hidden_size, cfg.action_dim
        shapes = {"lstm.weight_ih_l0": (4 * hidden, ACTOR_DIM), "lstm.weight_hh_l0": (4 * hidden, hidden),
                  "lstm.bias_ih_l0": (4 * hidden,), "lstm.bias_hh_l0": (4 * hidden,),
                  "mean_head.weight": (out, hidden), "mean_head.bias": (out,), "bound": (out,)}
        wrong = sorted(k for k, shape in shapes.items() if k not in w or w[k].shape != shape)
        if wrong:
            raise ValueError(f"the actor's weights do not fit its config (hidden size {hidden}, {out} outputs): "
                             f"{', '.join(wrong)}")
        self.cfg = cfg
        scale = np.full(4 * hidden, 0.5)
        scale[2 * hidden:3 * hidden] = 1.0  # the cell candidate g is a plain tanh
        self.w_ih = (w["lstm.weight_ih_l0"] * scale[:, None]).T.copy()
        self.w_hh = (w["lstm.weight_hh_l0"] * scale[:, None]).T.copy()
        self.b = (w["lstm.bias_ih_l0"] + w["lstm.bias_hh_l0"]) * scale
        self.w_out, self.b_out = w["mean_head.weight"].T.copy(), w["mean_head.bias"]
        self.bound = w["bound"]
        self.center = np.asarray(action_affine(cfg)[1])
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
        a_res = self.bound * np.tanh(h @ self.w_out + self.b_out) + self.center
        return a_res[0] if single else a_res


class ObservationWindow:
    """(N, W, 25) normalised actor observations, newest last."""

    def __init__(self, num_sims: int, window: int):
        self.data = np.zeros((num_sims, window, spaces.OBS_DIM), dtype=np.float32)
        self.fresh = np.ones(num_sims, dtype=bool)

    def restart(self, ids) -> None:
        """The next push for these simulations starts a new episode."""
        self.fresh[ids] = True

    def push(self, actor_obs: np.ndarray) -> np.ndarray:
        """Append o_t (N, 25) in SI units; returns the window (N, W, 25), normalised."""
        o = np.asarray(actor_obs, dtype=np.float32)  # as normalise_actor: float32, then ÷ the float32 scale
        if o.shape[-1] != spaces.OBS_DIM:
            raise ValueError(f"actor observation must end in {spaces.OBS_DIM} entries, got shape {o.shape}")
        o = o / OBS_SCALE_F32
        self.data[:, :-1] = self.data[:, 1:]
        self.data[:, -1] = o
        if self.fresh.any():
            self.data[self.fresh] = o[self.fresh][:, None, :]
            self.fresh[:] = False
        return self.data

    def state_dict(self) -> dict:
        return {"data": self.data.copy(), "fresh": self.fresh.copy()}

    def load_state_dict(self, state: dict) -> None:
        data, fresh = np.asarray(state["data"]), np.asarray(state["fresh"])
        if data.shape != self.data.shape or fresh.shape != self.fresh.shape:
            raise ValueError(f"an observation window of shape {data.shape} does not fit this one {self.data.shape}")
        self.data[:], self.fresh[:] = data, fresh


class ResidualPolicy:
    """Residual protocol (agents.base): a_res from o_t with the trained actor's squashed mean, in NumPy
    (:class:`NumpyActor`: a per-step batch of one would be dominated by torch's call overhead, and evaluation
    workers stay free of torch threads)."""

    def __init__(self, network: NumpyActor):
        self.network = network
        self.window = ObservationWindow(1, network.cfg.window)

    def reset(self) -> None:
        self.window.restart(0)

    def act(self, observation: np.ndarray) -> ResidualAction:
        window = self.window.push(np.asarray(observation)[None])
        return ResidualAction.from_output(self.network.deterministic(window)[0], self.network.cfg.descent_command)

    def state_dict(self) -> dict:
        """The window (the weights are the artifact's, not state)."""
        return {"window": self.window.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.window.load_state_dict(state["window"])


POLICY_ARTIFACT = "swingrl-policy"  # the artifact kind `swingrl train` writes (rl.train.Trainer.save_policy)


def load_policy(directory: str | Path):
    """(deployed actor, world-model step model or None, artifact) from a policy artifact directory, without torch;
    damaged or foreign: ValueError. Training resumes from the torch networks: ``rl.actor.load_trained_policy``."""
    from swingrl.agents.world_model import step_model

    return read_policy(directory, NumpyActor, step_model)


def read_policy(directory: str | Path, make_actor, make_world_model, tensors: str = "numpy"):
    """(actor, world model or None, artifact) of the policy artifact in ``directory``, the networks built by
    ``make_actor(PolicyConfig, weights)`` and ``make_world_model(config, normalisation, weights)`` from its arrays
    (``tensors="numpy"``) or tensors (``"torch"``): the one reader of both kinds, so both refuse alike."""
    art = artifacts.load(directory, POLICY_ARTIFACT, tensors=tensors)
    check_observation_scale(directory, art)
    try:
        actor = make_actor(PolicyConfig.from_dict(art.config["policy"]), art.weights["actor"])
        world_model = None
        if art.config.get("world_model") is not None:
            world_model = make_world_model(art.config["world_model"], (art.normalisation or {}).get("world_model"),
                                           art.weights["world_model"])
    except (KeyError, TypeError, RuntimeError, ValueError) as err:
        raise ValueError(f"{directory}: the policy artifact does not fit its config: {err}") from None
    return actor, world_model, art


def check_observation_scale(directory, art: artifacts.Artifact) -> None:
    """Refuse a policy trained on other actor observation scales than ``spaces.OBS_SCALE``."""
    scales = art.normalisation or {}
    if "observation_scale" in scales and [float(x) for x in scales["observation_scale"]] != list(spaces.OBS_SCALE):
        raise ValueError(f"{directory} was trained with other actor observation scales than this swingrl's "
                         "spaces.OBS_SCALE; retrain it, or use the swingrl version it was made with")
