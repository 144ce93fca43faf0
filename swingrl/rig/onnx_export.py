"""The deployed networks as ONNX files (``swingrl export``): traced from the torch modules with their own
``forward`` by ``torch.onnx.export`` (the TorchScript exporter), described in ``metadata_props``.

The graphs compute in float64 (why: :mod:`swingrl.rig.onnx_models`). ONNX Runtime's LSTM operator has no float64
kernel, so for the export the LSTM cells are written out in matrix products and element-wise operations
(PyTorch's equations, gate order i, f, g, o, biases summed in float64 as the NumPy twins sum them); everything
else is the modules' own code. The world model's fixed scales are its normalisation's float64 values, as
``NumpyWorldModel`` holds them (the torch buffers round them to float32).

Every file's metadata (JSON values, as rsl_rl's and mjlab's exporters attach theirs): the entry names of every
input and output, shapes, dtypes and units, the control period, the residual bound, and what the bundle adds:
the method and the source artifact's SHA-256.
"""

from __future__ import annotations

import copy
import inspect
import json
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

from swingrl import spaces
from swingrl.rig.onnx_models import ACTOR_INPUT, ACTOR_OUTPUT, COMMAND_ENTRIES, DESCENT_ENTRY, WM_INPUTS, WM_OUTPUTS

OPSET = 17


class Cell(nn.Module):
    """An LSTM cell in element-wise operations, float64; ``state`` None is the zero state (h = c = 0)."""

    def __init__(self, weight_ih, weight_hh, bias_ih, bias_hh):
        super().__init__()
        self.w_ih = nn.Parameter(weight_ih.detach().double().T.contiguous())
        self.w_hh = nn.Parameter(weight_hh.detach().double().T.contiguous())
        self.bias = nn.Parameter(bias_ih.detach().double() + bias_hh.detach().double())
        self.n = weight_hh.shape[1]

    def forward(self, x, state=None):
        n = self.n
        gates = x @ self.w_ih + self.bias if state is None else x @ self.w_ih + state[0] @ self.w_hh + self.bias
        i, f, o = (torch.sigmoid(gates[..., k * n:(k + 1) * n]) for k in (0, 1, 3))
        g = torch.tanh(gates[..., 2 * n:3 * n])
        c = i * g if state is None else f * state[1] + i * g
        return o * torch.tanh(c), c


class Sequence(nn.Module):
    """One-layer ``nn.LSTM(batch_first=True)`` from the zero state, on :class:`Cell`."""

    def __init__(self, lstm: nn.LSTM):
        super().__init__()
        self.cell = Cell(lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)

    def forward(self, x):
        state, outputs = None, []
        for t in range(x.shape[1]):
            state = self.cell(x[:, t], state)
            outputs.append(state[0])
        return torch.stack(outputs, dim=1), state


class ActorGraph(nn.Module):
    """SI window → ``ResidualActor.deterministic`` of its normalisation (``ObservationWindow``'s, in float32)."""

    def __init__(self, actor):
        super().__init__()
        actor = copy.deepcopy(actor).eval()
        actor.lstm = Sequence(actor.lstm)
        self.actor = actor.double()
        self.register_buffer("scale", torch.tensor(np.asarray(spaces.OBS_SCALE, dtype=np.float32)))

    def forward(self, observations):
        return self.actor.deterministic((observations.float() / self.scale).double())


class WorldModelGraph(nn.Module):
    """``WorldModel.forward`` with the recurrent state as two plain inputs and outputs."""

    def __init__(self, model):
        super().__init__()
        model = copy.deepcopy(model).eval()
        cell = model.cell
        model.cell = Cell(cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh)
        self.model = model.double()
        n = model.normalisation
        for name, values in (("state_scale", n.state_scale), ("command_scale", n.command_scale),
                             ("context_scale", n.context_scale),
                             ("kinematics", spaces.kinematic_matrix(model.config.control_dt))):
            setattr(self.model, name, torch.tensor(np.asarray(values), dtype=torch.float64))

    def forward(self, state, command, prev_command, context, steps_since_measurement, next_proprio, h, c):
        next_state, log_sigma, (h, c) = self.model(state, command, prev_command, context, steps_since_measurement,
                                                   next_proprio, (h, c))
        return next_state, log_sigma, h, c


