"""Where episodes run: the local process pool (the default) or Ray tasks, behind one small interface.

A backend takes the episode tasks of an evaluation and yields ``(record, trace)`` as episodes finish, in any
order; :mod:`swingrl.eval.evaluate` writes them to disk and owns everything else (keys, resume, summaries). An
episode is a pure function of its key, and each backend plays it the same way (:class:`EpisodePlayer`: one HoistEnv
per level, reused, and a fresh agent per episode), so the records do not depend on the backend: a Ray run's
``episodes.jsonl`` holds the local run's lines byte for byte (in the order episodes finished).

Ray is an optional extra (``pip install -e ".[ray]"``); ``ray_available()`` says whether it is installed, and
asking for the Ray backend without it is a ValueError saying how to install it.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator, Literal, Protocol

from swingrl.eval.metrics import EpisodeRecord, EpisodeTrace
from swingrl.levels import Level
from swingrl.options import MaybeInt, MaybeStr

if TYPE_CHECKING:  # the heavy imports (MuJoCo, torch) happen in the workers, where episodes are played
    from swingrl.agents.base import Agent
    from swingrl.sim.env import HoistEnv

BackendName = Literal["local", "ray"]
AgentFactory = Callable[[str, Level], "Agent"]  # (method name, level) -> a fresh agent; unknown name: ValueError
Result = tuple[EpisodeRecord, EpisodeTrace | None]
RAY_INSTALL_HINT = 'the Ray backend needs Ray, which is not installed: pip install -e ".[ray]"'


class EpisodeError(RuntimeError):
    """An episode failed in a worker (raised, or the worker died); the message names (method, level, episode)."""


@dataclass(frozen=True)
class EpisodeTask:
    method: str
    level: Level
    episode: int
    seed: int
    trace: bool
    robot: str = "gantry"  # sim.config.EndEffectorName: what carries the payload

    @property
    def name(self) -> str:
        robot = "" if self.robot == "gantry" else f", {self.robot}"
        return f"{self.method} on {self.level.name}, episode {self.episode} (seed {self.seed}{robot})"


def run_episode(env: "HoistEnv", agent: "Agent", method: str, episode: int, seed: int,
                trace: bool = False) -> Result:
    """Play one paired episode to its end (``rollout.play``); the record and the trace are views of its log."""
    from swingrl.rollout import play

    log = play(env, agent, episode, seed)
    return EpisodeRecord.from_log(log, method), (EpisodeTrace.from_log(log, method) if trace else None)


class EpisodePlayer:
    """Per-process state of any backend's worker: one HoistEnv per level (building a MuJoCo batch is not free),
    and a fresh agent per episode, so an episode's result never depends on which episodes the process played
    before.

    With a ``playing_dir``, the player keeps the episode's name in ``playing_dir/<pid>`` while it plays: a local
    pool worker that dies (a segfault in native code, an OOM kill) cannot report, and this file is how the parent
    names its episode."""

    def __init__(self, playing_dir: Path | None = None):
        self.envs: dict[tuple[Level, str], "HoistEnv"] = {}
        self.playing = None if playing_dir is None else playing_dir / str(os.getpid())

    def run(self, factory: AgentFactory, task: EpisodeTask) -> Result:
        from swingrl.sim.config import EnvConfig
        from swingrl.sim.env import HoistEnv

        if self.playing is not None:
            self.playing.write_text(task.name)
        try:
            key = (task.level, task.robot)
            if key not in self.envs:
                config = EnvConfig(end_effector=task.robot).for_level(task.level)  # a level may set its horizon
                self.envs[key] = HoistEnv(task.level, config=config)
            agent = factory(task.method, task.level)
            _one_torch_thread()
            return run_episode(self.envs[key], agent, task.method, task.episode, task.seed, task.trace)
        except Exception as err:  # re-raised with the episode's name; the parent stops the run
            raise EpisodeError(f"{task.name} failed: {type(err).__name__}: {err}\n"
                               f"--- worker traceback ---\n{traceback.format_exc()}") from None
        finally:
            if self.playing is not None:
                self.playing.unlink(missing_ok=True)


def _one_torch_thread() -> None:
    """There is one worker per core already: if a learned agent has loaded torch, its intra-op thread pool would
    oversubscribe the cores."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


