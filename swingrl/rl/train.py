"""`swingrl train`: the residual PPO trainer with the performance-gated two-stage curriculum (paper Sec. III-D, IV-B).

One iteration: N simulations of a :class:`~swingrl.sim.vector.HoistVectorEnv` play ``num_steps`` control steps
each. Per step every simulation's agent (estimator + anti-swing prior) prepares ŝ_t, u_base, a_base and o_t; the
LSTM actor reads the latest W o_t of all N at once and samples a squashed-Gaussian residual; a = G(u_base + a_res)
is executed. Then PPO updates actor and critic (``rl.ppo``), and in stage 2 the world model takes gradient steps
on the policy's own recent episodes with its own optimiser (no PPO gradient reaches it; the estimators pick up
the new weights at their next episode). Finished episodes feed the curriculum's gate (``rl.curriculum``).

Resume: every ``checkpoint_minutes`` (and at each stage end) the trainer writes ``OUT/checkpoint/``
(``rl.checkpoint``: data only, SHA-256 of every file): the networks and optimisers, the config as a dict, and
every part's ``state_dict()`` — the curriculum, the random generators, the agents' estimator and controller
state and, per simulation, the episode it is playing and the commands executed so far. ``--resume`` rebuilds each
simulation by replaying those commands (an episode is a pure function of its key and its commands), so a resumed
run takes exactly the updates an uninterrupted one would have taken from that checkpoint on. A run killed with -9
loses only the steps since its last checkpoint. One run at a time writes to an OUT (a lock on ``OUT/.lock``, as
``swingrl eval`` holds on its results).
"""

from __future__ import annotations

import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
import dataclasses
import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import torch

from swingrl import artifacts, spaces
from swingrl.agents.base import Agent
from swingrl.agents.methods import METHODS, trainable_methods
from swingrl.agents.prior import GateConfig as DescentGate
from swingrl.agents.residual import POLICY_ARTIFACT, PolicyConfig, validate_residual_bound
from swingrl.agents.world_model import WorldModelConfig
from swingrl.levels import get_level
from swingrl.options import MaybeInt, MaybeInts, MaybePath, shown_default
from swingrl.rl import checkpoint
from swingrl.rl.actor import ResidualActor, load_trained_policy, with_descent_command
from swingrl.rl.collector import RolloutCollector, training_agent
from swingrl.rl.curriculum import SCHEDULES, Curriculum, PromotionGate
from swingrl.rl.policy import Critic
from swingrl.rl.process_collector import CollectorError, ProcessCollector
from swingrl.rl.online_world_model import OnlineWorldModel, OnlineWorldModelConfig
from swingrl.rl.run_log import TENSORBOARD_DIR, VALIDATION_FILE, RunLog
from swingrl.rl.ppo import PPO, PPOConfig
from swingrl.rl.storage import RolloutBuffer
from swingrl.rl.validation import Snapshot, ValidationError, Validator
from swingrl.rl.world_model_network import WorldModel, load_artifact
from swingrl.runfiles import RunLocked, locked
from swingrl.sim.core import EnvConfig
from swingrl.sim.vector import HoistVectorEnv
from swingrl.wm_data import rng_stream

CHECKPOINT_DIR = "checkpoint"
CHECKPOINT_FORMAT = 4  # the layout of rl.checkpoint's folder and of its state; another one is refused, not half-read
POLICY_DIR = "policy"


def stage_start_dir(stage: str) -> str:
    """The checkpoint a run keeps from the start of each later stage: ``--init-from OUT/checkpoint_at_stage2``."""
    return f"checkpoint_at_{stage}"

SHIPPED_WORLD_MODEL = artifacts.SHIPPED_CHECKPOINTS / "wm_l4"
_STATE_KEYS = ("total_steps", "iteration", "train_seconds", "curriculum", "data_rng", "online", "collector",
               "update_timings", "pending_validations")  # what state.pt holds


TRAINABLE = trainable_methods()  # the methods `swingrl train` trains (agents.methods: MethodSpec.trainable)


