"""The trainer's periodic validation: the deployed policy on the first episodes of the VALIDATION range.

Every ``validate_every`` iterations ``swingrl train`` plays ``validation_episodes`` episodes of
``validation_level`` with what it would ship at that moment: the squashed-mean actor (``ResidualPolicy``) and,
in a stage with a world model, the current world model as the estimator. A row of ``validation.jsonl`` is a pure
function of a :class:`Snapshot` of those weights.

The episodes feed nothing back into training, so they need not hold it up. With ``background=True`` the
snapshot goes to one worker process running at the lowest CPU priority (nice 19): it gets the core that the
trainer leaves idle while its single-threaded parts run (agents, policy, bookkeeping beside an idle MuJoCo
pool) and yields to the physics threads otherwise. On 2 cores this takes the validation's ~5 s per row off the
run's wall time. Rows are written in submission order when they arrive. A checkpoint does not wait for the ones
still out: it keeps their snapshots (:meth:`Validator.outstanding`), and a resume submits again those whose rows
the log lacks, so a run killed at any moment neither misses nor repeats a row; the run waits for all of them at
its end.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import signal
import subprocess
import sys
import threading
import traceback
from dataclasses import asdict, dataclass

import numpy as np
import torch

from swingrl.episodes import VALIDATION
from swingrl.rl.checkpoint import config_from_dict, config_to_dict
from swingrl.sim.core import EnvConfig

_BACKGROUND_NICE = 19


@dataclass(frozen=True)
class Snapshot:
    """What one validation row depends on; weights as NumPy arrays (plain pickles, no torch shared memory)."""

    step: int
    iteration: int
    method: str
    level: str
    episodes: int
    env: EnvConfig
    policy_config: dict
    actor: dict[str, np.ndarray]
    world_model: dict | None  # {"config", "normalisation", "weights"}, or None: hold-last

    @classmethod
    def of(cls, trainer, world_model: bool) -> "Snapshot":
        """The trainer's current actor, and its world model if ``world_model`` (the current stage uses one)."""
        cfg = trainer.cfg
        wm = None
        if world_model:
            wm = world_model_parts(trainer.world_model)
        return cls(trainer.total_steps, trainer.iteration, cfg.method, cfg.validation_level,
                   cfg.validation_episodes, cfg.env, cfg.policy.to_dict(), numpy_state(trainer.actor.state_dict()), wm)

    def state_dict(self) -> dict:
        """Plain data for a checkpoint: the fields, with the env config as a dict."""
        return {**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}, "env": config_to_dict(self.env)}

    @classmethod
    def from_state_dict(cls, state: dict) -> "Snapshot":
        return cls(**{**state, "env": config_from_dict(EnvConfig, state["env"])})