class Backend(Protocol):
    def episodes(self, tasks: list[EpisodeTask], factory: AgentFactory,
                 out: Path) -> AbstractContextManager[Iterator[Result]]:
        """A context manager yielding an iterator of results as episodes finish; leaving it early (an error in
        the consumer, Ctrl-C) drops the episodes not yet started."""
        ...


# ---------------------------------------------------------------------------------------------- local pool
_player: EpisodePlayer | None = None
_factory: AgentFactory | None = None


def _init_pool_worker(factory: AgentFactory, parent_pid: int, playing_dir: Path) -> None:
    global _player, _factory
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the pool
    threading.Thread(target=_exit_when_orphaned, args=(parent_pid,), daemon=True).start()
    _player, _factory = EpisodePlayer(playing_dir), factory


def _exit_when_orphaned(parent_pid: int) -> None:
    """A parent killed with -9 cannot stop its pool; without this its workers would wait on the queue forever."""
    while os.getppid() == parent_pid:
        time.sleep(1.0)
    os._exit(1)


def _run_pool_task(task: EpisodeTask) -> Result:
    return _player.run(_factory, task)


@dataclass(frozen=True)
class LocalBackend:
    """A process pool on this machine, one worker per core by default.

    A process pool executor rather than ``multiprocessing.Pool``: a worker that dies (segfault, OOM kill, a
    failing initializer) breaks the run with ``BrokenProcessPool`` instead of hanging it, and the run stops
    with an EpisodeError naming the episodes the pool's workers were playing."""

    workers: MaybeInt = None

    @contextmanager
    def episodes(self, tasks: list[EpisodeTask], factory: AgentFactory, out: Path) -> Iterator[Iterator[Result]]:
        context = multiprocessing.get_context("spawn")  # no fork of a parent that may hold torch/MuJoCo threads
        workers = max(1, min(self.workers or os.cpu_count() or 1, len(tasks)))
        playing_dir = out / ".playing"
        shutil.rmtree(playing_dir, ignore_errors=True)
        playing_dir.mkdir()
        try:
            with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_pool_worker,
                                     initargs=(factory, os.getpid(), playing_dir)) as pool:
                futures = {pool.submit(_run_pool_task, task) for task in tasks}

                def results() -> Iterator[Result]:
                    for future in as_completed(futures):
                        futures.discard(future)  # hold no finished results in memory
                        yield future.result()

                try:
                    yield results()
                except BrokenProcessPool:
                    playing = _episodes_playing(playing_dir)
                    raise EpisodeError(
                        f"a worker process died (a crash in native code, or killed) while playing "
                        f"{'; '.join(playing) or 'an episode'}" + (" (one of them died; --workers 1 tells which)"
                                                                    if len(playing) > 1 else "")) from None
                except BaseException:  # an episode failed or Ctrl-C: drop the queued episodes, let running ones end
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
        finally:
            shutil.rmtree(playing_dir, ignore_errors=True)


def _episodes_playing(playing_dir: Path) -> list[str]:
    names = []
    for path in sorted(playing_dir.iterdir()):
        try:
            names.append(path.read_text())
        except FileNotFoundError:  # that worker finished its episode meanwhile
            pass
    return names


# ---------------------------------------------------------------------------------------------- Ray
def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


def require_ray():
    """The ray module, or a ValueError saying how to install it (a user error: one line from the CLI)."""
    if not ray_available():
        raise ValueError(RAY_INSTALL_HINT)
    import ray

    return ray


_joined: set[str] = set()  # addresses whose probe succeeded in this process
RAY_CONNECT_TIMEOUT_S = 60.0  # how long joining the cluster at --address may take before it counts as down


