"""The rollout collector: N simulations of the stage's level, each stepped by its agent (estimator + anti-swing prior)
and the policy's sampled residual, into a :class:`~swingrl.rl.storage.RolloutBuffer`; and every episode's bookkeeping.

Per control step of a group of simulations ("decide"): every agent prepares ŝ_t, u_base, a_base and o_t
(``BatchedAgent.prepare``); the LSTM actor reads the latest W o_t of the group at once and samples a
squashed-Gaussian residual; the critic values the step. Then a = G(u_base + a_res) is executed in the group's vector
env, and ("post") the rewards go to the buffer, an episode that ended is credited to the curriculum's gate and
handed to the online world model, and a timeout bootstraps from the value of its final observation.

*Pipelined* (two groups, ``--pipeline``): MuJoCo steps one group on its thread pool, in a worker thread, while the main
thread decides the other group's step and posts the group stepped before (the double-buffered sampling of Sample
Factory, EnvPool's asynchronous mode). The simulator's rollout releases the GIL, so the cores the physics leaves
idle run the agents and the policy. (On 2 cores it does not pay: each group's policy and world-model calls cost
nearly what the whole batch's did, and the two threads' Python contends for the GIL; docs/speed.md.) The order of every decision, draw and bookkeeping step is fixed by the loop,
never by which thread finishes first, and each group keeps its own env, episodes, agents and random stream, so a
run stays a pure function of its config and seed and a resume is bit-exact. A level change of the curriculum
reaches a group's env only between its steps (before its next one is submitted). With one group the collector
decides, steps and posts in turn: the serial trainer, bit for bit.

The state of all of it is data (``state_dict``): a checkpoint continues every simulation's episode bit for bit
(``HoistVectorEnv.restore`` replays its commands).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

from swingrl.agents.base import Agent
from swingrl.agents.methods import MethodSpec, assemble
from swingrl.episodes import RL_TRAINING
from swingrl.levels import Level
from swingrl.rl import checkpoint
from swingrl.rl.actor import ResidualActor
from swingrl.rl.batched_agent import BatchedAgent
from swingrl.rl.curriculum import Curriculum
from swingrl.rl.online_world_model import OnlineWorldModel
from swingrl.rl.policy import Critic, critic_observation, log_prob, sample
from swingrl.rl.storage import RolloutBuffer
from swingrl.sim.core import EnvConfig
from swingrl.sim.vector import HoistVectorEnv
from swingrl.wm_data import RecordedEpisode, observation_row

RECENT_EPISODES = 100  # finished episodes the rolling log statistics average over


@dataclass
class Decision:
    """One group's decided step: what the buffer stores of it, and the commands to execute."""

    window: torch.Tensor
    critic_obs: torch.Tensor
    raw: torch.Tensor
    log_prob: torch.Tensor
    value: torch.Tensor
    actions: np.ndarray  # the sampled residuals (n, A); after _execute, a = G(u_base + a_res) as committed (n, 3)


@dataclass
class EpisodeEnd:
    """A finished training episode: the step of the rollout it ended in, its simulation, strict success, return,
    length, and its world-model recording (when the stage trains the world model)."""

    step: int
    sim: int
    strict: bool
    episode_return: float
    length: int
    recording: RecordedEpisode | None = None


def record_episode_end(end: EpisodeEnd, curriculum: Curriculum, recent: deque, online: OnlineWorldModel | None,
                       total_steps: int) -> bool:
    """What a finished episode tells the run: the curriculum's gate, the rolling statistics, the world model's
    replay. True when the ramp advanced (the episodes that start from now on take the new level)."""
    recent.append((end.strict, end.episode_return, end.length))
    if end.recording is not None:
        online.replay.append(end.recording)
    return curriculum.record_episode(end.strict, total_steps)


def rolling_statistics(recent: deque) -> dict[str, float]:
    """Mean strict success, return and length of the latest finished episodes (empty before the first)."""
    if not recent:
        return {}
    strict, returns, lengths = zip(*recent)
    return {"success_strict": float(np.mean(strict)), "return": float(np.mean(returns)),
            "length": float(np.mean(lengths))}


def training_agent(env_config: EnvConfig, method: MethodSpec, world_model, descent_command: bool) -> Agent:
    """A training simulation's agent: the prior with the stage's estimator (``world_model`` or hold-last) and the
    method's height source and envelope; its residual is the trainer's batched network."""
    return assemble(env_config, world_model, kinematic_height=world_model is not None and method.height == "kinematic",
                    envelope=method.envelope if descent_command else None)