@dataclass(frozen=True)
class TrainConfig:
    """Train a residual policy on top of the anti-swing prior (SwingRL, or the Residual-RL baseline)."""

    method: Literal[TRAINABLE] = "swingrl"
    """swingrl: the world model in stage 2; residual-rl: hold-last throughout (same residual, prior, budget);
    swingrl-descent (beyond the paper): stage 3 "storm" on top of a swingrl policy (--init-policy), whose actor
    also learns a descent command that G obeys inside its safety envelope (`agents.descent.DescentEnvelope`); its
    world model's estimate takes the height from the end effector's kinematics (`agents.height`)."""
    out: Path = Path("runs/swingrl")
    """Run directory: checkpoint/ (resume state), policy/ (the artifact), tensorboard/."""
    seed: int = 0
    """Seeds the networks, the sampling, the world-model batches and the training episodes."""
    curriculum: bool = True
    """--no-curriculum: stage 1 on its endpoint distribution (wind 0–8 m/s, full randomisation)."""
    stage_steps: MaybeInts = None
    """Environment steps of each stage (stage 1, stage 2; swingrl-descent: and stage 3); default the paper's 1.2 M and
    0.8 M (and stage 3's 0.6 M)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    num_envs: int = 16
    num_steps: int = 128  # control steps per simulation per iteration (batch = num_envs × num_steps)
    threads: int = 2  # MuJoCo threads stepping the simulations
    pipeline: bool = False
    """--pipeline: step half the simulations while the agents and the policy of the other half run
    (`rl.collector`). Its runs give other weights than the default (all simulations in turn): the policy samples
    for two groups in turn, and each group draws its own episodes. On 2 cores it is no faster (docs/speed.md)."""
    workers: int = 0
    """--workers K: collect in K worker processes, each stepping, deciding and posting its share of the simulations
    with one MuJoCo thread (`rl.process_collector`): every core runs physics and Python at once. 0: in this
    process. Its runs give other weights than in process (each worker samples from its own generator, and a ramp
    advance reaches new episodes at the next rollout); docs/speed.md compares the speeds."""
    torch_threads: int = 1  # the policy in the rollout, beside the MuJoCo threads
    update_threads: int = 2
    """The PPO and world-model updates, when no physics runs: 2 threads made the PPO update 1.5× faster (same bits)."""
    policy: PolicyConfig = field(default_factory=lambda: PolicyConfig(init_log_std=-3.0))
    """Exploration starts narrow: the descent gate waits for 2–4 mm and 5–15 mm/s alignment, and the prior with a
    fixed residual noise of pre-tanh log σ = −1 / −2 / −3 seated 0 / 8 / 12 of 12 L2 tuning episodes."""
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(value_clip=None))
    """Value clipping is off: its ε is in return units, and the terminal rewards are several units large. Its gamma
    must equal --env.reward.discount, the γ of the reward's potential shaping (refused otherwise)."""
    promotion: PromotionGate = field(default_factory=PromotionGate)
    """The curriculum's performance gate: when a ramp advances."""
    world_model: OnlineWorldModelConfig = field(default_factory=OnlineWorldModelConfig)
    checkpoint_minutes: float = 3.0
    validate_every: int = 50  # iterations between validations of the deterministic policy (0: never)
    validation_level: str = "L4"
    validation_episodes: int = 16  # the first of the VALIDATION range (never the benchmark's 0–255)
    validate_in_background: bool = True
    """Play the validation episodes in a worker process at the lowest CPU priority, on the core the trainer leaves
    idle, so they do not hold training up (`rl.validation`); the rows are the same either way."""
    resume: bool = False
    """Continue the run in OUT from its last checkpoint."""
    init_from: MaybePath = None
    """A checkpoint written at the start of stage 2 by another run (`runs/swingrl_s0/checkpoint_at_stage2`): start
    from its networks, optimiser and curriculum, with fresh episodes. Stage 1 uses neither the world model nor the
    asymmetric critic, so SwingRL and Residual-RL share it; `--method` may differ from that run's."""
    init_policy: Annotated[Path, shown_default("the shipped checkpoints/swingrl")] = (
        artifacts.SHIPPED_CHECKPOINTS / "swingrl")
    """swingrl-descent: the swingrl policy artifact (stages 1–2 of the same schedule) its stage 3 starts from: its
    actor (widened by the descent command), critic and world model; the optimisers start afresh."""
    max_iterations: MaybeInt = None
    """Stop after this many PPO updates of the run, >= 1 (tests, benchmarks); swingrl-descent counts from its start."""
    progress: bool = True

    def validate(self) -> None:
        """Refuse a setting that cannot train, in one line: the residual bound above the descent speed (ValueError),
        counts, threads, the minibatch count, the validation level, two γ (the learner's and the reward shaping's:
        TrainingError)."""
        validate_residual_bound(self.policy, DescentGate().descent_speed)
        if self.num_envs < 1 or self.num_steps < 1:
            raise TrainingError(f"num_envs and num_steps must be >= 1, got {self.num_envs} and {self.num_steps}")
        if self.pipeline and self.num_envs < 2:
            raise TrainingError("--pipeline steps two groups of simulations: it needs --num-envs >= 2")
        if not 0 <= self.workers <= self.num_envs or (self.workers and self.pipeline):
            raise TrainingError(f"--workers must be between 0 and --num-envs ({self.num_envs}), and --pipeline needs "
                                f"--workers 0; got --workers {self.workers}")
        if self.max_iterations is not None and self.max_iterations < 1:
            raise TrainingError(f"--max-iterations must be >= 1 (or None: the whole schedule), got "
                                f"{self.max_iterations}")
        if self.validate_every < 0 or self.validation_episodes < 1:
            raise TrainingError(f"--validate-every must be >= 0 and --validation-episodes >= 1, got "
                                f"{self.validate_every} and {self.validation_episodes}")
        _check_discount(self)
        try:
            get_level(self.validation_level)
        except ValueError as err:
            raise TrainingError(f"--validation-level: {err}") from None
        if min(self.threads, self.torch_threads, self.update_threads) < 1:
            raise TrainingError("--threads, --torch-threads and --update-threads must be >= 1")
        if not 1 <= self.ppo.num_minibatches <= self.num_envs * self.num_steps:
            raise TrainingError(f"--ppo.num-minibatches must be in [1, {self.num_envs * self.num_steps}] (the batch), "
                                f"got {self.ppo.num_minibatches}")