def _export(module: nn.Module, example: tuple, path: Path, inputs: tuple[str, ...], outputs: tuple[str, ...],
            metadata: dict) -> Path:
    path = Path(path)
    # the TorchScript exporter: torch >= 2.9 defaults to the dynamo one (it needs onnxscript); before 2.5 it was the
    # only one
    legacy = {"dynamo": False} if "dynamo" in inspect.signature(torch.onnx.export).parameters else {}
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the exporter's deprecation notice, tracer remarks on the shape checks
        torch.onnx.export(module, example, str(path), opset_version=OPSET, input_names=list(inputs),
                          output_names=list(outputs), dynamic_axes={n: {0: "batch"} for n in (*inputs, *outputs)},
                          **legacy)
    model = onnx.load(str(path))
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=json.dumps(value))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def export_actor(actor, path: str | Path, metadata: dict) -> Path:
    """Write the deployed residual of a ``ResidualActor`` to ``path``; ``metadata`` is added to its description."""
    window = actor.cfg.window
    example = torch.as_tensor(np.tile(spaces.OBS_SCALE, (2, window, 1)))
    description = {
        "model": "actor", "units": "SI",
        "inputs": {ACTOR_INPUT: {"shape": ["batch", window, spaces.OBS_DIM], "dtype": "float64",
                                 "entries": list(spaces.OBS_NAMES), "order": "oldest first, newest last"}},
        "outputs": {ACTOR_OUTPUT: {
            "shape": ["batch", actor.cfg.action_dim], "dtype": "float64",
            "entries": list(COMMAND_ENTRIES) + ([DESCENT_ENTRY] if actor.cfg.descent_command else []),
            "meaning": "a_res = bound * tanh(mean): end-effector velocity, m/s"
                       + ("; then the descent command c = (1 + tanh(mean)) / 2 in (0, 1), obeyed by G inside its "
                          "envelope (controller.json envelope)" if actor.cfg.descent_command else "")}},
        "window": window, "residual_bound": list(actor.cfg.residual_bound),
        "observation_scale": [float(x) for x in np.asarray(spaces.OBS_SCALE, dtype=np.float32)],
    }
    return _export(ActorGraph(actor), (example,), path, (ACTOR_INPUT,), (ACTOR_OUTPUT,), {**description, **metadata})


def export_world_model(model, path: str | Path, metadata: dict) -> Path:
    """Write ``WorldModel.forward`` (one step, recurrent state in and out) to ``path``."""
    hidden = model.config.hidden_size
    entries = {"state": list(spaces.STATE_NAMES), "command": list(COMMAND_ENTRIES),
               "prev_command": [f"prev_{a}" for a in COMMAND_ENTRIES], "context": list(spaces.CONTEXT_NAMES),
               "steps_since_measurement": ["steps_since_measurement"], "next_proprio": list(spaces.PROPRIO_NAMES),
               "h": [f"h_{k}" for k in range(hidden)], "c": [f"c_{k}" for k in range(hidden)]}
    meanings = {"state": "s~_k, completed with the proprioception at k",
                "command": "the command issued at step k (m/s)",
                "prev_command": "the command issued at k-1, executed during step k (one period of latency); "
                                "zeros at k = 0",
                "context": "xi_k = [L_eff (m), m (kg), w_x, w_y (m/s)]",
                "steps_since_measurement": "control steps since the last measured state; 0: s~_k is a camera packet",
                "next_proprio": "the proprioception at k+1", "h": "LSTM hidden state, zeros at the first packet",
                "c": "LSTM cell state, zeros at the first packet"}
    integer = "steps_since_measurement"
    example = tuple(torch.zeros(2, dtype=torch.int64) if name == integer else
                    torch.ones(2, len(entries[name]), dtype=torch.float64) for name in WM_INPUTS)
    description = {
        "model": "world_model", "units": "SI", "hidden_size": hidden, "control_dt": model.config.control_dt,
        "inputs": {name: {"shape": ["batch"] if name == integer else ["batch", len(entries[name])],
                          "dtype": "int64" if name == integer else "float64", "entries": entries[name],
                          "meaning": meanings[name]} for name in WM_INPUTS},
        "outputs": {"next_state": {"entries": list(spaces.STATE_NAMES),
                                   "meaning": "s~_{k+1}, completed with next_proprio"},
                    "log_sigma": {"entries": list(spaces.STATE_NAMES[spaces.CAMERA]),
                                  "meaning": "log sigma of the predicted camera entries (normalised units)"},
                    "h_next": {"entries": entries["h"]}, "c_next": {"entries": entries["c"]}},
        "normalisation": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(model.normalisation).items()},
    }
    return _export(WorldModelGraph(model), example, path, WM_INPUTS, WM_OUTPUTS, {**description, **metadata})


def read_metadata(path: str | Path) -> dict:
    """An exported file's ``metadata_props`` as a dict of JSON values."""
    return {p.key: json.loads(p.value) for p in onnx.load(str(path)).metadata_props}
