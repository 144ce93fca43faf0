"""How hard the benchmark's episodes drive the iiwa14 arm: do its joint limits ever bind, how closely does the
plate follow the command?

    python scripts/arm_in_episodes.py [--method prior] [--level L4] [--episodes 40]

Plays the paired episodes 0 … N−1 with the arm and counts, over every control step, the steps whose joint velocity
vector was scaled down to the speed caps, the IK solves that had to hold a joint at its bound, the largest joint
speed command (as a fraction of the caps), and the distance of the plate from the Cartesian reference (the
executed command's integral) at the end of each control period.
"""

from __future__ import annotations

import argparse

import numpy as np

from swingrl.agents.methods import make_agent
from swingrl.rollout import play
from swingrl.sim.config import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.iiwa14 import Iiwa14Arm


class CountingArm(Iiwa14Arm):
    """The arm, counting the solves that held a joint at its bound."""

    bound_solves = 0

    def _solve_clamped(self, *args):
        CountingArm.bound_solves += 1
        return super()._solve_clamped(*args)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="prior")
    parser.add_argument("--level", default="L4")
    parser.add_argument("--episodes", type=int, default=40)
    args = parser.parse_args()
    env = HoistEnv(args.level, config=EnvConfig(end_effector="iiwa14"))
    env.reset(seed=0, options={"episode": 0})
    env.core.end_effector.__class__ = CountingArm
    steps, scaled, fastest, error = 0, 0, 0.0, []

    def on_step() -> None:
        nonlocal steps, scaled, fastest
        core = env.core
        arm = core.end_effector
        if core.t[0] == 0:
            return
        js = core.joint_state(0)
        speed = float((np.abs(core._ctrl[0, arm.ctrl_adr]) / arm.speed).max())
        steps, scaled, fastest = steps + 1, scaled + (speed > 0.999), max(fastest, speed)
        position, _ = arm.kinematics(js.qpos.tolist(), js.qvel.tolist())
        error.append(np.linalg.norm(np.array(position) - arm.reference[0]))

    for episode in range(args.episodes):
        play(env, make_agent(args.method, args.level), episode, 0, on_step=on_step)
    e = 1e3 * np.array(error)
    print(f"{args.method} on {args.level} with the iiwa14, episodes 0–{args.episodes - 1}: {steps} control steps")
    print(f"  steps with the joint velocity vector scaled to the speed caps: {scaled}")
    print(f"  IK solves that held a joint at its bound: {CountingArm.bound_solves}")
    print(f"  largest joint speed command: {fastest:.2f} of the caps (95 % of the datasheet speeds)")
    print(f"  plate to reference at the end of each period: median {np.median(e):.2f} mm, "
          f"99th percentile {np.percentile(e, 99):.2f} mm, max {e.max():.2f} mm")


if __name__ == "__main__":
    main()
