"""The PPO update of the residual actor and the critic (clipped surrogate, clipped value loss, KL early stop).

One Adam optimiser over the actor's and the critic's parameters (their losses are summed, gradients clipped
by one global norm, as CleanRL does). Every random choice — the minibatch shuffles — comes from the
``torch.Generator`` passed to :meth:`PPO.update`; with the same state, buffer and generator state the update is
bit-identical, and :meth:`PPO.state_dict` holds everything that state is (weights and optimiser moments).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from swingrl.options import MaybeFloat
from swingrl.rl.actor import ResidualActor
from swingrl.rl.policy import Critic, entropy, log_prob
from swingrl.rl.storage import RolloutBuffer


@dataclass(frozen=True)
class PPOConfig:
    learning_rate: float = 3e-4
    num_epochs: int = 5
    num_minibatches: int = 4
    clip: float = 0.2  # ε of the clipped surrogate
    value_clip: MaybeFloat = 0.2  # clip of the value change around the behaviour value; None = plain MSE
    gamma: float = 0.99
    gae_lambda: float = 0.95
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    target_kl: MaybeFloat = 0.02  # stop the epochs before a step whose minibatch KL exceeds this; None = never
    normalise_advantages: bool = True  # per minibatch
    adam_eps: float = 1e-5

    def __post_init__(self):
        if self.learning_rate <= 0 or self.num_epochs < 1 or self.num_minibatches < 1:
            raise ValueError(f"learning_rate, num_epochs and num_minibatches must be positive: {self}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1 and self.clip > 0 and self.max_grad_norm > 0):
            raise ValueError(f"need 0 < gamma <= 1, 0 <= gae_lambda <= 1, clip > 0, max_grad_norm > 0: {self}")


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """1 − Var[target − predicted] / Var[target] (NaN when the target is constant)."""
    var = target.var(unbiased=False)
    return float("nan") if var == 0 else float(1.0 - (target - predicted).var(unbiased=False) / var)


class PPO:
    def __init__(self, actor: ResidualActor, critic: Critic, cfg: PPOConfig = PPOConfig()):
        self.actor, self.critic, self.cfg = actor, critic, cfg
        self.optimizer = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=cfg.learning_rate,
                                          eps=cfg.adam_eps)

    @property
    def parameters(self) -> list[nn.Parameter]:
        return [p for group in self.optimizer.param_groups for p in group["params"]]

    def update(self, buffer: RolloutBuffer, generator: torch.Generator | None) -> dict[str, float]:
        """Compute GAE into ``buffer`` (cfg.gamma, cfg.gae_lambda), then run the epochs; return the statistics.

        The buffer must be full, with ``next_values`` set (see ``storage``). Statistics are means over the
        minibatch steps taken: policy_loss, value_loss, entropy (of the pre-tanh Gaussian), approx_kl (the
        (r − 1) − log r estimator), clip_fraction; plus explained_variance of the behaviour values, epochs
        (started), minibatch_updates, early_stopped (1.0 when target_kl stopped the epochs).
        """
        cfg = self.cfg
        buffer.compute_returns(cfg.gamma, cfg.gae_lambda)
        self.actor.train()
        self.critic.train()
        totals = dict(policy_loss=0.0, value_loss=0.0, entropy=0.0, approx_kl=0.0, clip_fraction=0.0)
        steps, epochs, stopped = 0, 0, False
        for _ in range(cfg.num_epochs):
            epochs += 1
            for indices in buffer.minibatches(cfg.num_minibatches, generator):
                b = buffer.batch(indices)
                mean, log_std = self.actor(b.actor_obs)
                new_log_probs = log_prob(b.raw_actions, mean, log_std, self.actor.bound)
                log_ratio = new_log_probs - b.log_probs
                ratio = log_ratio.exp()
                with torch.no_grad():
                    approx_kl = float(((ratio - 1.0) - log_ratio).mean())
                    clip_fraction = float(((ratio - 1.0).abs() > cfg.clip).float().mean())
                if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                    stopped = True
                    break

                advantages = b.advantages
                if cfg.normalise_advantages:
                    advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
                policy_loss = torch.max(-advantages * ratio,
                                        -advantages * ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)).mean()

                values = self.critic(b.critic_obs)
                value_loss = (values - b.returns).square()
                if cfg.value_clip is not None:
                    clipped = b.values + (values - b.values).clamp(-cfg.value_clip, cfg.value_clip)
                    value_loss = torch.max(value_loss, (clipped - b.returns).square())
                value_loss = 0.5 * value_loss.mean()

                ent = entropy(log_std).mean()
                loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * ent
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.parameters, cfg.max_grad_norm)
                self.optimizer.step()

                steps += 1
                for key, value in (("policy_loss", policy_loss), ("value_loss", value_loss), ("entropy", ent)):
                    totals[key] += float(value.detach())
                totals["approx_kl"] += approx_kl
                totals["clip_fraction"] += clip_fraction
            if stopped:
                break
        stats = {key: value / max(steps, 1) for key, value in totals.items()}
        stats.update(explained_variance=explained_variance(buffer.values.flatten(), buffer.returns.flatten()),
                     epochs=float(epochs), minibatch_updates=float(steps), early_stopped=float(stopped))
        return stats

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(), "ppo_config": asdict(self.cfg)}

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