def numpy_state(state: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    """A torch state dict as NumPy copies (for another process, or a checkpoint's plain data)."""
    return {k: v.detach().cpu().numpy().copy() for k, v in state.items()}


def world_model_parts(model) -> dict:
    """A world model as plain data: config, normalisation and weights (``WorldModel.from_parts`` rebuilds it)."""
    return {"config": asdict(model.config), "normalisation": asdict(model.normalisation),
            "weights": numpy_state(model.state_dict())}


def validate(snapshot: Snapshot) -> dict:
    """Play the snapshot's validation episodes; the row ``validation.jsonl`` gets."""
    from swingrl.agents.methods import METHODS, assemble
    from swingrl.agents.residual import NumpyActor, PolicyConfig
    from swingrl.agents.world_model import step_model
    from swingrl.eval.metrics import EpisodeRecord
    from swingrl.rollout import play
    from swingrl.sim.env import HoistEnv

    actor = NumpyActor(PolicyConfig.from_dict(snapshot.policy_config), snapshot.actor)  # the deployed networks
    model = None
    if snapshot.world_model is not None:
        wm = snapshot.world_model
        model = step_model(wm["config"], wm["normalisation"], wm["weights"])

    env = HoistEnv(snapshot.level, config=snapshot.env)
    strict, broad, seconds = [], [], []
    try:
        for episode in VALIDATION.indices(snapshot.episodes):
            method = METHODS[snapshot.method]
            agent = assemble(snapshot.env, model, actor, kinematic_height=model is not None and method.height ==
                             "kinematic", envelope=method.envelope if actor.cfg.descent_command else None)
            outcome = EpisodeRecord.from_log(play(env, agent, episode, seed=0), snapshot.method)
            strict.append(outcome.success_strict)
            broad.append(outcome.success_broad)
            if outcome.time_to_seat is not None:
                seconds.append(outcome.time_to_seat)
    finally:
        env.close()
    return {"step": snapshot.step, "iteration": snapshot.iteration, "level": snapshot.level,
            "episodes": len(strict), "success_strict": float(np.mean(strict)),
            "success_broad": float(np.mean(broad)),
            "time_to_seat_median_s": float(np.median(seconds)) if seconds else None}


class ValidationError(RuntimeError):
    """A validation failed (in the worker, or the worker died)."""


class Validator:
    """Runs :func:`validate` on submitted snapshots, in a background worker or inline; rows in submission order.

    The worker is ``python -m swingrl.rl.validation``, fed pickled snapshots on its stdin; it answers on a pipe
    of its own (its stdout goes to the trainer's stderr, so nothing a library prints can garble a reply). A
    subprocess rather than a multiprocessing pool: a spawned pool worker re-imports the caller's ``__main__``,
    which a script calling ``train()`` at top level would run again. The worker ends when its stdin closes, the
    trainer's exit (even a kill -9) included."""

    def __init__(self, background: bool):
        self.submitted = self.received = 0
        self.rows: list[dict] = []  # done, not yet handed out by finished()
        self.waiting: list[Snapshot] = []  # submitted, row not yet handed out (oldest first)
        self.worker = None
        if background:
            read_end, write_end = os.pipe()
            self.worker = subprocess.Popen([sys.executable, "-m", "swingrl.rl.validation", str(write_end)],
                                           stdin=subprocess.PIPE, stdout=sys.stderr.fileno() if _has_fd(sys.stderr)
                                           else None, pass_fds=(write_end,))
            os.close(write_end)
            self.replies = os.fdopen(read_end, "rb")
            self.arrived: list = []
            self.lock = threading.Condition()
            threading.Thread(target=self._read_replies, daemon=True).start()

    def submit(self, snapshot: Snapshot) -> None:
        self.submitted += 1
        self.waiting.append(snapshot)
        if self.worker is None:
            self.rows.append(validate(snapshot))
            return
        try:
            pickle.dump(snapshot, self.worker.stdin)
            self.worker.stdin.flush()
        except (BrokenPipeError, OSError):
            raise ValidationError(self._death()) from None

    def finished(self, wait: bool = False) -> list[dict]:
        """The rows done so far, oldest first (all rows submitted, once done, if ``wait``)."""
        if self.worker is not None:
            with self.lock:
                if wait:
                    self.lock.wait_for(lambda: len(self.arrived) + self.received == self.submitted
                                       or self.arrived[-1:] == [None])
                replies, self.arrived = self.arrived, []
            for reply in replies:
                if reply is None:
                    raise ValidationError(self._death())
                kind, value = reply
                if kind == "error":
                    raise ValidationError(f"validation failed in the worker: {value}")
                self.rows.append(value)
                self.received += 1
        rows, self.rows = self.rows, []
        del self.waiting[:len(rows)]
        return rows

    def outstanding(self) -> list[Snapshot]:
        """The snapshots whose rows :meth:`finished` has not handed out yet (for a checkpoint to keep)."""
        return list(self.waiting)

    def close(self) -> None:
        if self.worker is not None:
            try:
                self.worker.stdin.close()  # the worker ends after the snapshot it is playing
            except BrokenPipeError:  # it died with a snapshot unsent: submit() or finished() has said so
                pass
            self.worker = None

    def _read_replies(self) -> None:
        while True:
            try:
                reply = pickle.load(self.replies)
            except (EOFError, OSError, pickle.UnpicklingError):
                reply = None  # the worker ended: after close(), or it died
            with self.lock:
                self.arrived.append(reply)
                self.lock.notify_all()
            if reply is None:
                return

    def _death(self) -> str:
        code = self.worker.wait() if self.worker is not None else None
        return f"the validation worker process died (exit status {code}: killed, or a crash in native code)"


def _has_fd(stream) -> bool:
    try:
        stream.fileno()
        return True
    except (AttributeError, OSError, ValueError):  # pytest's capture, a notebook: no real descriptor
        return False


def _serve(reply_fd: int) -> None:
    """The worker: play every snapshot arriving on stdin, answer each on ``reply_fd``; end at EOF."""
    os.nice(_BACKGROUND_NICE)
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's: it closes our stdin
    while True:
        try:
            snapshot = pickle.load(sys.stdin.buffer)
        except (EOFError, pickle.UnpicklingError):  # stdin closed, or the trainer died in the middle of a snapshot
            return
        try:
            reply = ("row", validate(snapshot))
        except Exception as err:  # reported by the trainer, which stops the run
            reply = ("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
        data = memoryview(pickle.dumps(reply))
        try:  # plain writes, no buffered file: nothing is left to flush into the pipe at exit
            while data:
                data = data[os.write(reply_fd, data):]
        except BrokenPipeError:  # the trainer is gone: nobody is left to answer
            return


if __name__ == "__main__":
    _serve(int(sys.argv[1]))
