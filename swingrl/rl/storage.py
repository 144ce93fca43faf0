"""Rollout storage for PPO and generalised advantage estimation with truncation bootstrapping.

Time runs along axis 0 (T control steps), environments along axis 1 (N). For step t of environment n:

* ``terminated[t]`` — the episode ended in a terminal state (success or failure): nothing follows, no bootstrap;
* ``truncated[t]`` — the episode was cut by the timeout: the future is unknown, bootstrap from V(final obs);
* ``next_values[t]`` — V of the critic observation that *follows* step t in the same episode: V(c_{t+1}) for an
  ongoing episode, V(final observation) for a truncated step, anything (it is multiplied by 0) for a terminated
  one. :func:`next_values_from` builds it from the stored values, the value after the last step and the
  values of the final observations of truncated steps.

δ_t = r_t + γ (1 − terminated_t) next_values_t − values_t;  A_t = δ_t + γλ (1 − ended_t) A_{t+1},
ended = terminated | truncated; returns = A + values (the critic's regression target).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import torch

from swingrl.agents.residual import ACTION_DIM, ACTOR_DIM
from swingrl.rl.policy import CRITIC_DIM


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        ended: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantages, returns), each (T, N), from (T, N) tensors (``terminated``/``ended`` bool or 0/1)."""
    if not (rewards.shape == values.shape == next_values.shape == terminated.shape == ended.shape):
        raise ValueError("gae inputs must share one (T, N) shape")
    not_terminated = 1.0 - terminated.to(values.dtype)
    not_ended = 1.0 - ended.to(values.dtype)
    deltas = rewards + gamma * not_terminated * next_values - values
    advantages = torch.zeros_like(values)
    running = torch.zeros_like(values[0])
    for t in reversed(range(values.shape[0])):
        running = deltas[t] + gamma * lam * not_ended[t] * running
        advantages[t] = running
    return advantages, advantages + values


def next_values_from(values: torch.Tensor, last_values: torch.Tensor, truncated: torch.Tensor,
                     final_values: torch.Tensor) -> torch.Tensor:
    """next_values (T, N): values[t + 1], ``last_values`` (N,) after the last step, ``final_values`` where truncated.

    ``values[t + 1]`` belongs to a new episode where step t ended; that is harmless for a terminated step (not
    bootstrapped) and replaced for a truncated one, whose ``final_values[t]`` = V(final observation of that
    episode) must be filled (other entries of ``final_values`` are ignored).
    """
    following = torch.cat([values[1:], last_values.unsqueeze(0)], dim=0)
    return torch.where(truncated.bool(), final_values, following)


class Batch(NamedTuple):
    """A flat minibatch (B = len(indices)) of what PPO's update reads."""

    actor_obs: torch.Tensor  # (B, W, 25) normalised windows
    critic_obs: torch.Tensor  # (B, CRITIC_DIM)
    raw_actions: torch.Tensor  # (B, A) pre-tanh samples (A = PolicyConfig.action_dim)
    log_probs: torch.Tensor  # (B,) behaviour log-probabilities (with the tanh Jacobian)
    values: torch.Tensor  # (B,) behaviour values
    advantages: torch.Tensor  # (B,)
    returns: torch.Tensor  # (B,)


ROLLOUT_FIELDS = ("actor_obs", "critic_obs", "raw_actions", "log_probs", "values", "rewards", "terminated", "truncated",
                  "next_values")  # what a rollout fills (the advantages and returns follow from them)