COLLECTOR_ERROR_FILE = "collector_error.txt"  # in OUT: the traceback of a collector worker that failed


class TrainingError(RuntimeError):
    """Bad training input or state: a clear message, no traceback."""


def _stage3_start(cfg: TrainConfig) -> dict:
    """swingrl-descent's start: the swingrl artifact ``cfg.init_policy`` that finished stages 1–2 of the schedule,
    its actor widened by the descent command (``with_descent_command``), its critic and its world model."""
    try:
        actor, world_model, art = load_trained_policy(cfg.init_policy)
    except (ValueError, FileNotFoundError) as err:
        raise TrainingError(f"--init-policy: {err}") from None
    training, meta = art.config.get("training", {}), art.metadata
    method = METHODS[cfg.method]
    base = METHODS[method.continues]
    if (training.get("method") != base.name or not training.get("curriculum", True) or world_model is None
            or not meta.get("finished") or meta.get("final_stage") != SCHEDULES[method.recipe][-2].name):
        raise TrainingError(f"--init-policy {cfg.init_policy} is not a {base.name} policy that finished the "
                            f"curriculum's stages 1–2 (swingrl train --method {base.name}); stage 3 starts from one")
    if cfg.env.control_dt != world_model.config.control_dt:
        raise TrainingError(f"--init-policy {cfg.init_policy} was trained for a {world_model.config.control_dt} s "
                            f"control period, not --env.control-dt {cfg.env.control_dt}")
    index = Path(cfg.init_policy) / artifacts.INDEX_FILE  # its weights' SHA-256 are in it: one digest names them all
    kept = ("command", "git_commit", "seed", "steps", "iterations", "wall_time_s", "final_stage", "gate_history")
    provenance = {"policy": str(cfg.init_policy), "index_sha256": hashlib.sha256(index.read_bytes()).hexdigest(),
                  **{k: meta.get(k) for k in kept}}
    return {"actor": with_descent_command(actor), "critic": art.weights["critic"], "world_model": world_model,
            "provenance": provenance}


