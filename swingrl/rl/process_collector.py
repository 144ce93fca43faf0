"""Rollout collection in worker processes (``swingrl train --workers K``): the simulations split into K shares, each
decided, stepped and posted by a process of its own, so every core runs physics *and* Python at once.

Why processes: the in-process collector leaves a core idle while its one thread runs the agents, the policy and the
env's bookkeeping, and threads cannot fill it (``--pipeline``): that work is Python, and Python threads take turns
on the GIL. Here each worker runs an ordinary :class:`~swingrl.rl.collector.RolloutCollector` over its share, with
MuJoCo and torch on one thread each; the main process keeps what a run has once — the curriculum, the PPO and
world-model updates, the world model's replay, the step count — and the rollout buffer, which the workers' shares
fill column by column.

Each rollout starts by sending every worker the current weights (actor, critic, world model) and the curriculum's
position; it ends with every worker's share of the buffer and its finished episodes (``EpisodeEnd``), which the main
process records in the order the in-process collector does (by step, then simulation), at the step count it would
have had. Two things differ from the in-process collector, and neither makes a run less of a pure function of its
config and seed:

* each worker samples its residuals from a generator of its own, seeded from the run's seed and the worker's index
  (the in-process collector draws one generator's noise for all simulations), so the bits differ from it;
* a ramp advance reaches new episodes at the next rollout (at most ``num_steps`` control steps later), not at
  once: the gate's decision needs every worker's episodes of the rollout.

A worker that raises, or dies, is one line (``CollectorError``), never a hang; workers ignore Ctrl-C (the main
process stops them) and exit when the main process does.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import time
import traceback
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from swingrl.agents.methods import METHODS
from swingrl.rl.actor import ResidualActor
from swingrl.rl.collector import (RECENT_EPISODES, RolloutCollector, record_episode_end, rolling_statistics,
                                  training_agent)
from swingrl.rl.curriculum import Curriculum
from swingrl.rl.online_world_model import OnlineWorldModel
from swingrl.rl.policy import Critic
from swingrl.rl.storage import ROLLOUT_FIELDS, RolloutBuffer
from swingrl.rl.validation import numpy_state, world_model_parts
from swingrl.rl.world_model_network import WorldModel
from swingrl.wm_data import RNG_STREAMS

REPLY_TIMEOUT_S = 600.0  # no rollout of a worker's share takes this long: a worker this late is stuck


class CollectorError(RuntimeError):
    """A collector worker failed or died: one line says which and why; ``detail`` holds a failed worker's
    traceback (empty for one that died)."""

    def __init__(self, message: str, detail: str = ""):
        super().__init__(message)
        self.detail = detail


def _torch(state: dict) -> dict:
    return {k: torch.from_numpy(v) for k, v in state.items()}


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker builds its share from: the run's config (after the trainer's own changes to it), the
    schedule, its index and simulations, its MuJoCo threads. Small: the process start writes it to the worker's
    pipe, and a write larger than the pipe would wait for the worker's imports (the weights follow it)."""

    cfg: object  # rl.train.TrainConfig (not imported: train imports this module)
    curriculum: Curriculum
    index: int
    num_sims: int
    threads: int


