"""N agents over a :class:`~swingrl.sim.vector.HoistVectorEnv`, with one batched residual network for all of them.

Each simulation keeps its own estimator and controller (an :class:`~swingrl.agents.base.Agent` built by the same
factory); per control step the trainer calls ``prepare`` (every agent's ŝ_t, u_base, a_base and o_t, and the
actor windows), runs the network once on the (N, W, 25) windows, and calls ``finish`` with the N residuals. The
vector env's same-step autoreset returns the first observation of a new episode for a simulation that ended:
``restart(ids, obs)`` resets those agents and their windows before the next ``prepare``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from swingrl.agents.base import Agent, ResidualAction
from swingrl.agents.height import KinematicHeightEstimator
from swingrl.agents.residual import ObservationWindow
from swingrl.agents.world_model import WorldModelEstimator, estimate_batch, share_snapshots


def split_observations(obs: dict, ids) -> list[dict]:
    """The per-simulation observation dicts of a batched (vector env) observation."""
    return [{k: v[i] for k, v in obs.items()} for i in ids]


def _world_model(estimator):
    """The world-model estimator inside ``estimator`` (itself, or the one a kinematic height wraps), else None."""
    inner = estimator.inner if isinstance(estimator, KinematicHeightEstimator) else estimator
    return inner if isinstance(inner, WorldModelEstimator) else None


class BatchedAgent:
    """``descent_command``: the network's output rows end in a descent command (``swingrl-descent``)."""

    def __init__(self, make_agent: Callable[[], Agent], num_sims: int, window: int, descent_command: bool = False):
        self.agents = [make_agent() for _ in range(num_sims)]
        self.descent_command = descent_command
        if any(a.residual is not None for a in self.agents):
            raise ValueError("a batched agent's residual comes from the trainer's network; build agents without one")
        self.window = ObservationWindow(num_sims, window)
        self.actor_obs = np.zeros((num_sims, self.window.data.shape[2]))
        self.n = num_sims

    def restart(self, ids, obs: dict) -> None:
        """Reset the agents ``ids`` on the first observation of their new episodes (``obs`` is the full batch)."""
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        for i, o in zip(ids.tolist(), split_observations(obs, ids)):
            self.agents[i].reset(o)
        self.window.restart(ids)

    def prepare(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """(o_t (N, 25) SI, actor windows (N, W, 25) normalised) for the current step of every simulation."""
        observations = split_observations(obs, range(self.n))
        estimators = [agent.estimator for agent in self.agents]
        models = [_world_model(e) for e in estimators]
        estimates = [None] * self.n
        if all(m is not None for m in models):  # the world model's steps batched across simulations
            estimates = estimate_batch(models, observations)
            estimates = [e.refine(o, s) if e is not m else s
                         for e, m, o, s in zip(estimators, models, observations, estimates)]
        for i, (o, state) in enumerate(zip(observations, estimates)):
            self.actor_obs[i] = self.agents[i].prepare(o, state).actor_observation
        return self.actor_obs.copy(), self.window.push(self.actor_obs).copy()

    def peek(self, obs: dict, ids) -> np.ndarray:
        """o_t of ``obs`` for simulations ``ids`` (the final observation of an episode, for the value that a truncated
        episode bootstraps from). It runs those agents' ``prepare``, which moves their estimators on a step: call
        it only for agents that ``restart`` next, as the trainer does for every ended episode."""
        out = np.zeros((len(ids), self.actor_obs.shape[1]))
        for k, (i, o) in enumerate(zip(ids, split_observations(obs, ids))):
            out[k] = self.agents[i].prepare(o).actor_observation
        return out

    def finish(self, residuals: np.ndarray | None) -> np.ndarray:
        """Execute a = G(u_base + a_res) in every simulation (a_base where ``residuals`` is None) from the network's
        output rows (N, 3), or (N, 4) with a descent command; (N, 3)."""
        if residuals is None:
            return np.stack([agent.finish(None) for agent in self.agents])
        residuals = np.asarray(residuals, dtype=np.float64)
        return np.stack([agent.finish(ResidualAction.from_output(r, self.descent_command))
                         for agent, r in zip(self.agents, residuals)])

    def state_dict(self) -> dict:
        return {"agents": [agent.state_dict() for agent in self.agents], "window": self.window.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Into a batched agent built by the same factory for as many simulations."""
        if len(state["agents"]) != self.n:
            raise ValueError(f"a state of {len(state['agents'])} agents does not fit {self.n} simulations")
        for agent, saved in zip(self.agents, state["agents"]):
            agent.load_state_dict(saved)
        share_snapshots([_world_model(agent.estimator) for agent in self.agents])
        self.window.load_state_dict(state["window"])
