"""Simulator speed: env control steps/s per core vs the raw mj_step limit, and the vector-env thread speed-up.

    python benchmarks/sim_speed.py [--steps 600] [--repeats 3] [--solvers]

For each level the env runs episodes under the scripted demo controller; after each episode the raw loop
replays the same commands and wind on the same compiled model with bare ``mujoco.mj_step(model, data,
nstep=substeps)``, so env/raw is the price of everything the env adds (latency queue, limits, rollout
recording, task state, outcome checks, channel). Env and raw alternate episode by episode. Machines here are
noisy (other tenants slow single runs by up to 60 %), so each rate is the best of ``--repeats`` runs — the
run least disturbed, as ``timeit`` recommends — with the median beside it. ``--solvers`` adds the raw cost of each solver/timestep choice on the L4 cable model, with the
loop-closure gap it leaves, which is how ``PhysicsOptions`` was chosen.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import mujoco
import mujoco.batch
import numpy as np

from swingrl import spaces
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.config import PhysicsOptions
from swingrl.sim.model import build_model
from swingrl.sim.scenario import sample
from swingrl.sim.vector import HoistVectorEnv


def scripted_action(state: np.ndarray) -> np.ndarray:
    """The benchmark's fixed controller: carry the end-effector over the target with swing damping, descend once
    aligned. Cheap and deterministic, so the env's own cost dominates; not a baseline."""
    e = -state[spaces.PAYLOAD_OFFSET]
    r_dot = state[spaces.SWING_RATE]
    v_xy = 0.6 * e + 0.5 * r_dot
    aligned = np.linalg.norm(e) < 0.006 and np.linalg.norm(r_dot) < 0.03
    return np.array([v_xy[0], v_xy[1], -0.05 if aligned else 0.0])


def paired_run(level: str, steps: int, substeps: int) -> tuple[float, float]:
    """Seconds for `steps` env steps and for the raw replay of the same steps, alternating episode by episode
    (so a slow phase of a noisy machine hits both sides)."""
    env = HoistEnv(level)
    t_env = t_raw = 0.0
    episode, n = 0, 0
    while n < steps:
        obs, _ = env.reset(seed=0, options={"episode": episode})
        episode += 1
        core = env.core
        model, start = core.models[0], tuple(core.joint_state(0))
        replay, done = [], False
        while not done and n < steps:
            action = scripted_action(spaces.complete_with_proprio(obs["packet"], obs["proprio"]))
            wind = core.wind[0, core.t[0]].copy()
            t0 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(action)
            t_env += time.perf_counter() - t0
            replay.append((core.v_cmd[0].copy(), wind))
            done, n = term or trunc, n + 1
        t_raw += raw_replay(model, start, replay, substeps)
    return t_env, t_raw