class _Worker:
    """A worker process's share: its own collector, networks, generator, episode seeds and world-model copy."""

    def __init__(self, spec: WorkerSpec, world_model: dict | None):
        """``world_model``: the online world model's parts (None without one)."""
        self.cfg = cfg = spec.cfg
        torch.set_num_threads(1)
        self.method = METHODS[cfg.method]
        self.curriculum = spec.curriculum
        self.actor, self.critic = ResidualActor(cfg.policy), Critic(cfg.policy)
        streams = [cfg.seed, RNG_STREAMS["rl_worker"], spec.index]
        self.generator = torch.Generator().manual_seed(int(np.random.default_rng(streams).integers(2**62)))
        self.data_rng = np.random.default_rng([*streams, 1])  # its episode sets' seeds
        self.online = None
        if world_model is not None:
            parts = world_model
            model = WorldModel.from_parts(parts["config"], parts["normalisation"], _torch(parts["weights"]))
            model.weights_version = parts["version"]
            self.online = OnlineWorldModel(model, cfg.world_model, spec.num_sims, self.data_rng)  # recording only
        self.collector = RolloutCollector(
            cfg.env, spec.num_sims, spec.threads, cfg.policy.window, self.curriculum, self.actor, self.critic,
            self.generator, self.data_rng, self.online, self._make_agent)
        self.collector.deferred = []
        self.buffer = RolloutBuffer(cfg.num_steps, spec.num_sims, cfg.policy.window, action_dim=cfg.policy.action_dim)

    def _make_agent(self):
        uses_world_model = self.collector.uses_world_model()
        return training_agent(self.cfg.env, self.method, self.online.model if uses_world_model else None,
                              self.cfg.policy.descent_command)

    def _take(self, position: tuple[int, int], weights: dict) -> None:
        """The main process's curriculum position and weights."""
        self.curriculum.stage_index, self.curriculum.position_index = position
        self.actor.load_state_dict(_torch(weights["actor"]))
        self.critic.load_state_dict(_torch(weights["critic"]))
        if "world_model" in weights:
            model = self.online.model
            if model.weights_version != weights["world_model_version"]:
                model.load_state_dict(_torch(weights["world_model"]))
                model.weights_version = weights["world_model_version"]

    def start(self, position: tuple[int, int], weights: dict) -> None:
        self._take(position, weights)
        self.collector.start_episodes()

    def collect(self, num_steps: int, position: tuple[int, int], weights: dict) -> dict:
        self._take(position, weights)
        level = self.curriculum.level()
        for group in self.collector.groups:
            if group.env.level != level:  # the ramp advanced in the last rollout: new episodes take its level
                group.env.set_level(level)
        before = dict(self.collector.timings)
        self.collector.deferred.clear()
        began = time.time()
        self.collector.collect(self.buffer, num_steps)
        return {"rollout": {name: getattr(self.buffer, name).numpy().copy() for name in ROLLOUT_FIELDS},
                "ends": list(self.collector.deferred), "wall": (began, time.time()),
                "timings": {k: v - before[k] for k, v in self.collector.timings.items()}}

    def state_dict(self, position: tuple[int, int], weights: dict) -> dict:
        """With the main process's current weights taken first: an episode that began with older world-model
        weights then saves them with it, as in process."""
        self._take(position, weights)
        return {"collector": self.collector.state_dict(), "generator": self.generator.get_state().numpy().copy(),
                "data_rng": self.data_rng.bit_generator.state,
                "recording": None if self.online is None else [r.state_dict() for r in self.online.recording]}

    def load_state_dict(self, state: dict, position: tuple[int, int], weights: dict) -> None:
        self._take(position, weights)
        self.generator.set_state(torch.from_numpy(np.asarray(state["generator"], dtype=np.uint8)))
        self.data_rng.bit_generator.state = state["data_rng"]
        if self.online is not None:
            for recorder, saved in zip(self.online.recording, state["recording"], strict=True):
                recorder.load_state_dict(saved)
        self.collector.load_state_dict(state["collector"])


