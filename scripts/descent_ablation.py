"""What stage 3's training adds to swingrl-descent, on tuning episodes (never the benchmark's 0–255).

    python scripts/descent_ablation.py [--levels L6 L4] [--episodes 128] [--first-episode 10000] [--agents ...]

Plays the episodes K … K+N−1 of each level (K in the tuning or the validation range, never the benchmark's) with
up to four agents that share the same prior and gate:

* ``swingrl``: the shipped policy (the gate decides every descent);
* ``swingrl + envelope``: the shipped policy with the descent command at stage 3's start, before any training
  (``with_descent_command``: c ≈ 0.95 everywhere), on the shipped world model with the kinematic height: the
  envelope alone;
* ``swingrl-descent``: the shipped policy of stage 3 (its own actor and world model);
* ``swingrl-descent, c = 0``: the same, its command held at 0: what stage 3 did to the velocity residual and the
  world model without the command.

It prints SR_s, SR_b, how the episodes ended and the median time to seat of each.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from swingrl.agents.base import Agent, ResidualAction
from swingrl.agents.descent import DescentEnvelope
from swingrl.agents.methods import SHIPPED_CHECKPOINTS, assemble
from swingrl.agents.residual import ResidualPolicy, load_policy
from swingrl.episodes import TUNING, VALIDATION
from swingrl.eval.metrics import EpisodeRecord
from swingrl.levels import get_level
from swingrl.rl.actor import load_trained_policy, numpy_actor, with_descent_command
from swingrl.rollout import play
from swingrl.sim.config import EnvConfig
from swingrl.sim.env import HoistEnv

AGENTS = ("swingrl", "swingrl + envelope", "swingrl-descent", "swingrl-descent, c = 0")


class WithoutCommand:
    """A residual with its descent command held at 0 (the paper's merge, with the same velocity residual)."""

    def __init__(self, residual: ResidualPolicy):
        self.residual = residual

    def reset(self) -> None:
        self.residual.reset()

    def act(self, observation):
        return ResidualAction(self.residual.act(observation).velocity, 0.0)

    def state_dict(self) -> dict:
        return self.residual.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.residual.load_state_dict(state)


def make(name: str, env: EnvConfig) -> Agent:
    if name.startswith("swingrl-descent"):
        actor, world_model, _ = load_policy(SHIPPED_CHECKPOINTS / "swingrl_descent")
        residual = ResidualPolicy(actor)
        return assemble(env, world_model, WithoutCommand(residual) if name.endswith("c = 0") else residual,
                        kinematic_height=True, envelope=DescentEnvelope())
    if name.endswith("envelope"):  # the shipped swingrl actor widened as stage 3 starts it (a torch operation)
        actor, world_model, _ = load_trained_policy(SHIPPED_CHECKPOINTS / "swingrl")
        return assemble(env, world_model.numpy_snapshot(), numpy_actor(with_descent_command(actor)),
                        kinematic_height=True, envelope=DescentEnvelope())
    actor, world_model, _ = load_policy(SHIPPED_CHECKPOINTS / "swingrl")
    return assemble(env, world_model, actor)


def run(task: tuple[str, str, int]) -> EpisodeRecord:
    name, level, episode = task
    env = HoistEnv(get_level(level))
    return EpisodeRecord.from_log(play(env, make(name, env.config), episode, seed=0), name)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L6", "L4"])
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--first-episode", type=int, default=TUNING.start)
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    args = parser.parse_args()
    episodes = range(args.first_episode, args.first_episode + args.episodes)
    allowed = next((r for r in (TUNING, VALIDATION) if episodes.start in r and episodes.stop - 1 in r), None)
    if allowed is None:
        parser.error(f"episodes {episodes.start}–{episodes.stop - 1} must lie in the tuning ({TUNING.start}–"
                     f"{TUNING.stop - 1}) or the validation range ({VALIDATION.start}–{VALIDATION.stop - 1})")
    print(f"{allowed.name.capitalize()} episodes {episodes.start}–{episodes.stop - 1} (seed 0) of each level; SR in %, "
          "t_seat: median over strict successes (s).\n")
    print("| level | agent | SR_s | SR_b | strict | broad_only | timeout | resting_on_pin | other failure | t_seat |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with ProcessPoolExecutor(args.workers) as pool:
        for level in args.levels:
            for name in args.agents:
                records = list(pool.map(run, [(name, level, e) for e in episodes]))
                strict = sum(r.success_strict for r in records)
                broad_only = sum(r.success_broad and not r.success_strict for r in records)
                failures = [r.failure for r in records if r.failure]
                seat = [r.time_to_seat for r in records if r.success_strict]
                timeout, resting = failures.count("timeout"), failures.count("resting_on_pin")
                print(f"| {level} | {name} | {100 * strict / len(records):.1f} | "
                      f"{100 * (strict + broad_only) / len(records):.1f} | {strict} | {broad_only} | {timeout} | "
                      f"{resting} | {len(failures) - timeout - resting} | "
                      f"{f'{np.median(seat):.1f}' if seat else '–'} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