def raw_replay(model: mujoco.MjModel, start, replay, substeps: int) -> float:
    """Bare mj_step over the commands and wind an env episode executed: the limit the env is measured against."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.act[:] = start
    elapsed = 0.0
    for ctrl, wind in replay:
        data.ctrl[:] = ctrl
        model.opt.wind[:2] = wind
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=substeps)
        elapsed += time.perf_counter() - t0
    return elapsed


def vector_rate(level: str, num_envs: int, nthread: int, steps: int) -> float:
    venv = HoistVectorEnv(level, num_envs=num_envs, nthread=nthread)
    obs, _ = venv.reset(seed=0, options={"episodes": np.arange(num_envs)})
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.05, 0.05, size=(steps, num_envs, 3))
    t0 = time.perf_counter()
    for k in range(steps):
        venv.step(actions[k])
    return steps * num_envs / (time.perf_counter() - t0)


def batch_physics_rate(level: str, num_envs: int, nthread: int, steps: int) -> float:
    """The same rollout calls the vector env makes, without any task logic: the thread-scaling limit."""
    models = [build_model(sample(level, i).physical) for i in range(num_envs)]
    batch = mujoco.batch.Batch(models[0], nsim=num_envs, nthread=nthread)
    batch.set_models(models)
    batch.reset(keyframe=0)
    substeps = EnvConfig().substeps
    t0 = time.perf_counter()
    for _ in range(steps):
        batch.rollout(substeps, record=("sensordata",))
    return steps * num_envs / (time.perf_counter() - t0)


def solver_table(seconds: float = 2.0) -> None:
    scen = sample("L4", 0)
    print("\nRaw cost per substep on the L4 cable model (10 links), EE moving at 0.2 m/s, after 0.5 s")
    print(f"{'integrator':12s} {'solver':7s} {'dt (ms)':>7s} {'us/substep':>10s} {'ctrl steps/s':>12s} {'gap (mm)':>9s}")
    for integrator in ("Euler", "implicitfast"):
        for solver in ("PGS", "CG", "Newton"):
            for dt in (0.002, 0.004):
                opts = dataclasses.replace(PhysicsOptions(), timestep=dt, solver=solver, integrator=integrator)
                model = build_model(scen.physical, opts)
                data = mujoco.MjData(model)
                data.ctrl[:] = [0.2, 0.1, -0.05]
                mujoco.mj_step(model, data, nstep=int(0.5 / dt))
                n = int(seconds / dt)
                t0 = time.perf_counter()
                mujoco.mj_step(model, data, nstep=n)
                us = (time.perf_counter() - t0) / n * 1e6
                gap = max(np.linalg.norm(data.site(f"cable{c}_tip").xpos - data.site(f"payload_anchor{c}").xpos)
                          for c in range(4))
                print(f"{integrator:12s} {solver:7s} {dt * 1e3:7.1f} {us:10.1f} {1e6 / (us * 0.1 / dt):12.0f} {gap * 1e3:9.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--vector-envs", type=int, default=8)
    parser.add_argument("--solvers", action="store_true")
    args = parser.parse_args()
    substeps = EnvConfig().substeps
    opts = PhysicsOptions()
    print(f"physics: {opts.integrator}, {opts.solver}, dt = {opts.timestep * 1e3:.1f} ms, {substeps} substeps per "
          f"{EnvConfig().control_dt:g} s control step")
    print(f"\none core, best of {args.repeats} runs of {args.steps} control steps")
    print(f"{'level':6s} {'env steps/s':>12s} {'raw steps/s':>12s} {'env/raw':>8s}")
    medians = {}
    for level in ("L0", "L1", "L4"):
        env_rates, raw_rates = [], []
        for _ in range(args.repeats):
            t_env, t_raw = paired_run(level, args.steps, substeps)
            env_rates.append(args.steps / t_env)
            raw_rates.append(args.steps / t_raw)
        e, r = max(env_rates), max(raw_rates)
        medians[level] = np.median(env_rates) / np.median(raw_rates)
        print(f"{level:6s} {e:12.0f} {r:12.0f} {e / r:8.2f}")
    n, k = args.vector_envs, args.steps // 4
    print("median env/raw: " + ", ".join(f"{name} {ratio:.2f}" for name, ratio in medians.items()))
    print(f"\nL4, {n} simulations stepped together (env steps/s, all simulations; best of {args.repeats})")
    rates = {(kind, t): [] for kind in ("vector env", "batch physics only") for t in (1, 2)}
    for _ in range(args.repeats):  # interleaved, so slow phases of a noisy machine hit every column
        for t in (1, 2):
            rates[("vector env", t)].append(vector_rate("L4", n, t, k))
            rates[("batch physics only", t)].append(batch_physics_rate("L4", n, t, k))
    print(f"{'':20s} {'1 thread':>9s} {'2 threads':>9s} {'speed-up':>9s}")
    for kind in ("vector env", "batch physics only"):
        one, two = max(rates[(kind, 1)]), max(rates[(kind, 2)])
        print(f"{kind:20s} {one:9.0f} {two:9.0f} {two / one:8.2f}x")
    if args.solvers:
        solver_table()


if __name__ == "__main__":
    main()
