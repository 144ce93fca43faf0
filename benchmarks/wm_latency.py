"""World-model estimator latency: time per control step of the full estimate on one core.

    python benchmarks/wm_latency.py [--checkpoint checkpoints/wm_l4] [--steps 2000] [--repeats 5]

At age A the stream is the steady state of a channel with delay A and no loss: every step a new packet
arrives, so each ``estimate`` re-anchors (one bridged step) and rolls A steps forward to now, then completes
with proprioception; ``record_command`` is included. A burst row adds the worst case of a long loss: the packet
after a 10-step burst at delay 2 re-anchors across the burst and rolls 2 steps. The target is ≤ 1 ms at age 5.
Without ``--checkpoint`` a freshly initialised model of the default size is timed (the cost does not depend on
the weights). Median over ``--repeats`` runs; machines here are shared and noisy.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: before NumPy/torch load their thread pools
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from swingrl import spaces  # noqa: E402
from swingrl.agents.world_model import WorldModelEstimator  # noqa: E402
from swingrl.rl.world_model_network import WorldModel, load_artifact  # noqa: E402
from swingrl.sim.config import EnvConfig  # noqa: E402

CONTROL_DT = EnvConfig().control_dt

TARGET_AGE, TARGET_SECONDS = 5, 1e-3


def observations(steps: int, capture_of, rng: np.random.Generator):
    """Synthetic observation dicts of random state-like frames; ``capture_of(t)`` gives the capture step."""
    frames = rng.standard_normal((steps, spaces.STATE_DIM)) * spaces.STATE_SCALE
    for t in range(steps):
        c = capture_of(t)
        yield {"proprio": frames[t, spaces.PROPRIO], "packet": frames[c],
               "observation_age": np.array([float(t - c)]), "capture_step": np.array([float(c)]),
               "context": np.array([0.5, 6.0, 3.0, -2.0])}


def time_stream(estimator: WorldModelEstimator, stream: list[dict], measured) -> float:
    """Mean seconds per control step over the steps where ``measured(t)``."""
    command = np.array([0.05, -0.02, -0.01])
    estimator.reset(stream[0])
    total, n = 0.0, 0
    for t, obs in enumerate(stream):
        t0 = time.perf_counter()
        estimator.estimate(obs)
        estimator.record_command(command)
        elapsed = time.perf_counter() - t0
        if measured(t):
            total, n = total + elapsed, n + 1
    return total / n


def steady_capture(age: int):
    """Delay ``age``, no loss: the newest packet is always exactly ``age`` steps old."""
    return lambda t: max(t - age, 0)


def burst_capture(delay: int, burst: int, period: int):
    """Delay ``delay`` with frames k lost whenever k mod ``period`` < ``burst`` (frame 0 always arrives)."""
    def capture(t: int) -> int:
        k = t - delay
        while k > 0 and k % period < burst:
            k -= 1
        return max(k, 0)
    return capture


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="world-model artifact directory (default: untrained)")
    parser.add_argument("--steps", type=int, default=2000, help="control steps per run")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_artifact(args.checkpoint)[0] if args.checkpoint else WorldModel()
    rng = np.random.default_rng(0)
    delay, burst, period = 2, 10, 20
    cases = [(f"age {a}", steady_capture(a), lambda t, a=a: t > a) for a in (0, 2, 5, 10)]
    # the step on which the first packet after a burst arrives (capture k with k mod period == burst)
    cases.append((f"delay {delay}, after a {burst}-step burst", burst_capture(delay, burst, period),
                  lambda t: t - delay > period and (t - delay) % period == burst))
    source = f"checkpoint {args.checkpoint}" if args.checkpoint else "untrained"
    print(f"world model: hidden {model.config.hidden_size}, {source}; median of {args.repeats} runs "
          f"x {args.steps} steps, one thread")
    print("| case | age | LSTM steps (re-anchor + rollout) | µs per control step |")
    print("|---|---|---|---|")
    at_target = None
    for name, capture_of, measured in cases:
        stream = list(observations(args.steps, capture_of, rng))
        seconds = float(np.median([time_stream(WorldModelEstimator(model, control_dt=CONTROL_DT), stream, measured)
                                   for _ in range(args.repeats)]))
        t = next(t for t in range(1, args.steps) if measured(t))
        age, bridged = t - capture_of(t), capture_of(t) - capture_of(t - 1)
        print(f"| {name} | {age} | {bridged} + {age} | {1e6 * seconds:.0f} |")
        if name == f"age {TARGET_AGE}":
            at_target = seconds
    verdict = "met" if at_target <= TARGET_SECONDS else "MISSED"
    print(f"\ntarget <= {1e6 * TARGET_SECONDS:.0f} µs per step at age {TARGET_AGE}: {verdict} "
          f"({1e6 * at_target:.0f} µs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