class Trainer:
    """The parts of a run and one iteration over them: the rollout collector (``rl.collector``), PPO (``rl.ppo``), the
    online world model (``rl.online_world_model``) and the curriculum; a checkpoint is their state dicts."""

    def __init__(self, cfg: TrainConfig):
        cfg.validate()
        self.method = METHODS[cfg.method]  # what the method is made of (agents.methods.MethodSpec)
        start = None
        if self.method.continues:
            start = _stage3_start(cfg)
            cfg = dataclasses.replace(cfg, policy=start["actor"].cfg)
        self.cfg = cfg
        torch.set_num_threads(cfg.torch_threads)
        stages = SCHEDULES[self.method.recipe if start or cfg.curriculum else "no-curriculum"]
        if cfg.stage_steps is not None:
            if len(cfg.stage_steps) != len(stages) or min(cfg.stage_steps) < 1:
                raise TrainingError(f"--stage-steps needs {len(stages)} positive step counts, got {cfg.stage_steps}")
            stages = tuple(s.__class__(**{**asdict(s), "steps": int(n)}) for s, n in zip(stages, cfg.stage_steps))
        if start is not None:  # the schedule's last stage, after the stages the starting policy ran
            history = start["provenance"]["gate_history"]
            self.curriculum = Curriculum.continued(stages, cfg.promotion, len(stages) - 1, history)
        else:
            self.curriculum = Curriculum(stages, cfg.promotion)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.actor = ResidualActor(cfg.policy, generator=self.generator)
        self.critic = Critic(cfg.policy, generator=self.generator)
        self.started_from = None  # swingrl-descent: what the metadata records about the policy it started from
        if start is not None:
            self.actor, self.started_from = start["actor"], start["provenance"]
            self.critic.load_state_dict(start["critic"])
        self.ppo = PPO(self.actor, self.critic, cfg.ppo)
        self.data_rng = rng_stream(cfg.seed, "rl_trainer")  # episode-set seeds, world-model batches
        self.online: OnlineWorldModel | None = None  # the world model trained beside the policy (swingrl's)
        if self.method.estimator == "world-model":
            model = start["world_model"] if start else self._initial_world_model()
            self.online = OnlineWorldModel(model, cfg.world_model, cfg.num_envs, self.data_rng)
        self.buffer = RolloutBuffer(cfg.num_steps, cfg.num_envs, cfg.policy.window, action_dim=cfg.policy.action_dim)
        if cfg.workers:
            self.collector = ProcessCollector(cfg, self.curriculum, self.actor, self.critic, self.online, cfg.workers)
        else:
            self.collector = RolloutCollector(cfg.env, cfg.num_envs, cfg.threads, cfg.policy.window, self.curriculum,
                                              self.actor, self.critic, self.generator, self.data_rng, self.online,
                                              self._make_agent, groups=2 if cfg.pipeline else 1)
        self.iteration, self.train_seconds = 0, 0.0
        if start is not None:  # the schedule's count goes on from stages 1–2
            self.total_steps, self.iteration = start["provenance"]["steps"], start["provenance"]["iterations"]
        self.first_iteration, self.first_steps = self.iteration, self.total_steps  # where this schedule's run began
        self.update_timings = dict.fromkeys(("ppo_update", "world_model_update"), 0.0)
        self.pending_validations: list[Snapshot] = []  # from a checkpoint: submitted, not yet logged
        self.collector.start_episodes()

    # ----------------------------------------------------------------------------------------------- set-up
    def _initial_world_model(self) -> WorldModel:
        init = self.cfg.world_model.init
        if init == "none":
            with torch.random.fork_rng():
                torch.manual_seed(self.cfg.seed)
                return WorldModel(WorldModelConfig())
        path = SHIPPED_WORLD_MODEL if init == "shipped" else Path(init)
        return load_artifact(path)[0]

    @property
    def world_model(self) -> WorldModel | None:
        return None if self.online is None else self.online.model

    @property
    def total_steps(self) -> int:
        """Env steps of the run so far, all simulations (the collector counts them)."""
        return self.collector.total_steps

    @total_steps.setter
    def total_steps(self, steps: int) -> None:
        self.collector.total_steps = int(steps)

    @property
    def env(self) -> HoistVectorEnv:
        return self.collector.env

    @property
    def timings(self) -> dict[str, float]:
        """Seconds spent per part: the collector's simulation, agents and policy, then the updates."""
        return {**self.collector.timings, **self.update_timings}

    def _make_agent(self) -> Agent:
        """The prior with the stage's estimator; the residual is the trainer's batched network."""
        return training_agent(self.cfg.env, self.method,
                              self.world_model if self.collector.uses_world_model() else None,
                              self.cfg.policy.descent_command)

    # ----------------------------------------------------------------------------------------------- updates
    def collect(self) -> None:
        """Fill the rollout buffer with ``num_steps`` steps of every simulation."""
        self.collector.collect(self.buffer, self.cfg.num_steps)

    def update_world_model(self) -> dict[str, float]:
        return self.online.update() if self.collector.uses_world_model() else {}

    def iterate(self) -> dict[str, float]:
        """One rollout, one PPO update, the world model's updates, the curriculum's step count.

        The world model's updates run on a second Python thread beside the PPO update: they share no tensor, no
        generator and no random stream (PPO shuffles with ``generator``, the world-model batches come from
        ``data_rng``, which nothing else draws from meanwhile), so the bits are those of running them one after
        the other, and torch releases the GIL in its kernels. Timings: ``ppo_update`` is the PPO update's wall
        time, ``world_model_update`` what the world model adds after it."""
        started = time.perf_counter()
        self.collect()
        t0 = time.perf_counter()
        torch.set_num_threads(self.cfg.update_threads)
        try:
            with ThreadPoolExecutor(1, thread_name_prefix="world-model-update") as pool:
                world_model = pool.submit(self.update_world_model)
                stats = self.ppo.update(self.buffer, self.generator)
                t1 = time.perf_counter()
                stats.update({f"wm_{k}": v for k, v in world_model.result().items()})
        finally:
            torch.set_num_threads(self.cfg.torch_threads)
        t2 = time.perf_counter()
        self.update_timings["ppo_update"] += t1 - t0
        self.update_timings["world_model_update"] += t2 - t1
        self.iteration += 1
        self.train_seconds += t2 - started
        if self.curriculum.add_steps(self.cfg.num_envs * self.cfg.num_steps, self.total_steps):
            self.collector.start_episodes()  # a new stage: its estimator, critic group and episodes
        return stats

    # ----------------------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> tuple[dict, dict]:
        """(tensors, state): the networks, optimisers and torch generator; every other part's state dict as data."""
        tensors = {"ppo": self.ppo.state_dict(), "generator": self.generator.get_state()}
        if self.online is not None:
            tensors.update(self.online.tensors())
        state = {"total_steps": self.total_steps, "iteration": self.iteration, "train_seconds": self.train_seconds,
                 "curriculum": self.curriculum.state_dict(), "data_rng": self.data_rng.bit_generator.state,
                 "online": None if self.online is None else self.online.state_dict(),
                 "collector": self.collector.state_dict(), "update_timings": dict(self.update_timings)}
        return tensors, state

    def save_checkpoint(self, directory: Path, pending_validations: list[Snapshot] = ()) -> None:
        """Everything a resume needs, as data (``rl.checkpoint``), written to a temporary folder and swapped in.

        ``pending_validations``: the validations submitted but not yet written to the log; a resume submits again
        those whose rows the log lacks (``train``), so a checkpoint never waits for the background worker."""
        tensors, state = self.state_dict()
        state["pending_validations"] = [s.state_dict() for s in pending_validations]
        checkpoint.write(directory, {"format": CHECKPOINT_FORMAT, "training": checkpoint.config_to_dict(self.cfg)},
                         tensors, checkpoint.to_plain(state), {"steps": self.total_steps, "iterations": self.iteration})

    def load_checkpoint(self, directory: Path) -> None:
        """Restore a checkpoint written by :meth:`save_checkpoint` (networks, optimisers, RNGs, episodes)."""
        tensors, state, saved, _ = self._read_checkpoint(directory, "--resume")
        self._check_compatible(saved, ("method", "seed", "curriculum", "stage_steps", "env", "num_envs", "num_steps", "pipeline",
                                       "workers", "policy", "ppo", "promotion", "world_model"))
        try:
            self._restore_learning(tensors, state)
            if self.online is not None:
                self.online.load(tensors, state["online"])
            self.collector.load_state_dict(state["collector"])  # after the curriculum and the world model
            self.update_timings = dict(state["update_timings"])
            self.pending_validations = [Snapshot.from_state_dict(s) for s in state["pending_validations"]]
        except (KeyError, ValueError, TypeError, RuntimeError) as err:
            raise TrainingError(f"--resume: checkpoint {directory} does not fit this trainer "
                                f"({type(err).__name__}: {err})") from None

    def start_from_stage_checkpoint(self, directory: Path) -> dict:
        """Start from another run's checkpoint taken at the start of a stage (see ``TrainConfig.init_from``);
        returns what the metadata records about that run."""
        tensors, state, source, metadata = self._read_checkpoint(directory, "--init-from")
        curriculum = state["curriculum"]
        if curriculum["stage_steps"] != 0 or curriculum["stage_index"] == 0:
            raise TrainingError(f"{directory} was not written at the start of a later stage (stage "
                                f"{curriculum['stage_index']}, {curriculum['stage_steps']} steps into it)")
        self._check_compatible(source, ("seed", "curriculum", "stage_steps", "env", "num_envs", "num_steps",
                                        "policy", "ppo", "promotion"))  # seed: its RNG streams come along
        self._restore_learning(tensors, state)
        self.collector.start_episodes()
        return {"checkpoint": str(directory), "method": source.method, "seed": source.seed,
                "steps": state["total_steps"], "iterations": state["iteration"], "provenance": metadata}

    def _read_checkpoint(self, directory: Path, flag: str) -> tuple[dict, dict, TrainConfig, dict]:
        """(tensors, state, the config of its run, metadata) of a checkpoint folder; anything else is one line."""
        try:
            read = checkpoint.read(Path(directory))
        except checkpoint.CheckpointError as err:
            raise TrainingError(f"{flag}: {err}") from None
        found = read.config.get("format")
        if found != CHECKPOINT_FORMAT:
            raise TrainingError(f"{flag}: checkpoint {directory} has format {found!r}; this swingrl reads format "
                                f"{CHECKPOINT_FORMAT}")
        try:
            saved = checkpoint.config_from_dict(TrainConfig, read.config.get("training"))
        except ValueError as err:
            raise TrainingError(f"{flag}: checkpoint {directory} was written by another version of swingrl (its "
                                f"config: {err})") from None
        tensors, state = read.weights[checkpoint.TRAINER_FILE], read.weights[checkpoint.STATE_FILE]
        missing = sorted(set(_STATE_KEYS) - set(state) if isinstance(state, dict) else _STATE_KEYS)
        if missing or not isinstance(tensors, dict) or not {"ppo", "generator"} <= set(tensors):
            raise TrainingError(f"{flag}: checkpoint {directory} is incomplete (missing "
                                f"{', '.join(missing) or 'ppo'})")
        return tensors, checkpoint.from_plain(state), saved, read.metadata

    def _check_compatible(self, saved: TrainConfig, names: tuple[str, ...]) -> None:
        for name in names:
            if getattr(saved, name) != getattr(self.cfg, name):
                raise TrainingError(f"--{name.replace('_', '-')} {getattr(self.cfg, name)!r} differs from the run "
                                    f"of that checkpoint ({getattr(saved, name)!r}); use the same settings")

    def _restore_learning(self, tensors: dict, state: dict) -> None:
        """Networks, optimiser, sampling generator, progress counters and curriculum."""
        self.ppo.load_state_dict(tensors["ppo"])
        self.generator.set_state(tensors["generator"])
        self.total_steps, self.iteration = int(state["total_steps"]), int(state["iteration"])
        self.train_seconds = float(state["train_seconds"])
        self.curriculum.load_state_dict(state["curriculum"])
        self.data_rng.bit_generator.state = state["data_rng"]

    # ----------------------------------------------------------------------------------------------- artifact
    def save_policy(self, directory: Path, metadata: dict) -> Path:
        weights = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict()}
        if self.world_model is not None:
            weights["world_model"] = self.world_model.state_dict()
        config = {"method": self.cfg.method, "policy": self.cfg.policy.to_dict(),
                  "world_model": asdict(self.world_model.config) if self.world_model is not None else None,
                  "training": checkpoint.config_to_dict(self.cfg)}
        normalisation = {"observation_scale": list(spaces.OBS_SCALE)}
        if self.world_model is not None:
            normalisation["world_model"] = asdict(self.world_model.normalisation)
        return artifacts.save(directory, POLICY_ARTIFACT, weights, config, metadata, normalisation=normalisation)

    def validation_snapshot(self) -> Snapshot:
        """What the deployed agent would be now (squashed-mean actor, the current world model in its stages)."""
        return Snapshot.of(self, world_model=self.collector.uses_world_model())

    def rolling(self) -> dict[str, float]:
        return self.collector.rolling()

    def close(self) -> None:
        """Stop the collector's physics thread (pipelined) or its worker processes (``--workers``)."""
        self.collector.close()


