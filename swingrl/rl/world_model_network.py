"""The world model's torch network (paper Sec. III-C, eq. 2): what training differentiates, and its artifact.

:class:`WorldModel` is the step of ``swingrl.agents.world_model.NumpyWorldModel`` in torch (an LSTM cell and a
linear head predicting the mean increment and log σ of the camera entries over the kinematic part), trained by
:mod:`swingrl.rl.wm_train` and online by the trainer. Estimators never run it: they run the NumPy snapshot of its
current weights (:meth:`WorldModel.numpy_snapshot`), which is why the deployed controller needs no torch.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from swingrl import artifacts, spaces
from swingrl.agents.world_model import (ARTIFACT_KIND, INPUT_DIM, PREDICTED, PREDICTED_DIM, WEIGHTS_NAME,
                                        Normalisation, NumpyWorldModel, WorldModelConfig, from_artifact, model_config)


def complete_with_proprio_torch(state: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
    """``spaces.complete_with_proprio`` on tensors, differentiable (the training twin of the NumPy one)."""
    out = state.clone()
    payload_vel_xy = state[..., spaces.SWING_RATE] + state[..., spaces.EE_VELOCITY][..., :2]
    out[..., spaces.PROPRIO] = proprio
    out[..., spaces.SWING_OFFSET] = state[..., spaces.PAYLOAD_OFFSET] - proprio[..., spaces.PROPRIO_EE_OFFSET]
    out[..., spaces.SWING_RATE] = payload_vel_xy - proprio[..., spaces.PROPRIO_EE_VELOCITY][..., :2]
    return out


class WorldModel(nn.Module):
    """Δθ(s̃_k, a_k): an LSTM cell and a linear head → (mean increment, log σ) of the camera entries."""

    def __init__(self, config: WorldModelConfig = WorldModelConfig(), normalisation: Normalisation = Normalisation()):
        super().__init__()
        normalisation.validate()
        self.config, self.normalisation = config, normalisation
        self.cell = nn.LSTMCell(INPUT_DIM, config.hidden_size)
        self.head = nn.Linear(config.hidden_size, 2 * PREDICTED_DIM)
        with torch.no_grad():  # start near the kinematic prior: small learned increments, σ ≈ 1
            self.head.weight.mul_(0.1)
            self.head.bias.zero_()
        n = normalisation
        self.register_buffer("state_scale", torch.tensor(n.state_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("command_scale", torch.tensor(n.command_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("context_scale", torch.tensor(n.context_scale, dtype=torch.float32), persistent=False)
        self.register_buffer("kinematics", torch.tensor(spaces.kinematic_matrix(config.control_dt), dtype=torch.float32),
                             persistent=False)
        self.weights_version = 0  # bumped by every optimiser step so estimators know to refresh their copy
        self._numpy: NumpyWorldModel | None = None

    @property
    def control_dt(self) -> float:
        """s, the control period the model is trained for (``agents.world_model.OnlineModel``)."""
        return self.config.control_dt

    def numpy_snapshot(self) -> NumpyWorldModel:
        """The NumPy copy of the current weights, one per ``weights_version``: estimators that begin their episodes
        at the same version share it, so their steps can run as one batch (``estimate_batch``)."""
        if self._numpy is None or self._numpy.weights_version != self.weights_version:
            weights = {k: v.detach().cpu().double().numpy() for k, v in self.state_dict().items()}
            self._numpy = NumpyWorldModel(self.config, self.normalisation, weights, self.weights_version)
        return self._numpy

    def load_state_dict(self, state_dict, *args, **kwargs):
        self._numpy = None  # other weights, whatever weights_version says
        return super().load_state_dict(state_dict, *args, **kwargs)

    @classmethod
    def from_parts(cls, config: dict, normalisation: dict | None, state_dict: dict) -> "WorldModel":
        """The model (in eval mode) an artifact or a snapshot describes: its config and normalisation as stored
        (JSON: tuples as lists; no normalisation: the defaults) and its weights. Fields of another version or
        weights that do not fit the config are a ValueError."""
        model = cls(*model_config(config, normalisation))
        try:
            model.load_state_dict(state_dict)
        except (RuntimeError, TypeError, AttributeError) as err:  # e.g. a config edited to another hidden size
            raise ValueError(f"the weights do not fit the world model configured with them: {err}") from None
        return model.eval()

    def initial_recurrent_state(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        like = self.state_scale
        zeros = torch.zeros(batch, self.config.hidden_size, dtype=like.dtype, device=like.device)
        return zeros, zeros.clone()

    def network_input(self, state, command, prev_command, context, steps_since_measurement) -> torch.Tensor:
        """The normalised LSTM input; ``steps_since_measurement`` (...,) is 0 exactly for measured states."""
        steps = steps_since_measurement.to(state.dtype).unsqueeze(-1)
        limit = self.command_scale  # the actuator's velocity limits (spaces.ACTION_SCALE): clip as it does
        return torch.cat([
            state / self.state_scale,
            torch.clamp(command, -limit, limit) / limit,
            torch.clamp(prev_command, -limit, limit) / limit,
            context / self.context_scale,
            steps / self.normalisation.steps_scale,
            (steps == 0).to(state.dtype),
        ], dim=-1)

    def forward(self, state, command, prev_command, context, steps_since_measurement, next_proprio, recurrent):
        """One step: (s̃_{k+1} completed with proprioception at k+1, log σ of the camera entries, recurrent)."""
        x = self.network_input(state, command, prev_command, context, steps_since_measurement)
        h, c = self.cell(x, recurrent)
        mean, log_sigma = self.head(h).split(PREDICTED_DIM, dim=-1)
        log_sigma = torch.clamp(log_sigma, self.config.min_log_sigma, self.config.max_log_sigma)
        learned = torch.zeros_like(state)
        learned[..., PREDICTED] = mean * self.state_scale[PREDICTED]
        next_state = state + state @ self.kinematics.T + learned
        return complete_with_proprio_torch(next_state, next_proprio), log_sigma, (h, c)


def save_artifact(directory: str | Path, model: WorldModel, training_config: dict, metadata: dict) -> Path:
    """Write a ``"world-model"`` artifact (``swingrl.artifacts``): the weights, the model and training config,
    the normalisation and the metadata (provenance added)."""
    config = {"model": asdict(model.config), "training": training_config}
    return artifacts.save(directory, ARTIFACT_KIND, {WEIGHTS_NAME: model.state_dict()}, config, metadata,
                          asdict(model.normalisation))


def load_artifact(directory: str | Path) -> tuple[WorldModel, dict]:
    """(model in eval mode, config dict with "model" and "training") from a world-model artifact directory;
    anything foreign or damaged is a ValueError (a missing file: FileNotFoundError). The estimator needs no torch:
    ``agents.world_model.load_step_model``."""
    return from_artifact(directory, WorldModel.from_parts, tensors="torch")
