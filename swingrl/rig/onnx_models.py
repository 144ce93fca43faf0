"""The exported networks on ONNX Runtime: the world-model step and the residual actor of a bundle.

The two graphs (written by :mod:`swingrl.rig.onnx_export`, described in their ONNX metadata):

* ``actor``: the latest W o_t in SI units, oldest first, ``observations`` (B, W, 25) → ``residual`` (B, 3), the
  deployed a_res = bound · tanh(mean) in m/s (``swingrl-descent``'s: (B, 4), its descent command last). The normalisation is in the graph and is ``ObservationWindow``'s:
  o_t cast to float32, then ÷ the float32 ``spaces.OBS_SCALE``;
* ``world_model``: ``WorldModel.forward``, one step of B rollouts: (``state`` s̃_k, ``command`` a_k,
  ``prev_command`` a_{k−1}, ``context`` ξ_k, ``steps_since_measurement`` (int64), ``next_proprio`` (proprioception
  at k+1), ``h``, ``c``) → (``next_state`` s̃_{k+1} completed with that proprioception, ``log_sigma``, ``h_next``,
  ``c_next``).

Both compute in float64, as the deployed NumPy twins do (``NumpyActor``, ``NumpyWorldModel``): a bundle plays the
shipped agent's episodes, not nearby ones. Sessions run on one thread: a step is a hundred-odd small operations,
where a thread pool costs more than it saves, and the rig computer's other core runs the middleware.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from swingrl import spaces
from swingrl.agents.base import ResidualAction

ACTOR_INPUT, ACTOR_OUTPUT = "observations", "residual"
COMMAND_ENTRIES = ("command_x", "command_y", "command_z")  # the velocity residual's output entries
DESCENT_ENTRY = "descent_command"  # swingrl-descent's actor: a last output entry
WM_INPUTS = ("state", "command", "prev_command", "context", "steps_since_measurement", "next_proprio", "h", "c")
WM_OUTPUTS = ("next_state", "log_sigma", "h_next", "c_next")


def session(path: str | Path | bytes) -> ort.InferenceSession:
    """A single-threaded CPU session of an ONNX file, or of a model's bytes (a bundle runs the bytes it hashed)."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    model = path if isinstance(path, bytes) else str(path)
    return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def session_metadata(sess: ort.InferenceSession) -> dict:
    """The ``metadata_props`` of a session's model, as JSON values."""
    return {k: json.loads(v) for k, v in sess.get_modelmeta().custom_metadata_map.items()}


class OnnxWorldModel:
    """``WorldModelEstimator``'s step model on ONNX Runtime (``agents.world_model.StepModel``): the interface of
    ``NumpyWorldModel.step``, one rollout ((15,) state, …, an int age) or B at once ((B, 15), …, (B,) ages). It
    keeps no state, so agents may share one."""

    def __init__(self, sess: ort.InferenceSession):
        meta = session_metadata(sess)
        self.session = sess
        self.control_dt = float(meta["control_dt"])
        self.hidden_size = int(meta["hidden_size"])

    def initial_recurrent_state(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.hidden_size), np.zeros(self.hidden_size)

    def step(self, state, command, prev_command, context, steps_since_measurement, next_proprio, recurrent):
        single = np.ndim(state) == 1
        vectors = [np.asarray(v, dtype=np.float64) for v in (state, command, prev_command, context)]
        rest = [np.asarray(v, dtype=np.float64) for v in (next_proprio, *recurrent)]
        if single:
            vectors, rest = [v[None] for v in vectors], [v[None] for v in rest]
        steps = np.asarray(steps_since_measurement, dtype=np.int64).reshape(-1)
        next_state, _, h, c = self.session.run(None, dict(zip(WM_INPUTS, (*vectors, steps, *rest))))
        return (next_state[0], (h[0], c[0])) if single else (next_state, (h, c))


def actor_descent_command(meta: dict) -> bool:
    """Whether an actor graph's output ends in a descent command, from its metadata's output entries (ValueError
    unless they are the velocity residual's, with or without it)."""
    try:
        entries = tuple(meta["outputs"][ACTOR_OUTPUT]["entries"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"its metadata describes no {ACTOR_OUTPUT!r} output entries ({err})") from None
    if entries not in (COMMAND_ENTRIES, (*COMMAND_ENTRIES, DESCENT_ENTRY)):
        raise ValueError(f"its output entries {list(entries)} are neither {list(COMMAND_ENTRIES)} nor those and "
                         f"{DESCENT_ENTRY!r}")
    return len(entries) == 4


class OnnxResidual:
    """The residual policy (``agents.base.Residual``) on ONNX Runtime: it keeps the latest W o_t in SI units, and
    the first o_t of an episode fills the window, as ``ObservationWindow`` does."""

    def __init__(self, sess: ort.InferenceSession):
        meta = session_metadata(sess)
        self.session = sess
        self.window = np.zeros((1, int(meta["window"]), spaces.OBS_DIM))
        self.descent_command = actor_descent_command(meta)
        self.fresh = True

    def reset(self) -> None:
        self.fresh = True

    def act(self, observation: np.ndarray) -> ResidualAction:
        o = np.asarray(observation, dtype=np.float64)
        if self.fresh:
            self.window[0] = o
            self.fresh = False
        else:
            self.window[0, :-1] = self.window[0, 1:]
            self.window[0, -1] = o
        return ResidualAction.from_output(self.session.run(None, {ACTOR_INPUT: self.window})[0][0],
                                          self.descent_command)
