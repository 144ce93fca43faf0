"""Age-aware LSTM world model (paper Sec. III-C, eq. 2) and the estimator built on it.

The model is an LSTM increment model: one recurrent step at control step k reads the state s̃_k, the commands
issued at k−1 and k (with one period of actuation latency the first is the one executed during step k), the
context ξ_k, the steps since the last measured state and a measured/predicted flag, and predicts the mean
increment of the camera entries (rows 1–3) together with their per-entry scale σ. The increment is added on
top of a fixed kinematic part (positions integrated with the current velocities), so the network learns
what constant-velocity extrapolation misses. After every step the end-effector entries are replaced by the
proprioception recorded at k+1 and r, ṙ are recomputed (``spaces.complete_with_proprio``): the robot always
knows where its end effector was, so only the payload is predicted.

:class:`WorldModelEstimator` runs the recurrence exactly as the paper describes: the recurrent state follows
capture time up to the newest received packet (lost frames bridged by the model's own predictions); from that
anchor it rolls forward under the executed commands to the current step, and that rollout is discarded when
the next packet arrives. Training lives in :mod:`swingrl.rl.wm_train`; the torch module serves training,
and a NumPy copy of its weights serves the per-step estimate (a few tens of microseconds per step).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from swingrl import artifacts, spaces
from swingrl.sim.config import DEFAULT_CONTROL_DT

ARTIFACT_KIND = "world-model"  # swingrl.artifacts kind
WEIGHTS_NAME = "model"  # the one network of the artifact (file model.pt)

PREDICTED = spaces.CAMERA  # the entries the model predicts; the rest come from proprioception
PREDICTED_DIM = PREDICTED.stop - PREDICTED.start
COMMAND_DIM = 3
INPUT_DIM = spaces.STATE_DIM + 2 * COMMAND_DIM + spaces.CONTEXT_DIM + 2  # + steps since measurement, flag


@dataclass(frozen=True)
class WorldModelConfig:
    hidden_size: int = 96
    control_dt: float = DEFAULT_CONTROL_DT  # s, the env's control period: the time step of the kinematic part
    min_log_sigma: float = -6.0  # bounds on log σ (normalised units) keep the NLL finite
    max_log_sigma: float = 2.0


@dataclass(frozen=True)
class Normalisation:
    """Fixed per-entry scales of the network inputs and of the predicted errors (SI units → O(1))."""

    state_scale: tuple[float, ...] = tuple(spaces.STATE_SCALE)
    command_scale: tuple[float, ...] = tuple(spaces.ACTION_SCALE)
    context_scale: tuple[float, ...] = tuple(spaces.CONTEXT_SCALE)
    steps_scale: float = 10.0  # control steps; divides the steps-since-measurement input

    def validate(self) -> None:
        for name, dim in (("state_scale", spaces.STATE_DIM), ("command_scale", COMMAND_DIM),
                          ("context_scale", spaces.CONTEXT_DIM)):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (dim,) or not np.all(values > 0):
                raise ValueError(f"normalisation {name} must be {dim} positive numbers, got {getattr(self, name)}")
        if not self.steps_scale > 0:
            raise ValueError(f"normalisation steps_scale must be positive, got {self.steps_scale}")


class NumpyWorldModel:
    """The same step in NumPy float64 on a snapshot of the weights: cheap enough for every control step."""

    FIELDS = ("hidden_size", "w_input", "w_recurrent", "bias", "w_mean", "b_mean", "state_scale", "command_scale",
              "command_low", "context_scale", "steps_scale", "predicted_scale", "transition", "control_dt",
              "weights_version")

    def __init__(self, config: WorldModelConfig, normalisation: Normalisation, weights: dict,
                 weights_version: int = 0):
        """From the network's state dict (``cell.*``, ``head.*``: arrays or tensors converted to float64 by the
        caller or here); weights that do not fit ``config`` are a ValueError."""
        sd = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        n, hidden = normalisation, config.hidden_size
        shapes = {"cell.weight_ih": (4 * hidden, INPUT_DIM), "cell.weight_hh": (4 * hidden, hidden),
                  "cell.bias_ih": (4 * hidden,), "cell.bias_hh": (4 * hidden,),
                  "head.weight": (2 * PREDICTED_DIM, hidden), "head.bias": (2 * PREDICTED_DIM,)}
        wrong = {k: sd[k].shape if k in sd else None for k, shape in shapes.items()
                 if k not in sd or sd[k].shape != shape}
        if wrong or set(sd) != set(shapes):
            raise ValueError(f"the weights do not fit the world model configured with them (hidden size {hidden}): "
                             f"{wrong or sorted(set(sd) - set(shapes))}")
        self.hidden_size = hidden
        self.w_input, self.w_recurrent = sd["cell.weight_ih"], sd["cell.weight_hh"]
        self.bias = sd["cell.bias_ih"] + sd["cell.bias_hh"]
        self.w_mean = sd["head.weight"][:PREDICTED_DIM]
        self.b_mean = sd["head.bias"][:PREDICTED_DIM]
        self.state_scale = np.asarray(n.state_scale)
        self.command_scale = np.asarray(n.command_scale)
        self.command_low = -self.command_scale
        self.context_scale = np.asarray(n.context_scale)
        self.steps_scale = n.steps_scale
        self.predicted_scale = self.state_scale[PREDICTED].copy()
        self.transition = np.eye(spaces.STATE_DIM) + spaces.kinematic_matrix(config.control_dt)
        self.control_dt = config.control_dt
        self.weights_version = weights_version

    def state_dict(self) -> dict:
        """The snapshot as arrays (the same arrays on every call, so a checkpoint stores a shared one once)."""
        return {name: getattr(self, name) for name in self.FIELDS}

    @classmethod
    def from_state_dict(cls, state: dict) -> "NumpyWorldModel":
        """The snapshot :meth:`state_dict` gave, bit for bit (not derived again from torch weights: the summed
        biases cannot be)."""
        net = cls.__new__(cls)
        for name in cls.FIELDS:
            setattr(net, name, state[name])
        net.hidden_size, net.weights_version = int(net.hidden_size), int(net.weights_version)
        net.steps_scale, net.control_dt = float(net.steps_scale), float(net.control_dt)
        return net

    def initial_recurrent_state(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.hidden_size), np.zeros(self.hidden_size)

    def step(self, state, command, prev_command, context, steps_since_measurement, next_proprio, recurrent):
        """One step of one rollout ((15,) state, …, an int age) or of B rollouts at once ((B, 15), …, (B,) ages):
        (s̃_{k+1} completed with proprioception, (h, c)).

        Each rollout of a batch gets the bits it would get alone: the matrix products are one matrix-vector
        product per rollout (a (B, ·) matrix product sums in another order), and every other operation is per
        element, which gives the same result on an array of any shape. Max-then-min is np.clip without its
        Python wrapper."""
        limit, low = self.command_scale, self.command_low
        steps = np.asarray(steps_since_measurement, dtype=float)[..., None]
        x = np.concatenate([
            state / self.state_scale,
            np.minimum(np.maximum(command, low), limit) / limit,
            np.minimum(np.maximum(prev_command, low), limit) / limit,
            context / self.context_scale,
            steps / self.steps_scale, (steps == 0).astype(float),
        ], axis=-1)
        h, c = recurrent
        gates = _rows(self.w_input, x) + _rows(self.w_recurrent, h) + self.bias
        n = self.hidden_size
        input_forget = _sigmoid(gates[..., :2 * n])  # torch.nn.LSTMCell gate order i, f, g, o
        c = input_forget[..., n:] * c + input_forget[..., :n] * np.tanh(gates[..., 2 * n:3 * n])
        h = _sigmoid(gates[..., 3 * n:]) * np.tanh(c)
        next_state = _rows(self.transition, state)
        next_state[..., PREDICTED] += (_rows(self.w_mean, h) + self.b_mean) * self.predicted_scale
        return spaces.complete_with_proprio(next_state, next_proprio), (h, c)


def _rows(matrix: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """matrix @ v for one vector, or for every row v of a (B, ·) array, each as its own matrix-vector product."""
    if vectors.ndim == 1:
        return matrix @ vectors
    out = np.empty((len(vectors), matrix.shape[0]))
    for k, v in enumerate(vectors):
        out[k] = matrix @ v
    return out


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def model_config(config: dict, normalisation: dict | None) -> tuple[WorldModelConfig, Normalisation]:
    """The config and normalisation of a world model as an artifact stores them (JSON: tuples as lists; no
    normalisation: the defaults); fields of another version are a ValueError."""
    try:
        scales = {k: tuple(v) if isinstance(v, list) else v for k, v in (normalisation or {}).items()}
        parsed = WorldModelConfig(**config), Normalisation(**scales)
    except TypeError as err:
        raise ValueError(f"the world model's config or normalisation has unexpected fields: {err}") from None
    parsed[1].validate()
    return parsed


def step_model(config: dict, normalisation: dict | None, weights: dict) -> NumpyWorldModel:
    """The NumPy step model of a stored world model: its config, normalisation and state dict (ValueError if they
    do not fit)."""
    return NumpyWorldModel(*model_config(config, normalisation), weights)


def load_step_model(directory: str | Path) -> tuple[NumpyWorldModel, dict]:
    """(NumPy step model, config dict with "model" and "training") from a world-model artifact directory, without
    torch; anything foreign or damaged is a ValueError (a missing file: FileNotFoundError)."""
    return from_artifact(directory, step_model)


def from_artifact(directory: str | Path, build, tensors: str = "numpy"):
    """(``build(config, normalisation, weights)``, config dict with "model" and "training") of a world-model
    artifact directory, its weights read as ``tensors`` (``artifacts.load``); anything foreign or damaged is a
    ValueError naming the directory (a missing file: FileNotFoundError)."""
    artifact = artifacts.load(directory, ARTIFACT_KIND, tensors=tensors)
    if not isinstance(artifact.config.get("model"), dict) or WEIGHTS_NAME not in artifact.weights:
        raise ValueError(f"{directory}: the world-model artifact has no model config or no {WEIGHTS_NAME} weights")
    try:
        model = build(artifact.config["model"], artifact.normalisation, artifact.weights[WEIGHTS_NAME])
    except ValueError as err:
        raise ValueError(f"{directory}: {err}") from None
    return model, artifact.config


class OnlineModel(Protocol):
    """A network training while estimators run on it (``swingrl.rl.world_model_network.WorldModel``): they take
    a NumPy snapshot of its current weights at every episode start."""

    control_dt: float
    weights_version: int  # bumped by every optimiser step

    def numpy_snapshot(self) -> NumpyWorldModel: ...


class StepModel(Protocol):
    """One world-model step as :class:`WorldModelEstimator` runs it: :class:`NumpyWorldModel`, or the same step
    exported (``swingrl.rig.onnx_models.OnnxWorldModel``, on ONNX Runtime), with the same shapes and meaning."""

    control_dt: float  # s, the control period the model was trained for

    def initial_recurrent_state(self) -> tuple[np.ndarray, np.ndarray]: ...

    def step(self, state, command, prev_command, context, steps_since_measurement, next_proprio, recurrent): ...


class WorldModelEstimator:
    """ŝ_t from the newest packet rolled forward to step t by the world model (Estimator protocol).

    Kept between steps: the open-loop rollout from the anchor (the newest received capture step) — the anchor
    packet with the recurrent state *entering* its step, then (s̃, recurrent) of every later step reached —
    and the proprioception, context and commands of every step so far. Each call extends the rollout by the
    steps since the last call (one, normally). A newer packet takes the bridged recurrent state at its capture
    step from the rollout (the lost frames in between were bridged on the model's own predictions), becomes
    the anchor, and the old rollout is dropped, so no prediction outlives the arrival of a newer measurement.
    With a constant per-episode delay frames arrive in capture order, so a frame older than the anchor can
    never arrive later.
    """

    def __init__(self, model: OnlineModel | StepModel, control_dt: float | None = None):
        """``model``: a network training online (:class:`OnlineModel`: its NumPy snapshot is refreshed at every
        reset) or a fixed :class:`StepModel`; ``control_dt``: the period of the env it will run in; a model trained
        for another one is refused."""
        trained_dt = model.control_dt
        self._online = hasattr(model, "numpy_snapshot")
        if control_dt is not None and abs(control_dt - trained_dt) > 1e-12:
            raise ValueError(f"the world model was trained for a control period of {trained_dt} s, "
                             f"but the env steps every {control_dt} s; retrain it for that period")
        self.model = model
        self._net = self._snapshot()
        self._proprio: list[np.ndarray] = []
        self._context: list[np.ndarray] = []
        self._commands: list[np.ndarray] = []
        self._anchor_step = 0
        self._rollout: list[tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]] = []

    def reset(self, obs: dict) -> None:
        self._net = self._snapshot()  # the current weights (trained online since the last episode?)
        self._proprio, self._context, self._commands = [], [], []
        self._anchor_step = int(obs["capture_step"][0])
        self._rollout = [(np.asarray(obs["packet"], dtype=float), self._net.initial_recurrent_state())]
        self._record(obs)

    def _snapshot(self) -> StepModel:
        return self.model.numpy_snapshot() if self._online else self.model

    def state_dict(self) -> dict:
        """The episode so far as arrays, and the weights it began with: ``snapshot`` None when they are the model's
        current ones (taken from it again on load), else the snapshot's arrays (a model trained online has moved
        on since this episode began, and the old weights cannot be had from it)."""
        if self._online:  # the model's snapshot of its current weights (the one this episode began with, if no step since)
            current = self.model.numpy_snapshot() if self._net.weights_version == self.model.weights_version else None
        else:
            current = self.model
        hidden = len(self._net.initial_recurrent_state()[0])
        return {"weights_version": getattr(self._net, "weights_version", 0),
                "snapshot": None if self._net is current else self._net.state_dict(),
                "anchor_step": self._anchor_step, "proprio": _stacked(self._proprio, spaces.PROPRIO_DIM),
                "context": _stacked(self._context, spaces.CONTEXT_DIM),
                "commands": _stacked(self._commands, COMMAND_DIM),
                "rollout_state": _stacked([s for s, _ in self._rollout], spaces.STATE_DIM),
                "rollout_h": _stacked([h for _, (h, _) in self._rollout], hidden),
                "rollout_c": _stacked([c for _, (_, c) in self._rollout], hidden)}

    def load_state_dict(self, state: dict) -> None:
        if state["snapshot"] is None:
            self._net = self._snapshot()
            version = getattr(self._net, "weights_version", 0)
            if version != int(state["weights_version"]):
                raise ValueError(f"the estimator began its episode with world-model weights version "
                                 f"{state['weights_version']}, which were not saved; the model is at {version}")
        else:
            self._net = NumpyWorldModel.from_state_dict(state["snapshot"])
        self._anchor_step = int(state["anchor_step"])
        self._proprio, self._context = list(state["proprio"]), list(state["context"])
        self._commands = list(state["commands"])
        self._rollout = [(s, (h, c)) for s, h, c in zip(state["rollout_state"], state["rollout_h"],
                                                          state["rollout_c"])]

    def estimate(self, obs: dict) -> np.ndarray:
        return estimate_batch([self], [obs])[0]

    def record_command(self, action: np.ndarray) -> None:
        """The command issued at the step of the last ``estimate`` (the network clips it to the limits)."""
        self._commands.append(np.asarray(action, dtype=float))

    def _record(self, obs: dict) -> tuple[int, int]:
        capture = int(obs["capture_step"][0])
        step = capture + int(obs["observation_age"][0])
        if step > len(self._proprio):
            raise ValueError(f"observation of step {step} skips steps: the estimator has seen steps "
                             f"0…{len(self._proprio) - 1}; call estimate() at every control step")
        proprio = np.asarray(obs["proprio"], dtype=float)
        context = np.asarray(obs["context"], dtype=float)
        if step == len(self._proprio):
            self._proprio.append(proprio)
            self._context.append(context)
        else:  # estimate() called again within the same step: the rollout's entry for it used the old proprio
            self._proprio[step], self._context[step] = proprio, context
            del self._rollout[max(step - self._anchor_step, 1):]
        return step, capture

    def _needs_step(self, stop: int) -> bool:
        """Whether the rollout from the anchor still has to be extended to reach ``stop``."""
        if len(self._rollout) > stop - self._anchor_step:
            return False
        if len(self._commands) < stop:
            raise ValueError(f"rolling to step {stop} needs the commands of steps {self._anchor_step}…{stop - 1}, "
                             f"but only {len(self._commands)} were recorded; call record_command() after every step")
        return True

    def _next_step_inputs(self) -> tuple:
        """The world-model inputs of the step that extends the rollout by one."""
        k = self._anchor_step + len(self._rollout) - 1
        state, (h, c) = self._rollout[-1]
        prev_command = self._commands[k - 1] if k > 0 else np.zeros(COMMAND_DIM)
        return (state, self._commands[k], prev_command, self._context[k], k - self._anchor_step,
                self._proprio[k + 1], h, c)


def _stacked(rows: list[np.ndarray], width: int) -> np.ndarray:
    """Equal vectors as one (n, width) array; (0, width) for none."""
    return np.stack(rows) if rows else np.zeros((0, width))


def share_snapshots(estimators: list) -> None:
    """Let the world-model estimators whose weight snapshots are equal share one object again (as before their
    state was saved and loaded), so that ``estimate_batch`` runs their steps as one batch."""
    kept: list[NumpyWorldModel] = []
    for e in estimators:
        if isinstance(e, WorldModelEstimator) and isinstance(e._net, NumpyWorldModel):
            e._net = next((net for net in kept if _same_weights(net, e._net)), e._net)
            if e._net not in kept:
                kept.append(e._net)


def _same_weights(a: NumpyWorldModel, b: NumpyWorldModel) -> bool:
    return a is b or all(np.array_equal(getattr(a, k), getattr(b, k)) for k in NumpyWorldModel.FIELDS)


def estimate_batch(estimators: list[WorldModelEstimator], observations: list[dict]) -> list[np.ndarray]:
    """``[e.estimate(o) for e, o in zip(estimators, observations)]``, bit for bit, with the world-model steps of
    all of them run as batches (``NumpyWorldModel.step`` on (B, ·) arrays): a trainer's N simulations each need
    one to three steps per control step, and a step of one rollout is mostly NumPy call overhead."""
    steps, captures = zip(*[e._record(o) for e, o in zip(estimators, observations)])
    packets = [np.asarray(o["packet"], dtype=float) for o in observations]
    newer = [k for k, (e, capture) in enumerate(zip(estimators, captures)) if capture > e._anchor_step]
    _extend([(estimators[k], captures[k]) for k in newer])  # bridge the lost frames up to the newer packet …
    for k in newer:  # … which takes the bridged recurrent state and becomes the anchor
        e = estimators[k]
        _, recurrent = e._rollout[captures[k] - e._anchor_step]
        e._anchor_step, e._rollout = captures[k], [(packets[k], recurrent)]
    stale = [k for k in range(len(estimators)) if steps[k] != captures[k]]
    _extend([(estimators[k], steps[k]) for k in stale])
    return [estimators[k]._rollout[steps[k] - estimators[k]._anchor_step][0] if steps[k] != captures[k]
            else spaces.complete_with_proprio(packets[k], estimators[k]._proprio[steps[k]])
            for k in range(len(estimators))]


def _extend(requests: list[tuple[WorldModelEstimator, int]]) -> None:
    """Extend each estimator's rollout to its stop step, one batched world-model step per round for all the
    estimators that share a weight snapshot and still need one."""
    pending = [(e, stop) for e, stop in requests if e._needs_step(stop)]
    while pending:
        groups: dict[int, list[WorldModelEstimator]] = {}
        for e, _ in pending:
            groups.setdefault(id(e._net), []).append(e)
        for group in groups.values():
            inputs = [e._next_step_inputs() for e in group]
            if len(group) == 1:  # one rollout (every step of a deployed agent): its vectors, no stacking
                *vectors, h, c = inputs[0]
                group[0]._rollout.append(group[0]._net.step(*vectors, (h, c)))
                continue
            states, commands, prev, contexts, ages, proprio, h, c = (
                [row[j] for row in inputs] if j == 4 else np.stack([row[j] for row in inputs]) for j in range(8))
            next_states, (h, c) = group[0]._net.step(states, commands, prev, contexts, ages, proprio, (h, c))
            for k, e in enumerate(group):
                e._rollout.append((next_states[k], (h[k], c[k])))
        pending = [(e, stop) for e, stop in pending if e._needs_step(stop)]


