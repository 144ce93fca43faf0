"""Control steps/s at L4 with the iiwa14 arm against the slide gantry, in the same run.

    python benchmarks/arm_speed.py [--steps 1200] [--chunk 50] [--level L4] [--vector-envs 8]

Both end-effectors play the same episodes (the same scenario draws) under the scripted demo controller of
``sim_speed.py``, one HoistEnv each. They alternate in chunks of ``--chunk`` control steps, and every env.step is
timed on its own, so a slow phase of a noisy machine (other tenants slow single runs by 2x and more here) hits
both sides and shows up as outliers rather than as a slower side. Rates are 1 / (per-step time) at the median
and at the 10th percentile (the least disturbed steps); the target is arm >= 0.8 x gantry. The time the
arm adds is its seven joints in the physics (a deeper kinematic tree above the cables, drag on its links) and the
Python work per control step: differential IK (one DLS solve) and the forward kinematics of the plate for the
task state. ``--vector-envs N`` adds the same comparison for N simulations stepped together in one
HoistVectorEnv (one thread, small random commands), as a trainer runs them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swingrl import spaces
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv

from sim_speed import scripted_action

ROBOTS = ("gantry", "iiwa14")


class Player:
    """One env playing episodes 0, 1, … of seed 0 under the scripted controller, a chunk at a time."""

    def __init__(self, env: HoistEnv):
        self.env, self.episode, self.obs, self.done = env, 0, None, True

    def play(self, steps: int, times: list[float]) -> None:
        env = self.env
        for _ in range(steps):
            if self.done:
                self.obs, _ = env.reset(seed=0, options={"episode": self.episode})
                self.episode += 1
            action = scripted_action(spaces.complete_with_proprio(self.obs["packet"], self.obs["proprio"]))
            t0 = time.perf_counter()
            self.obs, _, term, trunc, _ = env.step(action)
            times.append(time.perf_counter() - t0)
            self.done = term or trunc


class VectorPlayer:
    def __init__(self, venv: HoistVectorEnv):
        self.venv = venv
        venv.reset(seed=0, options={"episodes": np.arange(venv.num_envs)})
        self.rng = np.random.default_rng(0)

    def play(self, steps: int, times: list[float]) -> None:
        for _ in range(steps):
            actions = self.rng.uniform(-0.05, 0.05, size=(self.venv.num_envs, 3))
            t0 = time.perf_counter()
            self.venv.step(actions)
            times.append(time.perf_counter() - t0)


def compare(players: dict, steps: int, chunk: int, per_step: int = 1) -> dict[str, np.ndarray]:
    times = {name: [] for name in players}
    for name, player in players.items():  # warm-up: first builds, caches
        player.play(5, [])
    for _ in range(max(steps // chunk, 1)):
        for name, player in players.items():
            player.play(chunk, times[name])
    return {name: per_step / np.array(t) for name, t in times.items()}  # steps/s of each timed call


def report(title: str, rates: dict[str, np.ndarray]) -> None:
    print(title)
    print(f"{'end-effector':14s} {'median':>9s} {'p90 rate':>9s}   (steps/s; p90 rate = 10th percentile step time)")
    for name, r in rates.items():
        print(f"{name:14s} {np.median(r):9.0f} {np.percentile(r, 90):9.0f}")
    med = np.median(rates["iiwa14"]) / np.median(rates["gantry"])
    fast = np.percentile(rates["iiwa14"], 90) / np.percentile(rates["gantry"], 90)
    print(f"arm / gantry: {med:.2f} (median), {fast:.2f} (p90 rate); target >= 0.80")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1200, help="timed control steps per end-effector")
    parser.add_argument("--chunk", type=int, default=50, help="control steps per turn")
    parser.add_argument("--level", default="L4")
    parser.add_argument("--vector-envs", type=int, default=0, help="also time N simulations in one vector env")
    args = parser.parse_args()
    players = {name: Player(HoistEnv(args.level, config=EnvConfig(end_effector=name))) for name in ROBOTS}
    report(f"{args.level}, one HoistEnv per end-effector, one core, {args.steps} timed control steps each, "
           f"alternating every {args.chunk}", compare(players, args.steps, args.chunk))
    if args.vector_envs:
        n = args.vector_envs
        vplayers = {name: VectorPlayer(HoistVectorEnv(args.level, num_envs=n, config=EnvConfig(end_effector=name)))
                    for name in ROBOTS}
        k = max(args.steps // 4, 1)
        print()
        report(f"{args.level}, {n} simulations in one HoistVectorEnv (1 thread), {k} timed vector steps each "
               f"(rates count every simulation's step)", compare(vplayers, k, max(args.chunk // 4, 1), per_step=n))


if __name__ == "__main__":
    main()