def _check_discount(cfg: TrainConfig) -> None:
    """One γ: the learner's must be the shaping's, and with it standing still must cost more than the shaping can
    pay (``RewardConfig``): else the potential shaping no longer leaves the optimal policy alone, and waiting pays."""
    reward, gamma = cfg.env.reward, cfg.ppo.gamma
    if gamma != reward.discount:
        raise TrainingError(f"--ppo.gamma {gamma} differs from --env.reward.discount {reward.discount}, the γ of the "
                            "reward's potential shaping: give both the same value")
    most = (1.0 - gamma) * (reward.alignment + reward.swing)  # (1 − γ)·max|Φ|: what one step of waiting earns
    if not reward.time_cost > most:
        raise TrainingError(f"with γ = {gamma} a step of standing still earns up to {most:g} from the shaping, not "
                            f"less than --env.reward.time-cost {reward.time_cost}: waiting would pay; raise γ or the "
                            "time cost")


def _run_folders(out: Path, stages) -> list[Path]:
    """The checkpoint folders a run in ``out`` writes: the resume one and one per later stage's start."""
    return [out / CHECKPOINT_DIR, *(out / stage_start_dir(s.name) for s in stages[1:])]


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) training into ``cfg.out``; returns the policy artifact directory. One run at a time writes
    to an ``out``: a second is refused while the first holds ``out/.lock``."""
    if cfg.resume and cfg.init_from is not None:
        raise TrainingError("--resume continues this run; --init-from starts a new one: give one of them")
    trainer = Trainer(cfg)  # every setting is checked before anything is written
    out = Path(cfg.out)
    try:
        if cfg.resume and not out.is_dir():
            raise TrainingError(f"no checkpoint to resume in {out}: there is no such folder")
        out.mkdir(parents=True, exist_ok=True)
        with locked(out, "swingrl train"):
            return _train_locked(cfg, trainer, out)
    except RunLocked as err:
        raise TrainingError(str(err)) from None
    finally:
        trainer.close()  # its collector's thread or worker processes, whatever stopped the run


def _start(cfg: TrainConfig, trainer: Trainer, out: Path) -> dict | None:
    """Finish a checkpoint swap a kill interrupted, refuse to start over an unfinished run, and load the
    checkpoint (``--resume``) or the stage checkpoint (``--init-from``); returns what ``--init-from`` records."""
    folders = _run_folders(out, trainer.curriculum.stages)
    for folder in folders:
        note = checkpoint.recover(folder)
        if note:
            print(f"swingrl train: {note}", file=sys.stderr)
    resume_from = folders[0]
    if cfg.resume:
        if not resume_from.exists():
            partial = ", ".join(p.name for p in checkpoint.leftovers(resume_from))
            raise TrainingError(f"no checkpoint to resume in {out}" + (f" ({partial}: incomplete)" if partial else ""))
        trainer.load_checkpoint(resume_from)
        return None
    if resume_from.exists():
        raise TrainingError(f"{out} already holds a run; pass --resume to continue it, or choose another --out")
    unfinished = [p.name for f in folders for p in (f, *checkpoint.leftovers(f)) if p.exists()]
    unfinished += [name for name in (VALIDATION_FILE, TENSORBOARD_DIR) if (out / name).exists()]
    if unfinished:
        raise TrainingError(f"{out} holds {', '.join(unfinished)} of a run with no checkpoint to resume (killed "
                            "before its first one?); remove them or choose another --out")
    return None if cfg.init_from is None else trainer.start_from_stage_checkpoint(Path(cfg.init_from))


def _train_locked(cfg: TrainConfig, trainer: Trainer, out: Path) -> Path:
    forked_from = _start(cfg, trainer, out)
    resume_from = out / CHECKPOINT_DIR
    log = RunLog(out, resume_step=trainer.total_steps if cfg.resume else None)  # a resume drops what it repeats
    total = sum(s.steps for s in trainer.curriculum.stages)
    last_checkpoint = last_line = started = time.time()
    seconds_before = trainer.train_seconds
    progress = _progress(cfg.progress)
    validator = Validator(background=cfg.validate_in_background and bool(cfg.validate_every))

    def save_checkpoint(directory: Path) -> None:
        log.validation(validator.finished())
        trainer.save_checkpoint(directory, validator.outstanding())

    try:
        for snapshot in trainer.pending_validations:  # submitted before the checkpoint, not logged before the kill
            if snapshot.step not in log.logged_steps:
                validator.submit(snapshot)
        with progress:
            bar = progress.add_task("train", total=total, completed=trainer.total_steps, status="")
            while not trainer.curriculum.finished:
                done = trainer.iteration - trainer.first_iteration
                if cfg.max_iterations is not None and done >= cfg.max_iterations:
                    break
                stage_before = trainer.curriculum.stage_index
                stats = trainer.iterate()
                rolling = trainer.rolling()
                log.scalars({**stats, **{f"rolling/{k}": v for k, v in rolling.items()},
                             "curriculum/stage": trainer.curriculum.stage_index,
                             "curriculum/position": trainer.curriculum.position}, trainer.total_steps)
                rate = (trainer.total_steps - trainer.first_steps) / max(trainer.train_seconds, 1e-9)
                status = (f"{trainer.curriculum.stage.name} ramp {trainer.curriculum.position:.1f} · "
                          f"{rate:.0f} steps/s · strict {rolling.get('success_strict', float('nan')):.2f}")
                progress.update(bar, completed=trainer.total_steps, status=status)
                if not progress.console.is_terminal and time.time() - last_line > 60.0:  # a log file: a line a minute
                    print(f"{time.strftime('%H:%M:%S')} {trainer.total_steps:,}/{total:,} steps · {status}", flush=True)
                    last_line = time.time()
                if cfg.validate_every and trainer.iteration % cfg.validate_every == 0:
                    validator.submit(trainer.validation_snapshot())
                log.validation(validator.finished())
                new_stage = trainer.curriculum.stage_index != stage_before
                if new_stage or time.time() - last_checkpoint > 60.0 * cfg.checkpoint_minutes:
                    save_checkpoint(resume_from)
                    last_checkpoint = time.time()
                if new_stage and not trainer.curriculum.finished:  # kept for --init-from (e.g. Residual-RL's stage 2)
                    save_checkpoint(out / stage_start_dir(trainer.curriculum.stage.name))
        save_checkpoint(resume_from)
        log.validation(validator.finished(wait=True))
    except ValidationError as err:
        raise TrainingError(f"{err}; the run stopped at its last checkpoint (--resume continues it)") from None
    finally:
        validator.close()
        log.close()
        trainer.close()
    metadata = {  # command, git commit and versions are added by artifacts.save
        "seed": cfg.seed, "steps": trainer.total_steps,
        "iterations": trainer.iteration, "wall_time_s": round(seconds_before + time.time() - started, 1),
        "final_stage": trainer.curriculum.stage.name, "final_ramp_position": trainer.curriculum.position,
        "finished": trainer.curriculum.finished, "gate_history": trainer.curriculum.history,
        "rolling": trainer.rolling(), "timings_s": {k: round(v, 1) for k, v in trainer.timings.items()},
        "init_from": forked_from, "init_policy": trainer.started_from,
    }
    policy = trainer.save_policy(out / POLICY_DIR, metadata)
    if (out / VALIDATION_FILE).is_file():  # the artifact carries its run's validation log: `cp -r` publishes both
        shutil.copyfile(out / VALIDATION_FILE, policy / VALIDATION_FILE)
    return policy


def _progress(enabled: bool):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed:,}/{task.total:,}"),
                    TimeElapsedColumn(), TextColumn("{task.fields[status]}"), disable=not enabled)


def main(cfg: TrainConfig) -> int:
    try:
        path = train(cfg)
    except TrainingError as err:
        print(f"swingrl train: error: {err}", file=sys.stderr)
        return 2
    except CollectorError as err:  # a worker process failed or died: one line, a failed one's traceback in a file
        where = ""
        if err.detail:
            trace = Path(cfg.out) / COLLECTOR_ERROR_FILE
            try:
                trace.write_text(err.detail, encoding="utf-8")
                where = f" (its traceback: {trace})"
            except OSError:
                pass
        print(f"swingrl train: error: {err}{where}; the run stopped at its last checkpoint (--resume continues it)",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        resume_from = Path(cfg.out) / CHECKPOINT_DIR
        then = (f"rerun with --resume to continue from {resume_from}" if resume_from.exists() else
                "it stopped before its first checkpoint, so a rerun starts afresh (remove what it wrote in --out first)")
        print(f"\nswingrl train: interrupted; {then}", file=sys.stderr)
        return 130
    print(f"policy written to {path}")
    return 0
