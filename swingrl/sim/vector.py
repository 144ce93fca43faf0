"""HoistVectorEnv: N hoisting episodes stepped together (Gymnasium ``VectorEnv`` API).

Physics of all N simulations advances in one ``mujoco.batch`` rollout on ``nthread`` C++ threads; the task
logic is the same :class:`HoistCore` that backs the single ``HoistEnv``, so the two give
bit-identical episodes. Autoreset is *same-step*: when a sub-environment ends, the returned observation is
already that of its next (fresh) episode, and ``infos["final_obs"]`` / ``infos["final_info"]`` hold the last
observation and the outcome of the finished one (``infos["_final_info"]`` marks which).
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from swingrl.episodes import BENCHMARK_SEED, FRESH, EpisodeRange
from swingrl.levels import Level, get_level
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.core import EnvConfig, HoistCore, validate_episode, validate_seed
from swingrl.sim.env import action_space, observation_space


class HoistVectorEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, level: str | Level = "L1", num_envs: int = 8, config: EnvConfig | None = None,
                 nthread: int = 1, episode_range: EpisodeRange = FRESH):
        """``episode_range``: where episodes not named in ``reset`` are drawn from (``swingrl.episodes``;
        an RL trainer passes ``RL_TRAINING``)."""
        self.level = get_level(level)
        self.episode_range = episode_range
        self.config = (config or EnvConfig()).for_level(self.level)  # a level may set its own horizon
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space()
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.core = HoistCore(self.num_envs, self.config, nthread=nthread)
        self.benchmark_seed = BENCHMARK_SEED
        self.episodes = np.zeros(self.num_envs, dtype=np.int64)
        self._rng = np.random.default_rng()

    def set_level(self, level: str | Level) -> None:
        """Use ``level`` for every episode started from now on (curricula); cable link count must not change."""
        level = get_level(level)
        if level.cable_links != self.level.cable_links:
            raise ValueError(f"cannot switch from {self.level.cable_links}-link to {level.cable_links}-link cables "
                             "inside one vector env")
        if level.episode_steps(self.config.control_dt, self.config.episode_steps) != self.config.episode_steps:
            raise ValueError(f"level {level.name} has another episode length than this vector env's "
                             f"{self.config.episode_steps} steps")
        self.level = level

    def _scenario(self, episode: int, level: Level | None = None) -> scenario_lib.Scenario:
        return scenario_lib.sample(level or self.level, episode, self.benchmark_seed,
                                   horizon=self.config.episode_steps, control_dt=self.config.control_dt)

    def _fresh_episodes(self, n: int) -> np.ndarray:
        return self.episode_range.draw(self._rng, size=n)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options={"episodes": [...]}`` plays those episode indices (one per sub-env); else fresh ones. Seeds
        and indices are checked as the single env checks them (``validate_seed``, ``validate_episode``)."""
        if seed is not None:
            seed = validate_seed(seed)
        options = dict(options or {})
        episodes = options.pop("episodes", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; supported: 'episodes'")
        if episodes is not None:
            listed = np.asarray(episodes, dtype=object)
            if listed.shape != (self.num_envs,):
                raise ValueError(f"options['episodes'] must list {self.num_envs} episode indices, got shape "
                                 f"{listed.shape}")
            episodes = [validate_episode(e, f"options['episodes'][{k}]") for k, e in enumerate(listed)]
        if seed is not None:  # only once the options are known to be good: a refused reset changes nothing
            self.benchmark_seed, self._rng = seed, np.random.default_rng(seed)
        if episodes is None:
            episodes = self._fresh_episodes(self.num_envs)
        episodes = np.asarray(episodes, dtype=np.int64)
        ids = np.arange(self.num_envs)
        self.core.reset(ids, [self._scenario(int(e)) for e in episodes])
        self.episodes[:] = episodes
        return self.core.observation(), self._infos()

    def step(self, actions):
        core = self.core
        core.step(actions)
        reward, terminated, truncated = core.reward.copy(), core.terminated.copy(), core.truncated.copy()
        infos = self._infos()
        ended = terminated | truncated
        if np.any(ended):
            done_ids = np.flatnonzero(ended)
            infos["final_obs"] = core.observation()
            infos["final_info"] = {**core.info(), **core.outcome_info()}
            infos["_final_info"] = ended.copy()
            infos["_final_obs"] = ended.copy()
            fresh = self._fresh_episodes(len(done_ids))
            core.reset(done_ids, [self._scenario(int(e)) for e in fresh])
            self.episodes[done_ids] = fresh
        return core.observation(), reward, terminated, truncated, infos

    def _infos(self) -> dict:
        return self.core.info()

    # ------------------------------------------------------------------------------- resume (RL trainers)
    def state_dict(self) -> dict:
        """What continues this env's episode stream after a restart: level, seed, fresh-episode RNG, episodes."""
        return {"level": self.level, "benchmark_seed": self.benchmark_seed, "rng": self._rng.bit_generator.state,
                "episodes": self.episodes.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.set_level(state["level"])
        self.benchmark_seed = int(state["benchmark_seed"])
        self._rng.bit_generator.state = state["rng"]
        self.episodes[:] = state["episodes"]

    def restore(self, levels: list[Level], commands: list[list]) -> dict:
        """Rebuild every simulation mid-episode: episode ``episodes[i]`` of ``levels[i]`` with the commands
        ``commands[i]`` it has executed replayed (an episode is a pure function of its key and its commands);
        returns the observation, as ``step`` last returned it."""
        for i, (level, episode, executed) in enumerate(zip(levels, self.episodes, commands)):
            self.core.reset([i], [self._scenario(int(episode), level)])
            for action in executed:
                self.core.step(np.asarray(action)[None], ids=[i])
        return self.core.observation()
