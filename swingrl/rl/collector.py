"""The rollout collector: N simulations of the stage's level, each stepped by its agent (estimator + anti-swing prior)
and the policy's sampled residual, into a :class:`~swingrl.rl.storage.RolloutBuffer`; and every episode's bookkeeping.

Per control step: every agent prepares ŝ_t, u_base, a_base and o_t (``BatchedAgent.prepare``); the LSTM actor reads
the latest W o_t of all N at once and samples a squashed-Gaussian residual; a = G(u_base + a_res) is executed in the
vector env; the critic's values, the log-probabilities and the rewards go to the buffer. An episode that ends is
credited to the curriculum's gate and handed to the online world model as training data, and a timeout bootstraps
from the value of its final observation. The state of all of it is data (``state_dict``): a checkpoint continues
every simulation's episode bit for bit (``HoistVectorEnv.restore`` replays its commands).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np
import torch

from swingrl.agents.base import Agent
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

RECENT_EPISODES = 100  # finished episodes the rolling log statistics average over


class RolloutCollector:
    """``make_agent``: a fresh agent for the current stage (its estimator), without a residual (the residual is the
    batched network's); ``online``: the world model trained beside the policy, or None; ``data_rng``: the stream the
    fresh episodes' seeds come from."""

    def __init__(self, env_config: EnvConfig, num_envs: int, threads: int, window: int, curriculum: Curriculum,
                 actor: ResidualActor, critic: Critic, generator: torch.Generator, data_rng: np.random.Generator,
                 online: OnlineWorldModel | None, make_agent: Callable[[], Agent]):
        self.curriculum, self.actor, self.critic, self.generator = curriculum, actor, critic, generator
        self.data_rng, self.online, self.make_agent = data_rng, online, make_agent
        self.num_envs, self.window = num_envs, window
        self.env = HoistVectorEnv(curriculum.level(), num_envs, config=env_config, nthread=threads,
                                  episode_range=RL_TRAINING)
        self.total_steps = 0  # env steps of the run so far (all simulations)
        self.recent = deque(maxlen=RECENT_EPISODES)  # (strict success, return, length) of finished episodes
        self.timings = dict.fromkeys(("simulation", "agents", "policy"), 0.0)

    def uses_world_model(self) -> bool:
        return self.online is not None and self.curriculum.stage.world_model

    def _batched_agent(self) -> BatchedAgent:
        return BatchedAgent(self.make_agent, self.num_envs, self.window, self.actor.cfg.descent_command)

    def start_episodes(self) -> None:
        """Fresh agents (the estimator follows the stage) and fresh episodes of the current level everywhere."""
        n = self.num_envs
        self.agents = self._batched_agent()
        self.env.set_level(self.curriculum.level())
        seed = int(self.data_rng.integers(2**31))  # the env's fresh-episode stream, reproducible from the run's seed
        self.obs, _ = self.env.reset(seed=seed)
        self.episode_levels = [self.env.level] * n
        self.actions = [[] for _ in range(n)]
        self.agents.restart(np.arange(n), self.obs)
        self._prepared = None  # (o_t, windows) of the current step once prepared
        self.episode_return = np.zeros(n)
        if self.online is not None:
            self.online.restart()  # its data: one recording per simulation
        for i in range(n):
            self._record_observation(i, self.obs, self.env.core.state[i])

    def _record_observation(self, i: int, obs: dict, true_state: np.ndarray) -> None:
        if self.uses_world_model():
            self.online.observe(i, obs, true_state)

    def _policy_step(self, actor_obs: np.ndarray, windows: np.ndarray, true_state: np.ndarray, age: np.ndarray):
        asymmetric = self.curriculum.stage.asymmetric_critic
        with torch.no_grad():
            window = torch.from_numpy(windows)
            critic_obs = critic_observation(actor_obs, true_state, age, asymmetric)
            mean, log_std = self.actor(window)
            raw = sample(mean, log_std, self.generator)
            return (window, critic_obs, raw, log_prob(raw, mean, log_std, self.actor.bound),
                    self.critic(critic_obs), self.actor.squash(raw).double().numpy())

    def collect(self, buffer: RolloutBuffer, num_steps: int) -> None:
        """Fill ``buffer`` with ``num_steps`` steps of every simulation."""
        env, clock, n = self.env, time.perf_counter, self.num_envs
        buffer.clear()
        final_values = torch.zeros(num_steps, n)
        for t in range(num_steps + 1):
            t0 = clock()
            if self._prepared is None:
                self._prepared = self.agents.prepare(self.obs)
            actor_obs, windows = self._prepared
            t1 = clock()
            age = self.obs["observation_age"][:, 0]
            window, critic_obs, raw, logp, value, residual = self._policy_step(actor_obs, windows,
                                                                               env.core.state.copy(), age)
            t2 = clock()
            self.timings["agents"] += t1 - t0
            self.timings["policy"] += t2 - t1
            if t == num_steps:  # the value after the last step; the prepared step opens the next rollout
                buffer.set_next_values(value, final_values)
                return
            actions = self.agents.finish(residual)
            self._prepared = None
            t3 = clock()
            obs, reward, terminated, truncated, infos = env.step(actions)
            t4 = clock()
            ended = terminated | truncated
            for i in range(n):
                self.actions[i].append(actions[i])
                if self.uses_world_model():
                    self.online.command(i, infos["command"][i])  # as the env executed it (clipped)
            self.episode_return += reward
            if ended.any():
                ids = np.flatnonzero(ended)
                final_obs = infos["final_obs"]
                trunc_ids = [i for i in ids if truncated[i]]
                if trunc_ids:  # a timeout bootstraps from the value of its final observation
                    final_actor = self.agents.peek(final_obs, trunc_ids)
                    final_age = final_obs["observation_age"][trunc_ids, 0]
                    with torch.no_grad():
                        v = self.critic(critic_observation(final_actor, infos["state"][trunc_ids], final_age,
                                                           self.curriculum.stage.asymmetric_critic))
                    final_values[t, trunc_ids] = v
                level_of_new_episodes = env.level  # the autoreset inside env.step used it
                for i in ids:
                    self._finish_episode(i, final_obs, infos, level_of_new_episodes)
                self.agents.restart(ids, obs)
            self.obs = obs
            for i in range(n):
                self._record_observation(i, obs, env.core.state[i])
            buffer.insert(window, critic_obs, raw, logp, value, torch.as_tensor(reward, dtype=torch.float32),
                          torch.as_tensor(terminated), torch.as_tensor(truncated))
            self.total_steps += n
            self.timings["agents"] += t3 - t2 + clock() - t4
            self.timings["simulation"] += t4 - t3

    def _finish_episode(self, i: int, final_obs: dict, infos: dict, level_of_new_episode) -> None:
        strict = bool(infos["final_info"]["success_strict"][i])
        self.recent.append((strict, float(self.episode_return[i]), len(self.actions[i])))
        self.episode_return[i] = 0.0
        if self.uses_world_model():
            self.online.finish_episode(i, final_obs, infos["state"][i])
        self.actions[i] = []
        self.episode_levels[i] = level_of_new_episode
        if self.curriculum.record_episode(strict, self.total_steps):
            self.env.set_level(self.curriculum.level())  # for the episodes that start from now on

    def rolling(self) -> dict[str, float]:
        """Mean strict success, return and length of the latest finished episodes (empty before the first)."""
        if not self.recent:
            return {}
        strict, returns, lengths = zip(*self.recent)
        return {"success_strict": float(np.mean(strict)), "return": float(np.mean(returns)),
                "length": float(np.mean(lengths))}

    # ----------------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict:
        """Every simulation's episode (its level and commands so far), the agents, the step in progress, the
        rolling statistics and timings; the env's own state (its random streams)."""
        env = self.env.state_dict()
        return {"env": {**env, "level": checkpoint.config_to_dict(env["level"])},
                "episode_levels": [checkpoint.config_to_dict(level) for level in self.episode_levels],
                "actions": [np.array(a, dtype=float).reshape(-1, 3) for a in self.actions],
                "agents": self.agents.state_dict(), "prepared": self._prepared,
                "episode_return": self.episode_return, "recent": list(self.recent), "timings": dict(self.timings)}

    def load_state_dict(self, state: dict) -> None:
        """After the curriculum and the online world model are restored (the agents' estimator follows them)."""
        env = state["env"]
        self.env.load_state_dict({**env, "level": checkpoint.config_from_dict(Level, env["level"])})
        self.episode_levels = [checkpoint.config_from_dict(Level, level) for level in state["episode_levels"]]
        self.actions = [list(a) for a in state["actions"]]
        self.obs = self.env.restore(self.episode_levels, self.actions)
        self.agents = self._batched_agent()
        self.agents.load_state_dict(state["agents"])
        self._prepared = None if state["prepared"] is None else tuple(state["prepared"])
        self.episode_return = np.array(state["episode_return"], dtype=float)
        self.recent = deque((tuple(r) for r in state["recent"]), maxlen=RECENT_EPISODES)
        self.timings = dict(state["timings"])
