"""The one episode loop: ``play(env, agent, episode, seed) -> EpisodeLog``, and the views every consumer takes.

Evaluation, world-model data collection, validation and tests all step an agent through an episode the same
way: reset the env to an episode key, reset the agent on the first observation, then ``act`` → ``step`` until
the episode terminates or is truncated (the RL trainer steps N simulations at once with the same agents).
:func:`play` is that loop; what each consumer keeps is a view of the :class:`EpisodeLog` it returns:

* the evaluation record and trace: ``EpisodeRecord.from_log`` / ``EpisodeTrace.from_log`` in
  :mod:`swingrl.eval.metrics` (evaluation owns its record);
* the world model's training data: :func:`swingrl.wm_data.recorded_episode`: what the estimator saw, the commands as the env executed them (clipped to its limits) and the privileged state.

Cost: the log holds references to what the env and the agent return anyway (observations and infos are fresh
dicts of fresh arrays every step, ``agent.last`` a fresh ``AgentStep``), so playing through :func:`play`
adds a few list appends per step and no copies.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from swingrl import spaces
from swingrl.levels import level_digest


class Policy(Protocol):
    """What :func:`play` steps: an :class:`swingrl.agents.base.Agent` or anything with the same two methods.

    An optional ``observe_privileged(info)`` is called with each step's ``info`` before ``act`` (scripted test
    and demo policies that read the true state; no method of the benchmark has it)."""

    def reset(self, obs: spaces.Observation) -> None: ...

    def act(self, obs: spaces.Observation) -> np.ndarray: ...


@dataclass
class EpisodeLog:
    """Everything one played episode produced. Index t of ``observations``/``infos`` is step t (0 = reset);
    index t of ``actions``/``rewards``/``agent_steps`` is the control step from t to t + 1."""

    level: str  # the level's full name (a variant's name spells its changes)
    level_digest: str  # swingrl.levels.level_digest of the level played
    episode: int
    seed: int
    control_dt: float
    observations: list[spaces.Observation] = field(default_factory=list)  # T+1
    infos: list[dict] = field(default_factory=list)  # T+1; the last one carries the outcome keys
    actions: list[np.ndarray] = field(default_factory=list)  # T, as the agent returned them (before clipping)
    agent_steps: list = field(default_factory=list)  # T, ``agent.last`` (AgentStep) or None for other policies
    rewards: list[float] = field(default_factory=list)  # T
    terminated: bool = False
    truncated: bool = False

    @property
    def length(self) -> int:
        """T: control steps taken."""
        return len(self.rewards)

    @property
    def outcome(self) -> dict:
        """``success_strict``, ``success_broad`` and ``failure`` of the final step."""
        final = self.infos[-1]
        return {k: final[k] for k in ("success_strict", "success_broad", "failure")}

    def column(self, key: str) -> np.ndarray:
        """``info[key]`` of steps 0 … T stacked (e.g. "state" → (T+1, 15), "swing_angle" → (T+1,))."""
        return np.array([info[key] for info in self.infos])

    def returns(self, discount: float = 1.0) -> float:
        """Σ_t γ^t r_t."""
        return float(sum(r * discount**t for t, r in enumerate(self.rewards)))


def play(env, agent: Policy, episode: int | None = None, seed: int | None = None, *, scenario=None,
         max_steps: int | None = None, on_step: Callable[[], None] | None = None) -> EpisodeLog:
    """Play one episode of ``env`` (a :class:`swingrl.sim.env.HoistEnv`) with ``agent`` to its end.

    The episode is ``episode`` under benchmark seed ``seed`` (a pure function of level, episode and seed), or a
    hand-made ``scenario`` (tests, studies). ``max_steps`` stops early (neither terminated nor truncated).
    ``on_step`` is called after the reset and after every step (e.g. to render a frame of each state).
    """
    if scenario is not None:
        if episode is not None:
            raise ValueError("give an episode index or a scenario, not both")
        obs, info = env.reset(options={"scenario": scenario})
    elif episode is None:
        raise ValueError("play() needs an episode index (or a scenario)")
    else:
        obs, info = env.reset(seed=seed, options={"episode": episode})  # the env checks the index
    log = EpisodeLog(level=env.level.name, level_digest=level_digest(env.level, env.config.end_effector),
                     episode=int(info["episode_index"]),
                     seed=int(info["seed"]), control_dt=env.config.control_dt, observations=[obs], infos=[info])
    agent.reset(obs)
    if on_step is not None:
        on_step()
    observe = getattr(agent, "observe_privileged", None)
    limit = math.inf if max_steps is None else max_steps
    while log.length < limit:
        if observe is not None:
            observe(info)
        action = agent.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        log.actions.append(action)
        log.agent_steps.append(getattr(agent, "last", None))
        log.observations.append(obs)
        log.infos.append(info)
        log.rewards.append(reward)
        if on_step is not None:
            on_step()
        if terminated or truncated:
            log.terminated, log.truncated = terminated, truncated
            break
    return log