def check_ray_address(address: str, timeout_s: float | None = None) -> None:
    """ValueError unless a Ray driver joins the cluster at ``address`` within ``timeout_s``. ray.init can wait
    without end for a head that never answers (seen behind a proxy that accepts every connection), so a throwaway
    process joins first and is killed at the deadline; this process joins only once that worked."""
    if address in _joined:  # reproduce builds a backend per experiment: probe a cluster once per process
        return
    timeout_s = RAY_CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    probe = f"import ray; ray.init(address={address!r}, log_to_driver=False); ray.shutdown()"
    try:
        joined = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise ValueError(f"no Ray cluster answered at --address {address} within {timeout_s:g} s; "
                         "start one with `ray start --head` or check the address") from None
    if joined.returncode != 0:
        reason = (joined.stderr.strip().splitlines() or [f"exit code {joined.returncode}"])[-1]
        raise ValueError(f"cannot join a Ray cluster at --address {address}: {reason}")
    _joined.add(address)


def init_ray(address: str | None, num_cpus: int | None = None):
    """Connect to the cluster at ``address`` (e.g. ``auto`` or ``ray://head:10001``), or start a local Ray
    instance with ``num_cpus`` CPUs; a Ray already initialised in this process is used as it is. Workers of a
    local instance get this process's import path, so an uninstalled checkout (PYTHONPATH) works too."""
    ray = require_ray()
    if not ray.is_initialized():
        paths = [p for p in sys.path if p and Path(p).is_dir()]
        runtime_env = {"env_vars": {"PYTHONPATH": os.pathsep.join(paths), "OMP_NUM_THREADS": "1"}}
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


_ray_player: EpisodePlayer | None = None  # per Ray worker process, built at its first episode


def _ray_play(factory: AgentFactory, task: EpisodeTask) -> Result:
    global _ray_player
    if _ray_player is None:
        _ray_player = EpisodePlayer()
    return _ray_player.run(factory, task)


@dataclass(frozen=True)
class RayBackend:
    """Episodes as Ray tasks (one CPU each) on the cluster at ``address``, or on a local Ray instance with
    ``workers`` CPUs. Records come back to this process, which writes them as the local backend does."""

    address: MaybeStr = None
    workers: MaybeInt = None

    @contextmanager
    def episodes(self, tasks: list[EpisodeTask], factory: AgentFactory, out: Path) -> Iterator[Iterator[Result]]:
        ray = init_ray(self.address, self.workers)
        play = ray.remote(num_cpus=1, max_retries=0)(_ray_play)
        factory_ref = ray.put(factory)
        pending = {play.remote(factory_ref, task): task for task in tasks}

        def results() -> Iterator[Result]:
            while pending:
                (done,), _ = ray.wait(list(pending), num_returns=1)
                task = pending.pop(done)
                try:
                    yield ray.get(done)
                except ray.exceptions.RayTaskError as err:
                    cause = getattr(err, "cause", None)
                    raise EpisodeError(str(cause) if isinstance(cause, EpisodeError)
                                       else f"{task.name} failed on Ray: {err}") from None
                except ray.exceptions.RayError as err:  # a worker died, the node was lost, …
                    raise EpisodeError(f"a Ray worker was lost while playing {task.name}: "
                                       f"{type(err).__name__}: {err}") from None

        try:
            yield results()
        finally:  # done, an episode failed, or Ctrl-C: nothing keeps running on the cluster
            for ref in pending:
                ray.cancel(ref, force=True)


def make_backend(name: BackendName, workers: int | None = None, address: str | None = None) -> Backend:
    """The backend named ``name``; an ``address`` is for Ray only, and Ray must be installed to be asked for."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is the Ray cluster's; it needs --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        require_ray()
        if address is not None:
            check_ray_address(address)  # before any work starts, and within a deadline
        return RayBackend(address, workers)
    raise ValueError(f"unknown backend {name!r}; valid backends are local, ray")
