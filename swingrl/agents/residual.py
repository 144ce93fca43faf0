"""The residual policy at deployment: the LSTM actor over the latest W actor observations o_t (paper Sec. III-D).

:class:`ObservationWindow` keeps the latest W normalised o_t of N simulations; a new episode fills its window
with its first o_t, so the actor never reads across episodes. The trainer's batched agent and the deployed
:class:`ResidualPolicy` (N = 1) share it, so training and evaluation feed the network identically. Deployment
applies the squashed mean: a_res = bound · tanh(μ).
"""

from __future__ import annotations

import numpy as np

from swingrl import spaces
from swingrl.rl.policy import OBS_SCALE_F32, NumpyActor, PolicyConfig, ResidualActor, export_actor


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


class ResidualPolicy:
    """Residual protocol (agents.base): a_res from o_t with the trained actor's squashed mean.

    The network runs as a NumPy copy of the actor (``rl.policy.NumpyActor``): a per-step batch of one is
    dominated by torch's call overhead, and the copy keeps evaluation workers free of torch threads."""

    def __init__(self, actor: ResidualActor):
        self.network = NumpyActor(export_actor(actor))
        self.window = ObservationWindow(1, actor.cfg.window)

    def reset(self) -> None:
        self.window.restart(0)

    def act(self, observation: np.ndarray) -> np.ndarray:
        window = self.window.push(np.asarray(observation)[None])
        return self.network.deterministic(window)[0]


POLICY_ARTIFACT = "swingrl-policy"  # the artifact kind `swingrl train` writes (rl.train.Trainer.save_policy)


def load_policy(directory):
    """(actor, world model or None, artifact) from a policy artifact directory; damaged or foreign: ValueError."""
    from swingrl import artifacts
    from swingrl.agents.world_model import Normalisation, WorldModel, WorldModelConfig

    art = artifacts.load(directory, POLICY_ARTIFACT)
    scales = art.normalisation or {}
    if "observation_scale" in scales and [float(x) for x in scales["observation_scale"]] != list(spaces.OBS_SCALE):
        raise ValueError(f"{directory} was trained with other actor observation scales than this swingrl's "
                         "spaces.OBS_SCALE; retrain it, or use the swingrl version it was made with")
    try:
        actor = ResidualActor(PolicyConfig.from_dict(art.config["policy"]))
        actor.load_state_dict(art.weights["actor"])
        world_model = None
        if art.config.get("world_model") is not None:
            wm_scales = {k: tuple(v) if isinstance(v, list) else v for k, v in scales.get("world_model", {}).items()}
            world_model = WorldModel(WorldModelConfig(**art.config["world_model"]), Normalisation(**wm_scales))
            world_model.load_state_dict(art.weights["world_model"])
            world_model.eval()
    except (KeyError, TypeError, RuntimeError) as err:
        raise ValueError(f"{directory}: the policy artifact does not fit its config: {err}") from None
    return actor.eval(), world_model, art