class SimGroup:
    """A share of the simulations (global ids ``ids``) with its own vector env, agents and episodes."""

    def __init__(self, ids: range, env: HoistVectorEnv):
        self.ids, self.env, self.n = ids, env, len(ids)
        self.level_changed = False  # the curriculum moved on since this group's env took its level

    def start(self, agents: BatchedAgent, seed: int) -> None:
        """Fresh agents and episodes of the env's current level."""
        self.agents = agents
        self.obs, _ = self.env.reset(seed=seed)
        self.episode_levels = [self.env.level] * self.n
        self.actions = [[] for _ in range(self.n)]
        self.agents.restart(np.arange(self.n), self.obs)
        self.prepared = None  # (o_t, windows) of the current step once prepared
        self.episode_return = np.zeros(self.n)

    def state_dict(self) -> dict:
        env = self.env.state_dict()
        return {"env": {**env, "level": checkpoint.config_to_dict(env["level"])},
                "episode_levels": [checkpoint.config_to_dict(level) for level in self.episode_levels],
                "actions": [np.array(a, dtype=float).reshape(-1, 3) for a in self.actions],
                "agents": self.agents.state_dict(), "prepared": self.prepared,
                "episode_return": self.episode_return}

    def load_state_dict(self, state: dict, agents: BatchedAgent) -> None:
        env = state["env"]
        self.env.load_state_dict({**env, "level": checkpoint.config_from_dict(Level, env["level"])})
        self.episode_levels = [checkpoint.config_from_dict(Level, level) for level in state["episode_levels"]]
        self.actions = [list(a) for a in state["actions"]]
        self.obs = self.env.restore(self.episode_levels, self.actions)
        self.agents = agents
        self.agents.load_state_dict(state["agents"])
        self.prepared = None if state["prepared"] is None else tuple(state["prepared"])
        self.episode_return = np.array(state["episode_return"], dtype=float)