def _serve(conn, spec: WorkerSpec) -> None:
    """A worker process: build the share, then answer the main process's calls until it closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle (ignored since the start)
    try:
        worker = _Worker(spec, conn.recv())
    except BaseException as err:  # noqa: BLE001 — reported to the main process, which raises it
        conn.send(("error", f"{type(err).__name__}: {err}", traceback.format_exc()))
        return
    conn.send(("ok", None, ""))
    while True:
        try:
            name, args = conn.recv()
        except (EOFError, OSError):  # the main process went away
            return
        if name == "close":
            return
        try:
            conn.send(("ok", getattr(worker, name)(*args), ""))
        except BaseException as err:  # noqa: BLE001
            conn.send(("error", f"{type(err).__name__}: {err}", traceback.format_exc()))


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while a worker process is started: an ignored signal stays ignored through the exec, so the
    worker ignores a Ctrl-C from its first instruction, through the seconds it spends importing, until ``_serve``
    ignores it for good. (A Ctrl-C in the few milliseconds of the start itself is lost: press it again.)"""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _Handle:
    """The main process's end of one worker."""

    def __init__(self, context, spec: WorkerSpec, columns: slice):
        self.index, self.columns = spec.index, columns
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, spec), name=f"swingrl-collector-{spec.index}",
                                       daemon=True)
        with _sigint_ignored():
            self.process.start()
        child.close()  # only the worker holds its end now: its death is an EOF here

    def call(self, name: str, *args) -> None:
        self.call_raw((name, args))

    def call_raw(self, message) -> None:
        try:
            self.conn.send(message)
        except (BrokenPipeError, OSError):
            raise self._died() from None

    def reply(self):
        try:
            if not self.conn.poll(REPLY_TIMEOUT_S):
                raise CollectorError(f"collector worker {self.index} gave no answer in {REPLY_TIMEOUT_S:.0f} s")
            status, value, trace = self.conn.recv()
        except (EOFError, OSError):
            raise self._died() from None
        if status != "ok":
            raise CollectorError(f"collector worker {self.index} failed: {value}", trace)
        return value

    def _died(self) -> CollectorError:
        self.process.join(5.0)
        return CollectorError(f"collector worker {self.index} exited (exit code {self.process.exitcode})")

    def close(self) -> None:
        try:
            self.conn.send(("close", ()))
        except (BrokenPipeError, OSError):
            pass
        self.process.join(10.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(5.0)
        self.conn.close()


class ProcessCollector:
    """The collector of ``Trainer`` with ``--workers K`` (K ≥ 1): the interface of
    :class:`~swingrl.rl.collector.RolloutCollector`, the simulations in K worker processes (module docstring)."""

    def __init__(self, cfg, curriculum: Curriculum, actor: ResidualActor, critic: Critic,
                 online: OnlineWorldModel | None, workers: int):
        if not 1 <= workers <= cfg.num_envs:
            raise ValueError(f"--workers must be between 1 and --num-envs ({cfg.num_envs}), got {workers}")
        self.curriculum, self.actor, self.critic, self.online = curriculum, actor, critic, online
        self.num_envs = cfg.num_envs
        self.total_steps = 0
        self.recent = deque(maxlen=RECENT_EPISODES)
        self.timings = dict.fromkeys(("simulation", "agents", "policy"), 0.0)
        bounds = np.linspace(0, cfg.num_envs, workers + 1).round().astype(int).tolist()
        world_model = None
        if online is not None:
            world_model = {**world_model_parts(online.model), "version": online.model.weights_version}
        context = multiprocessing.get_context("spawn")  # no fork of a process with MuJoCo's and torch's threads
        self._workers: list[_Handle] = []
        try:
            for index, (a, b) in enumerate(zip(bounds, bounds[1:])):
                spec = WorkerSpec(cfg, curriculum, index, b - a, max(1, cfg.threads // workers))
                self._workers.append(_Handle(context, spec, slice(a, b)))
            for worker in self._workers:  # once all have started: each read waits for that worker's imports
                worker.call_raw(world_model)
            for worker in self._workers:
                worker.reply()  # built
        except BaseException:
            self.close()
            raise

    def uses_world_model(self) -> bool:
        return self.online is not None and self.curriculum.stage.world_model

    def _position(self) -> tuple[int, int]:
        return self.curriculum.stage_index, self.curriculum.position_index

    def _weights(self) -> dict:
        weights = {"actor": numpy_state(self.actor.state_dict()), "critic": numpy_state(self.critic.state_dict())}
        if self.online is not None:
            weights["world_model"] = numpy_state(self.online.model.state_dict())
            weights["world_model_version"] = self.online.model.weights_version
        return weights

    def _all(self, name: str, *args) -> list:
        for worker in self._workers:
            worker.call(name, *args)
        return [worker.reply() for worker in self._workers]

    def start_episodes(self) -> None:
        """Fresh agents and episodes of the current level in every worker."""
        if self.online is not None:
            self.online.restart()
        self._all("start", self._position(), self._weights())

    def collect(self, buffer: RolloutBuffer, num_steps: int) -> None:
        """Every worker's ``num_steps`` steps into its columns of ``buffer``; then its finished episodes recorded in
        the order, and at the step counts, of the in-process collector."""
        results = self._all("collect", num_steps, self._position(), self._weights())
        buffer.clear()
        ends = []
        for worker, result in zip(self._workers, results):
            buffer.put_columns(worker.columns, {k: torch.from_numpy(v) for k, v in result["rollout"].items()})
            ends += [(end.step, worker.columns.start + end.sim, end) for end in result["ends"]]
        buffer.step = buffer.num_steps
        for step, sim, end in sorted(ends, key=lambda e: e[:2]):
            end.sim = sim
            record_episode_end(end, self.curriculum, self.recent, self.online, self.total_steps + step * self.num_envs)
        self.total_steps += num_steps * self.num_envs
        self.last_walls = [result["wall"] for result in results]  # when each worker collected (tests)
        for key in self.timings:  # the workers run side by side: each one's share of the same wall time
            self.timings[key] += float(np.mean([result["timings"][key] for result in results]))

    def rolling(self) -> dict[str, float]:
        return rolling_statistics(self.recent)

    def state_dict(self) -> dict:
        return {"workers": self._all("state_dict", self._position(), self._weights()), "recent": list(self.recent), "timings": dict(self.timings)}

    def load_state_dict(self, state: dict) -> None:
        """After the curriculum and the world model are restored."""
        if len(state.get("workers", ())) != len(self._workers):
            raise ValueError(f"the checkpoint's collector ran {len(state.get('workers', ()))} worker processes, "
                             f"this one runs {len(self._workers)} (--workers must match)")
        position, weights = self._position(), self._weights()
        for worker, saved in zip(self._workers, state["workers"]):
            worker.call("load_state_dict", saved, position, weights)
        for worker in self._workers:
            worker.reply()
        self.recent = deque((tuple(r) for r in state["recent"]), maxlen=RECENT_EPISODES)
        self.timings = dict(state["timings"])

    def close(self) -> None:
        for worker in self._workers:
            worker.close()
        self._workers = []
