"""Training speed: env steps/s of the SwingRL trainer, where its time goes, and three references measured beside it.

    python benchmarks/train_speed.py [--repeats 5] [--num-envs 16] [--threads 2] [--sb3-raw] [--quick]

The default run takes about 5 minutes on the 2-core development machine; ``--quick`` about half a minute.

1. ``Trainer.iterate()`` (rollout, PPO update, world-model update) in stage 1 and in stage 2, env steps/s and
   the trainer's own ``timings`` split as % of the iteration, for the default collector (all simulations stepped
   in turn) and the pipelined one (``--pipeline``: two groups, one stepping while the other decides), side by side. One trainer of each runs the
   whole benchmark: a short ``stage_steps[0]`` moves it to stage 2 after the stage-1 measurements, and stage 2 is
   measured once its replay holds enough episodes for the world-model update to run (warm-up iterations are not
   timed). Both stages are measured at ramp position ``--ramp-position`` (default 1: stage 1's full wind and
   randomisation, stage 2's full delay and loss), where a run spends nearly all of each stage.
2. The same vector env (same level, N, MuJoCo threads) stepped by the prior alone (hold-last + anti-swing
   prior per simulation, ``BatchedAgent.finish(None)``): the rate the simulator allows. Target: training
   ≥ 0.9× this rate.
3. Stable-Baselines3 PPO on the same ``HoistVectorEnv`` (through a small SB3 ``VecEnv`` bridge, so it steps on
   the same MuJoCo threads), with our torch threads (rollout, update) and batch settings (n_steps, minibatch
   size, 5 epochs, target KL), a critic MLP of our critic's widths and an MLP actor of our LSTM's width (SB3's
   PPO has no recurrent policy). It learns the same thing ours does — a bounded residual over the same prior,
   from the latest o_t — so both sides simulate the same kind of episodes. ``--sb3-raw`` adds the plain route
   (26-D flat dict observation, the full velocity command from the network), whose episodes end differently, so
   its simulation cost differs. Beside it sb3-contrib's ``RecurrentPPO`` (an LSTM policy of our LSTM's width
   over the same 25-D o_t, carrying its recurrent state instead of reading a window; the closest off-the-shelf
   peer of ours), same batch and threads. Targets: ours ≥ 1.5× RecurrentPPO and ≥ 1× SB3's MLP PPO.
4. Inference latency per control step at L4 on one thread: the deployed SwingRL agent (world-model
   estimator + prior + ``ResidualPolicy``), the prior alone, prior + world model. All three act on the same
   observation at every step (the deployed agent's command is executed), in rotating order. Target ≤ 1 ms.
5. Minutes for the paper's 2 M-step schedule at the measured stage rates. Target ≤ 40 min on 2 cores. Beyond
   the paper, stage 3 (``swingrl-descent``, from the shipped swingrl artifact, at L6) is measured like stage 2,
   and the whole schedule of swingrl-descent (stages 1–3) is projected. Target ≤ 60 min on 2 cores.

Between the samples a one-core L4 probe (``sim_speed.py``'s env rate) says how fast the machine is right now
against the quiet-machine figure in docs/results/sim_speed.txt; the last projection row divides by that factor
(an estimate: it assumes every phase slows down like the simulator).

Contenders alternate within every repeat, so a slow phase of a shared machine hits all of them; each rate is
the best of ``--repeats`` (the least disturbed run, as ``timeit`` recommends) with the median beside it, and
ratios are given for the best rates and as the median of the per-repeat ratios.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # NumPy on one thread (torch: as the trainer sets it);
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # MuJoCo's rollout threads are its own
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import dataclasses  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from gymnasium import spaces as gym_spaces  # noqa: E402

from swingrl import spaces  # noqa: E402
from swingrl.agents.methods import assemble  # noqa: E402
from swingrl.agents.residual import PolicyConfig  # noqa: E402
from swingrl.rl.actor import ResidualActor, normalise_actor, numpy_actor  # noqa: E402
from swingrl.rl.world_model_network import WorldModel, load_artifact  # noqa: E402
from swingrl.rl.batched_agent import BatchedAgent  # noqa: E402
from swingrl.rl.curriculum import SCHEDULES  # noqa: E402
from swingrl.rl.train import SHIPPED_WORLD_MODEL, OnlineWorldModelConfig, TrainConfig, Trainer  # noqa: E402
from swingrl.sim.core import EnvConfig  # noqa: E402
from swingrl.sim.env import HoistEnv  # noqa: E402
from swingrl.sim.vector import HoistVectorEnv  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sim_speed import paired_run  # noqa: E402

REFERENCE_SIM_SPEED = Path(__file__).resolve().parents[1] / "docs" / "results" / "sim_speed.txt"
PHASES = ("simulation", "agents", "policy", "ppo_update", "world_model_update")
RAW_KEYS = ("proprio", "packet", "observation_age", "capture_step", "context")  # 5 + 15 + 1 + 1 + 4 = 26
TARGET_RATIO, TARGET_MINUTES, TARGET_LATENCY_US = 0.9, 40.0, 1000.0
TARGET_DESCENT_MINUTES = 60.0  # swingrl-descent's whole schedule, stages 1–3
TARGET_VS_RECURRENT_PPO, TARGET_VS_MLP_PPO = 1.5, 1.0
TRAINERS = {"ours": {}, "ours, pipelined": {"pipeline": True},  # name -> TrainConfig changes ("ours": the default)
            "ours, 2 workers": {"workers": 2}}


# ------------------------------------------------------------------------------------------ the contenders
@dataclass
class Sample:
    """One timed run of a contender: env steps, wall seconds, and process CPU seconds (all threads)."""

    steps: int
    wall: float
    cpu: float
    phases: dict[str, float] = field(default_factory=dict)  # the trainer's timings over the sample
    epochs: float = float("nan")  # PPO epochs per update (target KL may stop them early)

    @property
    def rate(self) -> float:
        return self.steps / self.wall

    @property
    def cpu_us(self) -> float:
        return 1e6 * self.cpu / self.steps


class PriorRunner:
    """The trainer's vector env stepped by the prior alone, continuing its episodes from call to call."""

    def __init__(self, level, num_envs: int, threads: int, config, seed: int = 1):
        self.env = HoistVectorEnv(level, num_envs, config=config, nthread=threads)
        self.obs, _ = self.env.reset(seed=seed)
        self.agents = BatchedAgent(lambda: assemble(self.env.config), num_envs, window=1)
        self.agents.restart(np.arange(num_envs), self.obs)

    def run(self, level, steps: int) -> Sample:
        """``steps`` control steps of every simulation (episodes that start meanwhile use ``level``)."""
        self.env.set_level(level)
        agents, env = self.agents, self.env
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            agents.prepare(self.obs)
            self.obs, _, terminated, truncated, _ = env.step(agents.finish(None))
            ended = terminated | truncated
            if ended.any():
                agents.restart(np.flatnonzero(ended), self.obs)
        return Sample(steps * env.num_envs, time.perf_counter() - t0, time.process_time() - c0)