class RolloutCollector:
    """``groups``: 2 pipelines the simulations (module docstring), 1 steps them in turn; ``make_agent``: a fresh
    agent for the current stage (its estimator), without a residual (the residual is the batched network's);
    ``online``: the world model trained beside the policy, or None; ``data_rng``: the stream the fresh episodes'
    seeds come from."""

    def __init__(self, env_config: EnvConfig, num_envs: int, threads: int, window: int, curriculum: Curriculum,
                 actor: ResidualActor, critic: Critic, generator: torch.Generator, data_rng: np.random.Generator,
                 online: OnlineWorldModel | None, make_agent: Callable[[], Agent], groups: int = 1):
        if groups not in (1, 2) or num_envs < groups:
            raise ValueError(f"the collector runs 1 or 2 groups of at least one simulation each, got {groups} "
                             f"groups of {num_envs} simulations")
        self.curriculum, self.actor, self.critic, self.generator = curriculum, actor, critic, generator
        self.data_rng, self.online, self.make_agent = data_rng, online, make_agent
        self.num_envs, self.window = num_envs, window
        bounds = np.linspace(0, num_envs, groups + 1).round().astype(int).tolist()
        self.groups = [SimGroup(range(a, b), HoistVectorEnv(curriculum.level(), b - a, config=env_config,
                                                            nthread=threads, episode_range=RL_TRAINING))
                       for a, b in zip(bounds, bounds[1:])]
        self._physics = ThreadPoolExecutor(1, thread_name_prefix="physics") if groups > 1 else None
        self.total_steps = 0  # env steps of the run so far (all simulations)
        self.recent = deque(maxlen=RECENT_EPISODES)  # (strict success, return, length) of finished episodes
        self.timings = dict.fromkeys(("simulation", "agents", "policy"), 0.0)
        self.deferred: list[EpisodeEnd] | None = None  # a worker's finished episodes, for the main process

    @property
    def env(self) -> HoistVectorEnv:
        """The first group's env (the level its new episodes use is every group's)."""
        return self.groups[0].env

    def uses_world_model(self) -> bool:
        return self.online is not None and self.curriculum.stage.world_model

    def _batched_agent(self, group: SimGroup) -> BatchedAgent:
        return BatchedAgent(self.make_agent, group.n, self.window, self.actor.cfg.descent_command)

    def start_episodes(self) -> None:
        """Fresh agents (the estimator follows the stage) and fresh episodes of the current level everywhere."""
        for group in self.groups:
            group.env.set_level(self.curriculum.level())
            group.level_changed = False
            group.start(self._batched_agent(group), int(self.data_rng.integers(2**31)))  # reproducible seeds
        if self.online is not None:
            self.online.restart()  # its data: one recording per simulation
        for group in self.groups:
            for k in range(group.n):
                self._record_observation(group, k, group.obs)

    def _record_observation(self, group: SimGroup, k: int, obs: dict) -> None:
        if self.uses_world_model():
            self.online.observe(group.ids[k], observation_row(obs, k), group.env.core.state[k])

    # ----------------------------------------------------------------------------------------------- rollout
    def collect(self, buffer: RolloutBuffer, num_steps: int) -> None:
        """Fill ``buffer`` with ``num_steps`` steps of every simulation."""
        buffer.clear()
        final_values = torch.zeros(num_steps, self.num_envs)
        if self._physics is None:
            self._collect_in_turn(buffer, num_steps, final_values)
        else:
            self._collect_pipelined(buffer, num_steps, final_values)

    def _collect_in_turn(self, buffer: RolloutBuffer, num_steps: int, final_values: torch.Tensor) -> None:
        (group,) = self.groups
        for t in range(num_steps + 1):
            decision = self._decide(group)
            if t == num_steps:  # the value after the last step; the prepared step opens the next rollout
                buffer.set_next_values(decision.value, final_values)
                return
            self._execute(group, decision)
            began = time.perf_counter()
            stepped = group.env.step(decision.actions)
            self.timings["simulation"] += time.perf_counter() - began
            self._post(group, decision, stepped, t, buffer, final_values)
            buffer.advance()

    def _collect_pipelined(self, buffer: RolloutBuffer, num_steps: int, final_values: torch.Tensor) -> None:
        """Decide a group's step, submit it to the physics worker (queued behind the other group's), then post the
        other group's step while it runs: the physics worker is never idle for want of a decision."""
        in_flight: tuple[SimGroup, Decision, Future, int] | None = None
        last_values: list[torch.Tensor] = []
        for t in range(num_steps + 1):
            for group in self.groups:
                decision = self._decide(group)
                if t < num_steps:
                    self._execute(group, decision)
                    if group.level_changed:  # not stepping now: the curriculum's change reaches it here
                        group.env.set_level(self.curriculum.level())
                        group.level_changed = False
                    future = self._physics.submit(group.env.step, decision.actions)
                if in_flight is not None:
                    self._wait_and_post(*in_flight, buffer, final_values)
                    in_flight = None
                if t < num_steps:
                    in_flight = (group, decision, future, t)
                else:
                    last_values.append(decision.value)
        buffer.set_next_values(torch.cat(last_values), final_values)
        for group in self.groups:  # nothing steps now: no change waits past the rollout (nor into a checkpoint)
            if group.level_changed:
                group.env.set_level(self.curriculum.level())
                group.level_changed = False

    def _wait_and_post(self, group: SimGroup, decision: Decision, future: Future, t: int, buffer: RolloutBuffer,
                       final_values: torch.Tensor) -> None:
        began = time.perf_counter()
        stepped = future.result()
        self.timings["simulation"] += time.perf_counter() - began
        self._post(group, decision, stepped, t, buffer, final_values)
        if group is self.groups[-1]:
            buffer.advance()

    def _decide(self, group: SimGroup) -> Decision:
        """The group's o_t (prepared once per step), the critic's value and the sampled residual (at a rollout's
        last step only the value is used: it bootstraps the rollout)."""
        t0 = time.perf_counter()
        if group.prepared is None:
            group.prepared = group.agents.prepare(group.obs)
        actor_obs, windows = group.prepared
        t1 = time.perf_counter()
        asymmetric = self.curriculum.stage.asymmetric_critic
        age = group.obs["observation_age"][:, 0]
        with torch.no_grad():
            window = torch.from_numpy(windows)
            critic_obs = critic_observation(actor_obs, group.env.core.state.copy(), age, asymmetric)
            mean, log_std = self.actor(window)
            raw = sample(mean, log_std, self.generator)
            decision = Decision(window, critic_obs, raw, log_prob(raw, mean, log_std, self.actor.bound),
                                self.critic(critic_obs), self.actor.squash(raw).double().numpy())
        self.timings["agents"] += t1 - t0
        self.timings["policy"] += time.perf_counter() - t1
        return decision

    def _execute(self, group: SimGroup, decision: Decision) -> None:
        """a = G(u_base + a_res) in every simulation of the group, committed to its agents."""
        began = time.perf_counter()
        decision.actions = group.agents.finish(decision.actions)
        group.prepared = None
        self.timings["agents"] += time.perf_counter() - began

    def _post(self, group: SimGroup, decision: Decision, stepped: tuple, t: int, buffer: RolloutBuffer,
              final_values: torch.Tensor) -> None:
        """The group's step t after its physics: episode bookkeeping, the world model's data, the buffer's row."""
        began = time.perf_counter()
        obs, reward, terminated, truncated, infos = stepped
        actions, columns = decision.actions, slice(group.ids.start, group.ids.stop)
        uses_world_model = self.uses_world_model()
        for k in range(group.n):
            group.actions[k].append(actions[k])
            if uses_world_model:
                self.online.command(group.ids[k], infos["command"][k])  # as the env executed it (clipped)
        group.episode_return += reward
        ended = terminated | truncated
        if ended.any():
            ids = np.flatnonzero(ended)
            final_obs = infos["final_obs"]
            trunc_ids = [k for k in ids if truncated[k]]
            if trunc_ids:  # a timeout bootstraps from the value of its final observation
                final_actor = group.agents.peek(final_obs, trunc_ids)
                final_age = final_obs["observation_age"][trunc_ids, 0]
                with torch.no_grad():
                    v = self.critic(critic_observation(final_actor, infos["state"][trunc_ids], final_age,
                                                       self.curriculum.stage.asymmetric_critic))
                final_values[t, [group.ids[k] for k in trunc_ids]] = v
            level_of_new_episodes = group.env.level  # the autoreset inside env.step used it
            for k in ids:
                self._finish_episode(group, k, t, final_obs, infos, level_of_new_episodes)
            group.agents.restart(ids, obs)
        group.obs = obs
        for k in range(group.n):
            self._record_observation(group, k, obs)
        buffer.write(t, columns, decision.window, decision.critic_obs, decision.raw, decision.log_prob,
                     decision.value, torch.as_tensor(reward, dtype=torch.float32), torch.as_tensor(terminated),
                     torch.as_tensor(truncated))
        self.total_steps += group.n
        self.timings["agents"] += time.perf_counter() - began

    def _finish_episode(self, group: SimGroup, k: int, t: int, final_obs: dict, infos: dict,
                        level_of_new_episode) -> None:
        end = EpisodeEnd(t, group.ids[k], bool(infos["final_info"]["success_strict"][k]),
                         float(group.episode_return[k]), len(group.actions[k]))
        group.episode_return[k] = 0.0
        if self.uses_world_model():
            end.recording = self.online.finish_episode(group.ids[k], observation_row(final_obs, k), infos["state"][k])
        group.actions[k] = []
        group.episode_levels[k] = level_of_new_episode
        if self.deferred is not None:  # a worker's share: the main process records it after the rollout
            self.deferred.append(end)
        elif record_episode_end(end, self.curriculum, self.recent, self.online, self.total_steps):
            if self._physics is None:  # for the episodes that start from now on
                group.env.set_level(self.curriculum.level())
            else:  # another group may be stepping: each takes the new level before its next step
                for other in self.groups:
                    other.level_changed = True

    def rolling(self) -> dict[str, float]:
        return rolling_statistics(self.recent)

    def close(self) -> None:
        if self._physics is not None:
            self._physics.shutdown(wait=True)

    # ----------------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict:
        """Every group's episodes (levels and commands so far), agents and step in progress; the rolling
        statistics and timings."""
        return {"groups": [group.state_dict() for group in self.groups], "recent": list(self.recent),
                "timings": dict(self.timings)}

    def load_state_dict(self, state: dict) -> None:
        """After the curriculum and the online world model are restored (the agents' estimator follows them)."""
        if len(state["groups"]) != len(self.groups):
            raise ValueError(f"the checkpoint's collector ran {len(state['groups'])} groups of simulations, this one "
                             f"runs {len(self.groups)} (--pipeline must match)")
        for group, saved in zip(self.groups, state["groups"]):
            group.load_state_dict(saved, self._batched_agent(group))
        self.recent = deque((tuple(r) for r in state["recent"]), maxlen=RECENT_EPISODES)
        self.timings = dict(state["timings"])