class RolloutBuffer:
    """Fixed-size on-policy storage for T steps of N environments; fill with :meth:`insert`, then PPO reads it."""

    def __init__(self, num_steps: int, num_envs: int, window: int, actor_dim: int = ACTOR_DIM,
                 critic_dim: int = CRITIC_DIM, device: torch.device | str = "cpu", action_dim: int = ACTION_DIM):
        if num_steps < 1 or num_envs < 1 or window < 1:
            raise ValueError("num_steps, num_envs and window must be positive")
        self.num_steps, self.num_envs, self.window = num_steps, num_envs, window
        t, n, f = num_steps, num_envs, dict(dtype=torch.float32, device=device)
        self.actor_obs = torch.zeros(t, n, window, actor_dim, **f)
        self.critic_obs = torch.zeros(t, n, critic_dim, **f)
        self.raw_actions = torch.zeros(t, n, action_dim, **f)
        self.log_probs = torch.zeros(t, n, **f)
        self.values = torch.zeros(t, n, **f)
        self.rewards = torch.zeros(t, n, **f)
        self.terminated = torch.zeros(t, n, dtype=torch.bool, device=device)
        self.truncated = torch.zeros(t, n, dtype=torch.bool, device=device)
        self.next_values = torch.zeros(t, n, **f)
        self.advantages = torch.zeros(t, n, **f)
        self.returns = torch.zeros(t, n, **f)
        self.step = 0

    @property
    def batch_size(self) -> int:
        return self.num_steps * self.num_envs

    @property
    def full(self) -> bool:
        return self.step == self.num_steps

    def clear(self) -> None:
        """Start a new rollout (the tensors are overwritten by the next inserts)."""
        self.step = 0

    def insert(self, actor_obs: torch.Tensor, critic_obs: torch.Tensor, raw_actions: torch.Tensor,
               log_probs: torch.Tensor, values: torch.Tensor, rewards: torch.Tensor, terminated: torch.Tensor,
               truncated: torch.Tensor) -> None:
        """Write one step for all N environments (``next_values`` follow after the rollout: ``set_next_values``)."""
        self.write(self.step, slice(None), actor_obs, critic_obs, raw_actions, log_probs, values, rewards, terminated,
                   truncated)
        self.advance()

    def write(self, t: int, columns: slice, actor_obs: torch.Tensor, critic_obs: torch.Tensor,
              raw_actions: torch.Tensor, log_probs: torch.Tensor, values: torch.Tensor, rewards: torch.Tensor,
              terminated: torch.Tensor, truncated: torch.Tensor) -> None:
        """Write step ``t`` of the environments ``columns`` (a pipelined collector writes each group's share when
        it completes); :meth:`advance` once the step is written for all."""
        if t != self.step or self.full:
            raise RuntimeError(f"rollout buffer: step {t} written while at step {self.step} of {self.num_steps}")
        self.actor_obs[t, columns] = actor_obs
        self.critic_obs[t, columns] = critic_obs
        self.raw_actions[t, columns] = raw_actions
        self.log_probs[t, columns] = log_probs
        self.values[t, columns] = values
        self.rewards[t, columns] = rewards
        self.terminated[t, columns] = terminated
        self.truncated[t, columns] = truncated

    def advance(self) -> None:
        self.step += 1

    def put_columns(self, columns: slice, rollout: dict[str, torch.Tensor]) -> None:
        """A whole rollout of the environments ``columns`` (``ROLLOUT_FIELDS``, next values included), as another
        buffer of those environments holds it (a collector worker's share)."""
        for name in ROLLOUT_FIELDS:
            getattr(self, name)[:, columns] = rollout[name]

    def set_next_values(self, last_values: torch.Tensor, final_values: torch.Tensor) -> None:
        """Fill ``next_values`` from the stored values (see :func:`next_values_from`)."""
        self.next_values[:] = next_values_from(self.values, last_values, self.truncated, final_values)

    def compute_returns(self, gamma: float, lam: float) -> None:
        if not self.full:
            raise RuntimeError(f"rollout buffer holds {self.step} of {self.num_steps} steps")
        self.advantages, self.returns = gae(self.rewards, self.values, self.next_values, self.terminated,
                                            self.terminated | self.truncated, gamma, lam)

    def minibatches(self, num_minibatches: int, generator: torch.Generator | None) -> Iterator[torch.Tensor]:
        """Flat index batches over T·N: one permutation from ``generator``, split into near-equal parts."""
        if not 1 <= num_minibatches <= self.batch_size:
            raise ValueError(f"num_minibatches must be in [1, {self.batch_size}], got {num_minibatches}")
        order = torch.randperm(self.batch_size, generator=generator)
        yield from torch.tensor_split(order, num_minibatches)

    def batch(self, indices: torch.Tensor) -> Batch:
        def flat(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(self.batch_size, *x.shape[2:])[indices.to(x.device)]

        return Batch(flat(self.actor_obs), flat(self.critic_obs), flat(self.raw_actions), flat(self.log_probs),
                     flat(self.values), flat(self.advantages), flat(self.returns))