def cpu_seconds(trainer: Trainer | None = None) -> float:
    """CPU seconds of this process and of the trainer's collector worker processes (``--workers``; Linux)."""
    total = time.process_time()
    for worker in getattr(getattr(trainer, "collector", None), "_workers", ()):
        fields = Path(f"/proc/{worker.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime
    return total


def run_trainer(trainer: Trainer, iterations: int) -> Sample:
    """``iterations`` calls of ``Trainer.iterate()``; wall time is the trainer's own ``train_seconds``."""
    before, seconds, steps = dict(trainer.timings), trainer.train_seconds, trainer.total_steps
    minibatch_steps = 0.0
    c0 = cpu_seconds(trainer)
    for _ in range(iterations):
        minibatch_steps += trainer.iterate().get("minibatch_updates", 0.0)
    return Sample(trainer.total_steps - steps, trainer.train_seconds - seconds, cpu_seconds(trainer) - c0,
                  {k: trainer.timings[k] - before[k] for k in PHASES},
                  minibatch_steps / iterations / trainer.cfg.ppo.num_minibatches)


def probe(steps: int) -> Sample:
    """One core, L4, sim_speed.py's scripted controller: ``sim_speed.py``'s env rate, to compare this machine's speed now
    with the quiet-machine figure in docs/results/sim_speed.txt."""
    t_env, _ = paired_run("L4", steps, EnvConfig().substeps)
    return Sample(steps, t_env, float("nan"))


def reference_probe_rate() -> float | None:
    """L4 env steps/s on one core from docs/results/sim_speed.txt (the speed run of docs/speed.md), if it is there."""
    try:
        text = REFERENCE_SIM_SPEED.read_text()
    except OSError:
        return None
    match = re.search(r"^L4\s+(\d+)\s+\d+\s+[\d.]+$", text, flags=re.M)
    return float(match.group(1)) if match else None


def alternate(contenders: dict, repeats: int) -> dict[str, list[Sample]]:
    """Every contender once per repeat, the order rotating from repeat to repeat."""
    names = list(contenders)
    out = {name: [] for name in names}
    for r in range(repeats):
        for k in range(len(names)):
            name = names[(r + k) % len(names)]
            out[name].append(contenders[name]())
    return out


def make_sb3_bridge(venv: HoistVectorEnv, residual: bool, bound):
    """``venv`` as a Stable-Baselines3 VecEnv (SB3's autoreset: ``terminal_observation`` in the info).

    residual=True: observation o_t / OBS_SCALE (25-D) of a per-simulation hold-last + prior agent, action the
    residual a_res ∈ [−bound, bound], executed as G(u_base + a_res) — what our trainer learns, minus the window.
    residual=False: the flat observation dict (26-D), action the velocity command itself."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    n = venv.num_envs

    class Bridge(VecEnv):
        def __init__(self):
            dim = spaces.OBS_DIM if residual else sum(venv.single_observation_space[k].shape[0] for k in RAW_KEYS)
            obs_space = gym_spaces.Box(-np.inf, np.inf, (dim,), np.float32)
            act_space = (gym_spaces.Box(-np.float32(bound), np.float32(bound), dtype=np.float32) if residual
                         else venv.single_action_space)
            super().__init__(n, obs_space, act_space)
            self.agents = BatchedAgent(lambda: assemble(venv.config), n, window=1) if residual else None
            self._actions = None

        def _flat(self, obs: dict) -> np.ndarray:
            """The policy input of every simulation (residual: the agents prepare this step)."""
            if residual:
                return normalise_actor(self.agents.prepare(obs)[0]).numpy()
            return np.concatenate([obs[k] for k in RAW_KEYS], axis=1).astype(np.float32)

        def _final(self, obs: dict, ids: np.ndarray) -> np.ndarray:
            """The policy input of the final observations of the simulations ``ids`` (nothing advances)."""
            if residual:
                return normalise_actor(self.agents.peek(obs, ids)).numpy()
            return np.concatenate([obs[k][ids] for k in RAW_KEYS], axis=1).astype(np.float32)

        def reset(self):
            obs, _ = venv.reset(seed=self._seeds[0] if self._seeds and self._seeds[0] is not None else 0)
            self._reset_seeds()
            if residual:
                self.agents.restart(np.arange(n), obs)
            return self._flat(obs)

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            actions = self.agents.finish(self._actions) if residual else self._actions
            obs, reward, terminated, truncated, infos = venv.step(actions)
            ended = terminated | truncated
            out = [{} for _ in range(n)]
            if ended.any():
                ids = np.flatnonzero(ended)
                final = self._final(infos["final_obs"], ids)
                for k, i in enumerate(ids):
                    out[i] = {"terminal_observation": final[k], "TimeLimit.truncated": bool(truncated[i])}
                if residual:
                    self.agents.restart(ids, obs)
            return self._flat(obs), reward.astype(np.float32), ended, out

        def close(self):
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(venv, attr_name)] * len(list(self._get_indices(indices)))

        def set_attr(self, attr_name, value, indices=None):
            raise NotImplementedError("the bridge has no per-env attributes")

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            raise NotImplementedError("the bridge has no per-env methods")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(list(self._get_indices(indices)))

    return Bridge()


def make_sb3(cfg: TrainConfig, residual: bool, level, recurrent: bool = False):
    """SB3 PPO (``recurrent``: sb3-contrib's RecurrentPPO) with our batch settings on a fresh vector env of
    ``level``; it gets our thread split too (torch on ``cfg.torch_threads`` in the rollout, beside the MuJoCo
    threads, and ``cfg.update_threads`` in the update)."""
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class ThreadSplit(BaseCallback):
        def _on_rollout_start(self) -> None:
            torch.set_num_threads(cfg.torch_threads)

        def _on_rollout_end(self) -> None:  # SB3's update follows the end of each rollout
            torch.set_num_threads(cfg.update_threads)

        def _on_training_end(self) -> None:
            torch.set_num_threads(cfg.torch_threads)

        def _on_step(self) -> bool:
            return True

    venv = HoistVectorEnv(level, cfg.num_envs, config=cfg.env, nthread=cfg.threads)
    bridge = make_sb3_bridge(venv, residual, cfg.policy.residual_bound)
    p, pol = cfg.ppo, cfg.policy
    settings = dict(learning_rate=p.learning_rate, n_steps=cfg.num_steps,
                    batch_size=cfg.num_envs * cfg.num_steps // p.num_minibatches, n_epochs=p.num_epochs, gamma=p.gamma,
                    gae_lambda=p.gae_lambda, clip_range=p.clip, ent_coef=p.entropy_coef, vf_coef=p.value_coef,
                    max_grad_norm=p.max_grad_norm, target_kl=p.target_kl, device="cpu", seed=cfg.seed, verbose=0)
    if recurrent:  # our actor: one LSTM layer and a linear head; our critic: an MLP, no LSTM of its own
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO("MlpLstmPolicy", bridge, **settings, policy_kwargs=dict(
            lstm_hidden_size=pol.hidden_size, n_lstm_layers=1, shared_lstm=False, enable_critic_lstm=False,
            net_arch=dict(pi=[], vf=list(pol.critic_hidden)), activation_fn=torch.nn.Tanh,
            log_std_init=pol.init_log_std))
    else:
        model = SB3PPO("MlpPolicy", bridge, **settings, policy_kwargs=dict(
            net_arch=dict(pi=[pol.hidden_size] * 2, vf=list(pol.critic_hidden)), activation_fn=torch.nn.Tanh,
            log_std_init=pol.init_log_std))
    model.swingrl_callback = ThreadSplit()
    model.learn(cfg.num_envs * cfg.num_steps, callback=model.swingrl_callback)  # warm-up: reset, rollout, update
    return model


def run_sb3(model, steps: int) -> Sample:
    """``steps`` env steps of SB3's ``learn`` (its rollouts and its updates)."""
    epochs, rollouts = model._n_updates, model.num_timesteps // (model.n_steps * model.n_envs)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=False, callback=model.swingrl_callback)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    done = model.num_timesteps // (model.n_steps * model.n_envs) - rollouts
    return Sample(steps, wall, cpu, epochs=(model._n_updates - epochs) / max(done, 1))


# ------------------------------------------------------------------------------------------ latency
def latency(steps: int, level: str = "L4") -> dict[str, np.ndarray]:
    """µs per control step of each agent's ``act`` on the same observation stream (one thread)."""
    model = load_artifact(SHIPPED_WORLD_MODEL)[0] if SHIPPED_WORLD_MODEL.is_dir() else WorldModel()
    env = HoistEnv(level)
    agents = {
        "SwingRL (world model + prior + residual)": assemble(env.config, model, numpy_actor(ResidualActor(PolicyConfig()))),
        "prior + world model": assemble(env.config, model),
        "prior alone (hold-last)": assemble(env.config),
    }
    names = list(agents)
    samples = {name: [] for name in names}
    episode, n = 0, 0
    while n < steps:
        obs, _ = env.reset(seed=0, options={"episode": episode})
        episode += 1
        for agent in agents.values():
            agent.reset(obs)
        done = False
        while not done and n < steps:
            action = None
            for k in range(len(names)):  # rotate the order so no agent always runs first (caches)
                name = names[(n + k) % len(names)]
                t0 = time.perf_counter()
                a = agents[name].act(obs)
                samples[name].append(time.perf_counter() - t0)
                if name == names[0]:
                    action = a
            obs, _, terminated, truncated, _ = env.step(action)
            done, n = terminated or truncated, n + 1
    return {name: 1e6 * np.asarray(s) for name, s in samples.items()}


def at_ramp_position(trainer: Trainer, position: float) -> None:
    """Move the trainer's current stage to ramp ``position`` (the gate would get there by itself) and start fresh
    episodes of that level in every simulation, as the trainer does at a stage switch."""
    curriculum = trainer.curriculum
    curriculum.position_index = int(round(min(max(position, 0.0), 1.0) * curriculum.promotion.increments))
    trainer.collector.start_episodes()


# ------------------------------------------------------------------------------------------ reporting
def best_median(samples: list[Sample]) -> str:
    rates = [x.rate for x in samples]
    return f"{np.max(rates):.0f} ({np.median(rates):.0f})"


def ratios(ours: list[Sample], other: list[Sample]) -> str:
    """ours/other rate: of the best rates, (the median of the per-repeat ratios); then the same in CPU time."""
    best = max(x.rate for x in ours) / max(x.rate for x in other)
    paired = np.median([a.rate / b.rate for a, b in zip(ours, other)])
    cpu = np.median([b.cpu_us / a.cpu_us for a, b in zip(ours, other)])
    return f"{best:.2f} ({paired:.2f}) | {cpu:.2f}"


def table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")


def split(samples: list[Sample]) -> dict[str, float]:
    """% of the iterations' time per trainer phase, over all samples (``other``: what no phase timer covers)."""
    total = sum(x.wall for x in samples)
    out = {k: 100 * sum(x.phases[k] for x in samples) / total for k in PHASES}
    out["other"] = 100 - sum(out.values())
    return out


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2, help="MuJoCo threads stepping the simulations")
    parser.add_argument("--num-steps", type=int, default=128, help="control steps per simulation per iteration")
    parser.add_argument("--iterations", type=int, default=1,
                        help="PPO iterations per timed trainer sample (every contender runs the same env steps)")
    parser.add_argument("--latency-steps", type=int, default=1500)
    parser.add_argument("--probe-steps", type=int, default=300, help="one-core L4 env steps of the speed probe")
    parser.add_argument("--sb3-raw", action="store_true",
                        help="add SB3 on the plain route: 26-D flat observation, the network gives the command")
    parser.add_argument("--ramp-position", type=float, default=1.0,
                        help="curriculum ramp position both stages are measured at (1: the endpoint, where a run "
                             "spends most of each stage; the gate reaches it within ~70 k steps)")
    parser.add_argument("--quick", action="store_true", help="a small configuration (~1 min), to check the script")
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.num_envs, args.num_steps, args.iterations, args.latency_steps = 2, 4, 64, 1, 300
        args.probe_steps = 100
    return args


@dataclass
class Results:
    cfg: TrainConfig
    one: dict[str, list[Sample]]  # stage 1: ours, prior, SB3 learners, probe
    two: dict[str, list[Sample]]  # stage 2: ours, prior, probe
    three: dict[str, list[Sample]]  # stage 3 (swingrl-descent): ours, prior, probe
    sb3: list[str]
    latency: dict[str, np.ndarray]
    levels: tuple[str, ...]  # stage 1 first/last, stage 2 first/last, stage 3 first/last
    warm: int
    wm_running: bool
    elapsed: float


def measure(args: argparse.Namespace) -> Results:
    torch.set_num_threads(1)
    wm = OnlineWorldModelConfig(batch_episodes=2, replay_episodes=8) if args.quick else OnlineWorldModelConfig()
    batch = args.num_envs * args.num_steps
    sample_steps = batch * args.iterations
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        # stage 1: a warm-up iteration, the samples, and one more iteration whose end switches to stage 2
        cfg = TrainConfig(out=Path(tmp), num_envs=args.num_envs, num_steps=args.num_steps, threads=args.threads,
                          stage_steps=(batch * (2 + args.iterations * args.repeats), 10**9), world_model=wm,
                          progress=False)
        trainers = {name: Trainer(dataclasses.replace(cfg, out=Path(tmp) / str(k), **mode))
                    for k, (name, mode) in enumerate(TRAINERS.items())}
        first = next(iter(trainers.values()))
        level = lambda: first.env.level  # noqa: E731  (the level the trainers' new episodes use)
        for trainer in trainers.values():
            at_ramp_position(trainer, args.ramp_position)
        prior = PriorRunner(level(), args.num_envs, args.threads, cfg.env)
        sb3 = {}
        if _sb3_version():
            sb3["SB3 PPO, residual over the prior"] = make_sb3(cfg, True, level())
            if _sb3_contrib_version():
                sb3["sb3-contrib RecurrentPPO, residual over the prior"] = make_sb3(cfg, True, level(), recurrent=True)
            if args.sb3_raw:
                sb3["SB3 PPO, raw commands (26-D obs)"] = make_sb3(cfg, False, level())
        for trainer in trainers.values():
            run_trainer(trainer, 1)
        prior.run(level(), args.num_steps)
        first_1 = level().name
        ours = {name: (lambda t=t: run_trainer(t, args.iterations)) for name, t in trainers.items()}
        one = alternate({**ours, "prior": lambda: prior.run(level(), args.iterations * args.num_steps),
                         **{name: (lambda m=m: run_sb3(m, sample_steps)) for name, m in sb3.items()},
                         "probe": lambda: probe(args.probe_steps)},
                        args.repeats)
        last_1 = level().name
        warm = 0
        for trainer in trainers.values():
            run_trainer(trainer, 1)
            if trainer.curriculum.stage.name != SCHEDULES["curriculum"][1].name:
                raise RuntimeError(f"the trainer did not reach stage 2 (it is in {trainer.curriculum.stage.name})")
            at_ramp_position(trainer, args.ramp_position)
            warm = max(warm, warm_up_world_model(trainer, wm))
        wm_running = all(len(t.online.replay) >= wm.batch_episodes for t in trainers.values())
        prior.run(level(), args.num_steps)  # its episodes turn over to the stage-2 level
        first_2 = level().name
        two = alternate({**ours, "prior": lambda: prior.run(level(), args.iterations * args.num_steps),
                         "probe": lambda: probe(args.probe_steps)}, args.repeats)
        last_2 = level().name
        # stage 3: swingrl-descent from the shipped swingrl artifact, at the same ramp position (1: L6 itself)
        thirds = {name: Trainer(TrainConfig(method="swingrl-descent", out=Path(tmp) / f"stage3_{k}",
                                            num_envs=args.num_envs, num_steps=args.num_steps, threads=args.threads,
                                            world_model=wm, progress=False, **mode))
                  for k, (name, mode) in enumerate(TRAINERS.items())}
        for third in thirds.values():
            at_ramp_position(third, args.ramp_position)
            warm = max(warm, warm_up_world_model(third, wm))
        wm_running = wm_running and all(len(t.online.replay) >= wm.batch_episodes for t in thirds.values())
        third_level = lambda: next(iter(thirds.values())).env.level  # noqa: E731
        prior.run(third_level(), args.num_steps)
        first_3 = third_level().name
        three = alternate({**{name: (lambda t=t: run_trainer(t, args.iterations)) for name, t in thirds.items()},
                           "prior": lambda: prior.run(third_level(), args.iterations * args.num_steps),
                           "probe": lambda: probe(args.probe_steps)}, args.repeats)
        last_3 = third_level().name
        for trainer in (*trainers.values(), *thirds.values()):
            trainer.close()
    lat = latency(args.latency_steps)
    return Results(cfg, one, two, three, list(sb3), lat, (first_1, last_1, first_2, last_2, first_3, last_3),
                   warm, wm_running, time.perf_counter() - started)


def warm_up_world_model(trainer: Trainer, wm: OnlineWorldModelConfig) -> int:
    """Iterations until the trainer's replay holds a world-model batch (then its update runs every iteration)."""
    warm = 0
    while len(trainer.online.replay) < wm.batch_episodes and warm < 12:
        run_trainer(trainer, 1)
        warm += 1
    return warm


def report(args: argparse.Namespace, res: Results) -> None:
    cfg, one, two, three, lat, warm, sb3 = res.cfg, res.one, res.two, res.three, res.latency, res.warm, res.sb3
    stages = (("stage 1", one), ("stage 2", two), ("stage 3 (swingrl-descent)", three))
    batch = args.num_envs * args.num_steps
    sample_steps = batch * args.iterations

    load = os.getloadavg()
    print(f"SwingRL training speed: {args.num_envs} simulations × {args.num_steps} steps per iteration (batch "
          f"{batch}), {args.threads} MuJoCo threads, torch on {res.cfg.torch_threads} thread in the rollout and "
          f"{res.cfg.update_threads} in the updates; {os.cpu_count()} cores visible, load average "
          f"{load[0]:.1f} / {load[1]:.1f} (1 / 5 min) at the end. Rates: best of {args.repeats} samples of "
          f"{sample_steps} env steps, (median); ratios: of the best rates, (median of the per-repeat ratios), and "
          "in process CPU time per env step (all threads; less sensitive to other tenants' bursts, not a wall rate).")
    ref = reference_probe_rate()
    speed_now = max(x.rate for x in one["probe"] + two["probe"] + three["probe"])
    factor = speed_now / ref if ref else None
    print(f"Machine speed now: one-core L4 env {speed_now:.0f} steps/s (best of the sim_speed.py probes run between "
          "the samples)" + (f"; docs/results/sim_speed.txt has {ref:.0f} on a quiet machine, so this run had "
                            f"{factor:.2f} of it." if ref else "."))
    first_1, last_1, first_2, last_2, first_3, last_3 = res.levels
    print(f"Training levels: stage 1 {first_1} … {last_1}; stage 2 {first_2} … {last_2}; stage 3 {first_3} … {last_3}, "
          f"measured after up to {warm} warm-up iterations" + ("." if res.wm_running else
                                  " — the replay never held a world-model batch: NO world-model update timed."))

    print("\n1–2. Trainer.iterate() vs the same vector env stepped by the prior alone (env steps/s); ours: the "
          "default collector (all simulations in turn), pipelined: --pipeline, 2 workers: --workers 2 (two "
          "processes, 8 simulations and one MuJoCo thread each), measured in the same run\n")
    rows = []
    for name, st in stages:
        for trainer in TRAINERS:
            best = max(x.rate for x in st[trainer]) / max(x.rate for x in st["prior"])
            rows.append([name, trainer, best_median(st[trainer]), best_median(st["prior"]),
                         ratios(st[trainer], st["prior"]),
                         f"{np.median([x.cpu_us for x in st[trainer]]):.0f} / "
                         f"{np.median([x.cpu_us for x in st['prior']]):.0f}",
                         "met" if best >= TARGET_RATIO else "missed"])
        for trainer in list(TRAINERS)[1:]:
            rows.append([name, f"{trainer.removeprefix('ours, ')} / ours", "", "", ratios(st[trainer], st["ours"]),
                         "", ""])
    table(["stage", "trainer", "training", "prior alone", "training / prior", "in CPU time",
           "CPU µs per step (train / prior)", f"≥ {TARGET_RATIO}×"], rows)

    print("\nWhere an iteration's time goes (% of Trainer.iterate() wall time, all samples; agents = prior + "
          "estimator + trainer bookkeeping, policy = actor/critic forward and sampling in the rollout)\n")
    rows = []
    for name, st in stages:
        for trainer in TRAINERS:
            sp = split(st[trainer])
            rows.append([name, trainer, *[f"{sp[k]:.1f}" for k in (*PHASES, "other")],
                         f"{np.mean([x.epochs for x in st[trainer]]):.1f}"])
    table(["stage", "trainer", *PHASES, "other", "PPO epochs per update"], rows)
    print("\n(pipelined: simulation is the time the main thread waited for the physics; the agents and the policy "
          "of one group ran while the other group's physics did. 2 workers: each worker's own split, averaged over "
          "the two, which run side by side; other: the main process's merge of their shares)")

    pol = cfg.policy
    if not sb3:
        print("\n3. Stable-Baselines3 reference skipped: stable-baselines3 is not installed")
    else:
        print(f"\n3. Stable-Baselines3 {_sb3_version()} PPO on the same HoistVectorEnv (stage-1 level, same MuJoCo "
              f"threads), {sample_steps} env steps per sample incl. the update; n_steps, minibatch, epochs, target "
              f"KL as ours; MLP actor {[pol.hidden_size] * 2} tanh in place of our LSTM({pol.hidden_size}) over "
              f"{pol.window} steps (SB3's PPO has no recurrent policy), critic {list(pol.critic_hidden)} as ours"
              + (f"; sb3-contrib {_sb3_contrib_version()} RecurrentPPO: LSTM({pol.hidden_size}) actor carrying its "
                 f"state, critic {list(pol.critic_hidden)} MLP" if _sb3_contrib_version() else "") + "\n")
        rows = [["SwingRL trainer (stage 1)", best_median(one["ours"]), "1.00 (1.00) | 1.00",
                 f"{np.mean([x.epochs for x in one['ours']]):.1f}", ""]]
        for name in sb3:
            target = TARGET_VS_RECURRENT_PPO if "Recurrent" in name else TARGET_VS_MLP_PPO
            best = max(x.rate for x in one["ours"]) / max(x.rate for x in one[name])
            rows.append([name, best_median(one[name]), ratios(one["ours"], one[name]),
                         f"{np.mean([x.epochs for x in one[name]]):.1f}",
                         f"≥ {target}×: {'met' if best >= target else 'missed'}" if "raw" not in name else ""])
        table(["learner", "env steps/s", "ours / this", "in CPU time", "epochs per update", "target"], rows)

    print(f"\n4. Inference latency per control step at L4, one thread ({args.latency_steps} steps; all three act on "
          "the same observations; fresh ResidualActor, shipped world model)\n")
    rows = []
    for name, us in lat.items():
        p50, p95 = np.percentile(us, [50, 95])
        rows.append([name, f"{p50:.0f}", f"{p95:.0f}",
                     ("met" if p50 <= TARGET_LATENCY_US else "missed") if name.startswith("SwingRL") else ""])
    table(["agent", "median µs", "p95 µs", f"median ≤ {TARGET_LATENCY_US:.0f} µs"], rows)

    s1, s2, s3 = (s.steps for s in SCHEDULES["descent"])
    print(f"\n5. Projection: minutes for the paper's schedule ({s1:,} + {s2:,} env steps) and for swingrl-descent's "
          f"(the same + stage 3's {s3:,})\n")

    def minutes(r1: float, r2: float, r3: float) -> list[str]:
        return [f"{r1:.0f}", f"{r2:.0f}", f"{r3:.0f}",
                f"{s1 / r1 / 60:.0f} + {s2 / r2 / 60:.0f} = {(s1 / r1 + s2 / r2) / 60:.0f}",
                f"+ {s3 / r3 / 60:.0f} = {(s1 / r1 + s2 / r2 + s3 / r3) / 60:.0f}"]

    rows = []
    for label, pick in (("best wall rates", np.max), ("median wall rates", np.median)):
        rows.append([label, *minutes(*(pick([x.rate for x in st["ours"]]) for _, st in stages))])
    if factor:
        rows.append([f"best rates ÷ {factor:.2f} (estimate: the quiet machine, if every phase scales like the probe)",
                     *minutes(*(max(x.rate for x in st["ours"]) / factor for _, st in stages))])
    cores = os.cpu_count() or 1
    for label, key in (("training", "ours"), ("the simulator with the prior alone", "prior")):
        rows.append([f"floor: {label} with all {cores} cores busy throughout (median CPU µs per step / {cores})",
                     *minutes(*(cores * 1e6 / np.median([x.cpu_us for x in st[key]]) for _, st in stages))])
    table(["at", "stage 1 steps/s", "stage 2 steps/s", "stage 3 steps/s",
           f"swingrl minutes (target ≤ {TARGET_MINUTES:.0f})",
           f"swingrl-descent minutes (target ≤ {TARGET_DESCENT_MINUTES:.0f})"], rows)
    print("\nThe floors are what no scheduling can beat on this machine: the work itself, in CPU time, spread over "
          "every core with none idle. The gap between a wall rate and its floor is time when a core waited "
          "(in turn: the single-threaded policy and agents beside the MuJoCo thread pool; pipelined: what the "
          "overlap leaves, and the updates).")
    print(f"\n(benchmark wall time {res.elapsed / 60:.1f} min)")


def main() -> int:
    args = parse_args()
    report(args, measure(args))
    return 0


def _sb3_version() -> str | None:
    try:
        import stable_baselines3
    except ImportError:
        return None
    return stable_baselines3.__version__


def _sb3_contrib_version() -> str | None:
    try:
        import sb3_contrib
    except ImportError:
        return None
    return sb3_contrib.__version__


if __name__ == "__main__":
    raise SystemExit(main())
